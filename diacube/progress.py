"""Progress display: a rich progress bar on a terminal, silent otherwise or with --quiet."""

import sys
from collections.abc import Iterable, Iterator
from typing import Self, TypeVar

T = TypeVar("T")

_quiet = False


def set_quiet(quiet: bool) -> None:
    """Silence (or re-enable) progress bars for this process (the CLI's ``--quiet``)."""
    global _quiet
    _quiet = quiet


def enabled() -> bool:
    """True when progress should be shown: stderr is a TTY and --quiet was not given."""
    return not _quiet and sys.stderr.isatty()


def track(items: Iterable[T], description: str, total: float | None = None) -> Iterator[T]:
    """Iterate ``items``, showing a progress bar when :func:`enabled`."""
    if not enabled():
        yield from items
        return
    from rich.console import Console
    from rich.progress import track as rich_track

    yield from rich_track(
        items, description=description, total=total, console=Console(stderr=True), transient=True
    )


class Progress:
    """Manual progress for work that is not a simple loop: ``advance(n)`` up to ``total``."""

    def __init__(self, description: str, total: float):
        self._bar = None
        if enabled():
            from rich.console import Console
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(console=Console(stderr=True), transient=True)
            self._task = self._bar.add_task(description, total=total)

    def __enter__(self) -> Self:
        if self._bar is not None:
            self._bar.start()
        return self

    def advance(self, amount: float = 1.0) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, amount)

    def describe(self, description: str) -> None:
        """Replace the bar's text (for counts that change as work completes)."""
        if self._bar is not None:
            self._bar.update(self._task, description=description)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
