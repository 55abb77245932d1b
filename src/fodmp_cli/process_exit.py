"""Leaving the process: ``sys.exit``, except in a data-parallel worker, which skips interpreter finalization."""

from __future__ import annotations

import os
import sys
from typing import NoReturn


def exit_process(code: int) -> NoReturn:
    """End the process with ``code``.

    A torchrun worker (``WORLD_SIZE`` > 1) leaves by ``os._exit`` once its streams are flushed: its outputs are
    written atomically and its process group destroyed before this point, yet gloo's teardown during interpreter
    finalization now and then aborts a finished rank ("terminate called without an active exception",
    cf. pytorch/pytorch#65237), and torchrun would then report a run whose work is complete as failed.
    """
    if int(os.environ.get("WORLD_SIZE", "1") or 1) > 1:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
