"""The threads a process plans with: torch's intra-op threads and numpy's BLAS threads, set together.

Fused plans run their GEMVs in numpy (``nets/numpy_core.py``), whose BLAS keeps its own thread pool, one thread
per core unless told otherwise; a process told to plan on one thread (``fodmp eval``'s rollouts, ``serve
--threads``, collect's workers, the latency benchmarks) has to tell both libraries.
"""

from __future__ import annotations

import numpy  # noqa: F401  (loaded before limiting: threadpoolctl sets the BLAS libraries already loaded)
import torch
from threadpoolctl import threadpool_limits


def set_threads(threads: int) -> None:
    """torch's intra-op threads and every BLAS library numpy and scipy loaded, for the rest of the process."""
    torch.set_num_threads(threads)
    threadpool_limits(threads, user_api="blas")
