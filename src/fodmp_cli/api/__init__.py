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

Every name loads on first use (PEP 562, :func:`lazy_exports`): the decoder contract imports torch, which costs
seconds, and the env contract and :class:`PluginConfig` do not, so ``fodmp --help``, ``plugins``, ``dataset info``,
``validate`` and an env plugin's own import never pay for it. A decoder plugin whose ``Config`` lives in a module
without torch can declare it in the entry-point group ``fodmp.decoder_configs`` (same name), so validating a recipe
reads it without loading the decoder (see :mod:`fodmp_cli.registry`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fodmp_cli.api.lazy import lazy_exports

if TYPE_CHECKING:
    from fodmp_cli.api.checks import ContractError, check_decoder, check_env_plugin
    from fodmp_cli.api.config import PluginConfig
    from fodmp_cli.api.decoders import Decoder, TimeGrid
    from fodmp_cli.api.envs import ActionMapping, EnvPlugin, EnvSpec, Expert, StepRecord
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
    "lazy_exports",
]

# name -> the submodule defining it; decoders, linear and checks import torch, config and envs do not
__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "PluginConfig": "config",
        **dict.fromkeys(["ActionMapping", "EnvPlugin", "EnvSpec", "Expert", "StepRecord"], "envs"),
        **dict.fromkeys(["Decoder", "TimeGrid"], "decoders"),
        **dict.fromkeys(["LinearBasisDecoder", "LinearTrajectoryBasis"], "linear"),
        **dict.fromkeys(["ContractError", "check_decoder", "check_env_plugin"], "checks"),
    },
)
