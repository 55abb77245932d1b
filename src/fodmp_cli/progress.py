"""One progress display for every long loop, on stderr: a live rich bar in a terminal, plain lines in a log.

Usage::

    with ProgressBar("collect", total=100, quiet=quiet) as bar:
        for ...:
            bar.advance(status="success 12/13")

In a terminal the bar redraws in place. When stderr is not a terminal (CI, ``nohup``, ``2> log``) a redrawn bar
would be noise or nothing, so a plain line goes out every :data:`LINE_INTERVAL_S` seconds and once at the end::

    teacher: 1200/4000 steps (30%), 15.2 steps/s, eta 3m04s, loss 0.0123

``quiet`` turns both off. stdout carries data, so progress never goes there. Callers need no ``if`` of their own:
every method is cheap when there is nothing to show.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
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

#: seconds between two progress lines when stderr is not a terminal
LINE_INTERVAL_S = 10.0


def is_terminal(stream: TextIO) -> bool:
    isatty = getattr(stream, "isatty", None)
    return callable(isatty) and bool(isatty())


def progress_enabled(quiet: bool, stream: TextIO | None = None) -> bool:
    """Whether a live bar should be drawn on ``stream`` (stderr by default): not quiet, and a terminal."""
    return not quiet and is_terminal(sys.stderr if stream is None else stream)


def format_duration(seconds: float) -> str:
    """``42s``, ``3m04s``, ``2h05m``: short enough for a progress line."""
    whole = max(0, round(seconds))
    if whole < 60:
        return f"{whole}s"
    minutes, secs = divmod(whole, 60)
    if minutes < 60:
        return f"{minutes}m{secs:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


class _LineProgress:
    """The plain-line display: state kept here, a line written when the interval has passed (and at the end)."""

    def __init__(
        self, description: str, total: float | None, unit: str, stream: TextIO, clock: Callable[[], float]
    ) -> None:
        self.description = description
        self.total = total
        self.unit = unit
        self.stream = stream
        self.clock = clock
        self.completed = 0.0
        self.status = ""
        self.started_at: float | None = None
        # Units done before this run (a resumed run, a store being completed) are not part of the rate: the first
        # ``completed`` set before anything advanced is where this run started.
        self.started_from = 0.0
        self.based = False
        self.last_line_at = 0.0
        self.shown: tuple[float, str] | None = None  # what the last line said, so the end adds no duplicate

    def start(self) -> None:
        if self.started_at is None:
            self.started_at = self.last_line_at = self.clock()

    def changed(self, completed: float | None, advance: float, total: float | None, status: str | None) -> None:
        self.start()
        if completed is not None:
            self.completed = completed
            if not self.based:
                self.started_from = completed
            self.based = True
        if advance:
            self.completed += advance
            self.based = True
        if total is not None:
            self.total = total
        if status is not None:
            self.status = status
        now = self.clock()
        if now - self.last_line_at >= LINE_INTERVAL_S:
            self.write(now)

    def line(self, now: float) -> str:
        done = f"{self.completed:g}"
        unit = f" {self.unit}" if self.unit else ""
        parts = []
        if self.total:
            parts.append(f"{done}/{self.total:g}{unit} ({self.completed / self.total:.0%})")
        else:
            parts.append(f"{done}{unit}")
        elapsed = now - (now if self.started_at is None else self.started_at)
        ran = self.completed - self.started_from
        if elapsed > 0 and ran > 0:
            rate = ran / elapsed
            parts.append(f"{rate:.3g} {self.unit}/s" if self.unit else f"{rate:.3g}/s")
            if self.total and self.completed < self.total:
                parts.append(f"eta {format_duration((self.total - self.completed) / rate)}")
        parts.append(f"elapsed {format_duration(elapsed)}")
        if self.status:
            parts.append(self.status)
        return f"{self.description}: " + ", ".join(parts)

    def write(self, now: float) -> None:
        print(self.line(now), file=self.stream, flush=True)
        self.last_line_at = now
        self.shown = (self.completed, self.status)

    def finish(self) -> None:
        if self.started_at is not None and self.shown != (self.completed, self.status):
            self.write(self.clock())


class ProgressBar:
    """A single-task progress display: description, done/total, a free status text, rate or elapsed time, and ETA.

    ``unit`` names what is counted (``steps``, ``episodes``) in the plain lines; ``clock`` is the time source of
    those lines (tests pass a fake one).
    """

    def __init__(
        self,
        description: str,
        total: float | None,
        *,
        quiet: bool = False,
        stream: TextIO | None = None,
        unit: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        target = sys.stderr if stream is None else stream
        self.enabled = progress_enabled(quiet, target)
        self._quiet = quiet
        self._stream = stream
        self._progress: Progress | None = None
        self._task: TaskID | None = None
        self._lines: _LineProgress | None = None
        if self.enabled:
            console = Console(file=target, force_terminal=True)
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
        elif not quiet:
            self._lines = _LineProgress(description, total, unit, target, clock)

    def __enter__(self) -> ProgressBar:
        if self._progress is not None:
            self._progress.start()
        if self._lines is not None:
            self._lines.start()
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
        elif self._lines is not None:
            self._lines.changed(None, amount, None, status)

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
        elif self._lines is not None:
            if description is not None:
                self._lines.description = description
            self._lines.changed(completed, 0, total, status)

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
        if self._lines is not None:
            self._lines.finish()
            self._lines = None
