import sys

from diacube.cli import main

sys.exit(main())
