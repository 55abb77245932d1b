"""One progress bar for every long loop: rich on stderr, silent with ``quiet`` or when stderr is no TTY.

Usage::

    with ProgressBar("collect", total=100, quiet=quiet) as bar:
        for ...:
            bar.advance(status="success 12/13")

stdout carries data, so progress never goes there. When disabled every method is a cheap no-op, so
callers need no ``if`` of their own.
"""

from __future__ import annotations

import sys
from types import TracebackType
from typing import TextIO

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def progress_enabled(quiet: bool, stream: TextIO | None = None) -> bool:
    """Whether a bar should be drawn on ``stream`` (stderr by default)."""
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return not quiet and callable(isatty) and bool(isatty())


class ProgressBar:
    """A single-task progress bar: description, bar, done/total, a free status text, elapsed and ETA."""

    def __init__(
        self,
        description: str,
        total: float | None,
        *,
        quiet: bool = False,
        stream: TextIO | None = None,
    ) -> None:
        self.enabled = progress_enabled(quiet, stream)
        self._quiet = quiet
        self._stream = stream
        self._progress: Progress | None = None
        self._task: TaskID | None = None
        if self.enabled:
            console = Console(file=sys.stderr if stream is None else stream, force_terminal=True)
            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[status]}"),
                TimeElapsedColumn(),
                TextColumn("eta"),
                TimeRemainingColumn(),
                console=console,
                transient=False,
            )
            self._task = self._progress.add_task(description, total=total, status="")

    def __enter__(self) -> ProgressBar:
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def advance(self, amount: float = 1, status: str | None = None) -> None:
        """Count ``amount`` more units done; optionally replace the status text."""
        if self._progress is not None and self._task is not None:
            fields = {} if status is None else {"status": status}
            self._progress.update(self._task, advance=amount, **fields)

    def update(
        self,
        *,
        completed: float | None = None,
        total: float | None = None,
        description: str | None = None,
        status: str | None = None,
    ) -> None:
        """Set absolute values (e.g. ``completed`` when resuming part-way)."""
        if self._progress is not None and self._task is not None:
            fields = {} if status is None else {"status": status}
            self._progress.update(self._task, completed=completed, total=total, description=description, **fields)

    def log(self, message: str) -> None:
        """A line on stderr above the bar; printed plainly when the bar is off, dropped when quiet."""
        if self._progress is not None:
            self._progress.console.print(message, markup=False, highlight=False)
        elif not self._quiet:
            print(message, file=sys.stderr if self._stream is None else self._stream, flush=True)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
