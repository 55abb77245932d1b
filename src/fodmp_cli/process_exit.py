"""Leaving the process: ``sys.exit``, except after data-parallel training, which skips interpreter finalization."""

from __future__ import annotations

import os
import sys
from typing import NoReturn

_process_group_used = False


def mark_process_group_used() -> None:
    """Called by training when it creates a process group: this process then leaves by :func:`exit_process`'s
    ``os._exit``."""
    global _process_group_used
    _process_group_used = True


def exit_process(code: int) -> NoReturn:
    """End the process with ``code``.

    A process that trained data-parallel (training created, and destroyed, a process group) leaves by
    ``os._exit`` once its streams are flushed: its outputs are written atomically and its process group destroyed
    before this point, yet gloo's teardown during interpreter finalization now and then aborts a finished rank
    ("terminate called without an active exception", cf. pytorch/pytorch#65237), and torchrun would then report a
    run whose work is complete as failed. Every other process (any command outside torchrun, or one that made no
    process group) exits as usual, with its atexit handlers.
    """
    if _process_group_used:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
