"""The ``bspline`` trajectory decoder (entry point ``fodmp_bspline:BSplineDecoder``).

Both names load on first use:
``BSplineConfig`` (entry point ``fodmp.decoder_configs:bspline``) without torch, so validating a
recipe does not import it; ``BSplineDecoder`` with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fodmp_cli.api import lazy_exports

if TYPE_CHECKING:
    from .config import BSplineConfig
    from .decoder import BSplineDecoder

__all__ = ["BSplineConfig", "BSplineDecoder"]
__getattr__, __dir__ = lazy_exports(__name__, {"BSplineConfig": "config", "BSplineDecoder": "decoder"})
