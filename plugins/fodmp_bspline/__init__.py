"""The ``bspline`` trajectory decoder (entry point ``fodmp_bspline:BSplineDecoder``)."""

from .config import BSplineConfig
from .decoder import BSplineDecoder

__all__ = ["BSplineConfig", "BSplineDecoder"]
