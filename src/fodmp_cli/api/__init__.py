"""The plugin SDK: the only package a fodmp plugin imports from ``fodmp_cli``.

Two kinds of plugin exist, each found through an entry-point group:

* ``fodmp.decoders`` -> a :class:`Decoder` subclass. A decoder turns a flat parameter vector into a
  time-dependent trajectory (positions and velocities on a fixed time grid) that starts from a given
  position ``y0`` and velocity ``dy0``. Decoders whose trajectory is linear in their parameters build on
  :class:`LinearBasisDecoder`, which holds the machinery ProDMP and B-spline share.
* ``fodmp.envs`` -> an :class:`EnvPlugin` subclass. An env plugin makes a gymnasium env, describes its
  observation and action semantics in an :class:`EnvSpec`, maps a decoded plan to env actions, and
  provides a scripted :class:`Expert` for data collection.

:func:`check_decoder` and :func:`check_env_plugin` check a plugin against these contracts, as gymnasium's env
checker does for envs; fodmp's own tests run them over every registered plugin.

Every name loads on first use (PEP 562): the contracts import torch, which costs seconds, and the commands that
never touch a plugin class (``fodmp --help``, ``plugins``, ``dataset info``) import this package without paying
for it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fodmp_cli.api.checks import ContractError, check_decoder, check_env_plugin
    from fodmp_cli.api.contracts import (
        ActionMapping,
        Decoder,
        EnvPlugin,
        EnvSpec,
        Expert,
        PluginConfig,
        StepRecord,
        TimeGrid,
    )
    from fodmp_cli.api.linear import LinearBasisDecoder, LinearTrajectoryBasis

__all__ = [
    "ActionMapping",
    "ContractError",
    "Decoder",
    "EnvPlugin",
    "EnvSpec",
    "Expert",
    "LinearBasisDecoder",
    "LinearTrajectoryBasis",
    "PluginConfig",
    "StepRecord",
    "TimeGrid",
    "check_decoder",
    "check_env_plugin",
]

_CONTRACTS = {"ActionMapping", "Decoder", "EnvPlugin", "EnvSpec", "Expert", "PluginConfig", "StepRecord", "TimeGrid"}
_CHECKS = {"ContractError", "check_decoder", "check_env_plugin"}
_LINEAR = {"LinearBasisDecoder", "LinearTrajectoryBasis"}


def __getattr__(name: str) -> Any:
    # Each submodule is imported on first use of one of its names (all three import torch; see above).
    if name in _CONTRACTS:
        from fodmp_cli.api import contracts as module  # torch, on first use
    elif name in _CHECKS:
        from fodmp_cli.api import checks as module  # torch, on first use
    elif name in _LINEAR:
        from fodmp_cli.api import linear as module  # torch, on first use
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(module, name)
    globals()[name] = value  # later look-ups find it without this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
