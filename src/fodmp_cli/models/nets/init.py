"""Weight initialisation that is free on torch's ``meta`` device.

Every policy load sizes its networks by building them on the meta device (:mod:`fodmp_cli.models.sizing`), and a
random fill of a meta tensor goes through torch's decompositions, whose first use imports the symbolic-shape
machinery (sympy: 2-3 s of every ``fodmp inspect``, ``eval`` and ``serve`` start). A meta tensor has no values to
fill, so these skip it.
"""

from __future__ import annotations

import torch
from torch import nn


def normal_(tensor: torch.Tensor, std: float) -> None:
    """``nn.init.normal_(tensor, std=std)``, except on the meta device (nothing to fill)."""
    if not tensor.is_meta:
        nn.init.normal_(tensor, std=std)


def constant_buffer(values: torch.Tensor) -> torch.Tensor:
    """A constant computed on the CPU (``device="cpu"``, so no meta op runs), on the device the module is being
    built on: the same tensor when that is the CPU, so networks built as before hold bit-identical buffers."""
    return values.to(torch.get_default_device())
