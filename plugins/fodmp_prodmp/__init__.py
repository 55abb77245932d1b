"""The ``prodmp`` trajectory decoder (entry point ``fodmp_prodmp:ProDMPDecoder``)."""

from .config import ProDMPConfig
from .decoder import ProDMPDecoder

__all__ = ["ProDMPConfig", "ProDMPDecoder"]
