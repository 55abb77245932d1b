"""Ctrl-C and SIGTERM as one event: a :class:`KeyboardInterrupt` that knows its signal and says what it stopped.

Python turns SIGINT into ``KeyboardInterrupt``; SIGTERM (``kill``, a scheduler, ``timeout``) kills the process
without running any ``finally`` unless a handler is installed. Inside :func:`sigterm_interrupts` SIGTERM raises
:class:`Interrupted` instead, so files are closed, locks released and the code that was running can say where it
stopped; ``fodmp``'s entry point prints the message and exits with the shell's code for the signal (130, 143).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType


class Interrupted(KeyboardInterrupt):
    """An interrupt by ``signal_number``, with an optional message saying what stopped where."""

    def __init__(self, message: str = "", signal_number: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.signal_number = int(signal_number)

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signal_number).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signal_number


def signal_number_of(exc: KeyboardInterrupt) -> int:
    """The signal behind an interrupt: its own for :class:`Interrupted`, SIGINT for Python's Ctrl-C."""
    return exc.signal_number if isinstance(exc, Interrupted) else int(signal.SIGINT)


def _raise_interrupted(signum: int, _frame: FrameType | None) -> None:
    raise Interrupted(signal_number=signum)


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """While the block runs, SIGTERM raises :class:`Interrupted` as Ctrl-C raises ``KeyboardInterrupt``.

    Only where SIGTERM still has its default action and only in the main thread (the only one Python delivers
    signals to); a handler someone else installed stays in force.
    """
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) is not (
        signal.SIG_DFL
    ):
        yield
        return
    signal.signal(signal.SIGTERM, _raise_interrupted)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
