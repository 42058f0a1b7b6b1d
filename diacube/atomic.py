"""Atomic output: write to a temporary file beside the target, then rename.

Nothing is left at the target path when the writer fails.
"""

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


def current_umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``target`` on success.

    On any exception the temporary file is removed and ``target`` is left untouched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp creates 0600; outputs follow the umask
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def check_writable(target: str | os.PathLike, flag: str, *, folder: bool = False) -> Path:
    """Fail before any work when ``target`` cannot be written (ConfigError naming ``flag``).

    A file target must not be a folder and its folder must exist and accept a new file; a
    folder target (``folder=True``) must be a folder if it exists, else its parent must.
    Writability is probed by creating and removing a temporary file (permission bits do not
    tell for root, read-only mounts or pseudo file systems such as /proc).

    Args:
        target: the output path given by the user.
        flag: the option naming it, for the message ('--output').
        folder: the target is a folder the command fills.

    Returns:
        ``target`` as a Path.
    """
    from diacube.errors import ConfigError

    target = Path(target)
    if folder:
        if target.exists() and not target.is_dir():
            raise ConfigError("exists and is not a folder", str(target), flag)
        home = target if target.is_dir() else target.parent
    else:
        if target.is_dir():
            raise ConfigError("is a folder, expected a file", str(target), flag)
        home = target.parent
    home = home if str(home) else Path(".")
    if not home.is_dir():
        raise ConfigError(f"folder {str(home)!r} does not exist", str(target), flag)
    try:
        fd, probe = tempfile.mkstemp(prefix=".diacube-probe.", dir=home)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(
            f"folder {str(home)!r} is not writable ({reason})", str(target), flag
        ) from exc
    os.close(fd)
    os.unlink(probe)
    return target
