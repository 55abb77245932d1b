"""Deprecated: the contracts now live in :mod:`fodmp_cli.api.config`, :mod:`fodmp_cli.api.envs` and
:mod:`fodmp_cli.api.decoders` (so an env plugin loads without torch). Import them from :mod:`fodmp_cli.api`; this
module keeps third-party plugins written against it working, each name loading from its new home on first use."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

from fodmp_cli import api

if TYPE_CHECKING:
    from fodmp_cli.api.config import PluginConfig
    from fodmp_cli.api.decoders import Decoder, TimeGrid
    from fodmp_cli.api.envs import ActionMapping, EnvPlugin, EnvSpec, Expert, StepRecord

warnings.warn(
    "fodmp_cli.api.contracts is deprecated: import the same names from fodmp_cli.api", DeprecationWarning, stacklevel=2
)

__all__ = ["ActionMapping", "Decoder", "EnvPlugin", "EnvSpec", "Expert", "PluginConfig", "StepRecord", "TimeGrid"]


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(api, name)  # fodmp_cli.api loads it from its new module on first use
