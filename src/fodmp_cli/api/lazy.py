"""Names a package exports on first use (PEP 562), so importing the package costs nothing until one is used.

fodmp's api and its decoder plugins export torch-backed classes beside light ones (a plugin's ``Config``): with the
heavy names loaded on first use, ``fodmp validate`` reads a decoder's ``Config`` without importing torch.

    __getattr__, __dir__ = lazy_exports(__name__, {"ProDMPConfig": "config", "ProDMPDecoder": "decoder"})

maps each exported name to the submodule (relative to the package) that defines it.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, where: Mapping[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """A module ``__getattr__`` and ``__dir__`` for ``package`` that import ``where[name]`` when ``name`` is first
    looked up, and cache the value in the package so later look-ups do not come back here."""

    def __getattr__(name: str) -> Any:
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *where})

    return __getattr__, __dir__
