import sys

from diacube.app.cli import main

sys.exit(main())
