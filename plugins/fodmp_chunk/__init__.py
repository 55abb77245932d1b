"""The ``chunk`` decoder: the identity parametrization used by the Diffusion Policy and ManiCM baselines.

The parameters are the action sequence itself (``T`` steps of ``D`` values, time-major), so decoding is a
reshape; velocities are finite differences at the control period, the first one taken from ``y0``.
There are no boundary conditions: ``pos(t1)`` is whatever the network predicts.

Both names load on first use: ``ChunkConfig`` without torch, ``ChunkDecoder`` with it (see fodmp_prodmp).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fodmp_cli.api import lazy_exports

if TYPE_CHECKING:
    from .config import ChunkConfig
    from .decoder import ChunkDecoder

__all__ = ["ChunkConfig", "ChunkDecoder"]
__getattr__, __dir__ = lazy_exports(__name__, {"ChunkConfig": "config", "ChunkDecoder": "decoder"})
