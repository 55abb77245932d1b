"""How much memory this machine can still give this process, and refusing work that cannot fit before any of it
is allocated (a message with the size it would need, not an allocator's traceback minutes later)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from fodmp_cli.errors import UserError

#: cgroup v2 and v1 limits of the process's container, where it has one
_CGROUP_LIMITS = (Path("/sys/fs/cgroup/memory.max"), Path("/sys/fs/cgroup/memory/memory.limit_in_bytes"))


def available_bytes() -> int | None:
    """Memory the kernel can still give without swapping (``MemAvailable``), capped by a container's limit; None
    where the platform says neither."""
    found: list[int] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    for limit in _CGROUP_LIMITS:
        try:
            text = limit.read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            found.append(int(text))
    if not found and hasattr(os, "sysconf"):
        with contextlib.suppress(ValueError, OSError):
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    return min(found) if found else None


def gib(count: float) -> str:
    """``count`` bytes in GiB, readable at any size (``3.2 GiB``, ``4.4e+09 GiB``)."""
    value = count / 2**30
    return f"{value:.1f} GiB" if value < 1e6 else f"{value:.2g} GiB"


def require_memory(need: int, what: str) -> None:
    """Refuse (exit 2, naming ``what``: the recipe fields that set the size) work needing more than is available."""
    available = available_bytes()
    if available is not None and need > available:
        raise UserError(f"{what} would need about {gib(need)} of memory; this machine has {gib(available)} available")
