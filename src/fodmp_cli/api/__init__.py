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
"""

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
