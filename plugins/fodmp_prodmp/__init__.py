"""The ``prodmp`` trajectory decoder (entry point ``fodmp_prodmp:ProDMPDecoder``).

Both names load on first use:
``ProDMPConfig`` (entry point ``fodmp.decoder_configs:prodmp``) without torch, so validating a
recipe does not import it; ``ProDMPDecoder`` with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fodmp_cli.api import lazy_exports

if TYPE_CHECKING:
    from .config import ProDMPConfig
    from .decoder import ProDMPDecoder

__all__ = ["ProDMPConfig", "ProDMPDecoder"]
__getattr__, __dir__ = lazy_exports(__name__, {"ProDMPConfig": "config", "ProDMPDecoder": "decoder"})
