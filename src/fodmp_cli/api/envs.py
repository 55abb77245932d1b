"""The env contract: :class:`EnvPlugin`, the base class of every ``fodmp.envs`` plugin, its :class:`Expert`, and
the records it exchanges with core (:class:`EnvSpec`, :class:`ActionMapping`, ``StepRecord``).

No torch here: an env plugin (and so ``fodmp validate``, ``collect`` and ``dataset`` on it) loads without it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from fodmp_cli.api.config import PluginConfig

__all__ = ["ActionMapping", "EnvPlugin", "EnvSpec", "Expert", "StepRecord"]


#: per-step arrays an env records (``data/<key>`` in a dataset), e.g. {"state": ..., "keypoint": ...}
StepRecord = Mapping[str, np.ndarray]


@dataclass(frozen=True)
class ActionMapping:
    """How a decoded trajectory becomes env actions, declared by the env plugin.

    ``trajectory`` names what the decoder models, one dataset key of ``trajectory_dim`` columns:
    Push-T models its absolute target positions (the action itself); MetaWorld models the commanded
    end-effector position plus gripper; a velocity-controlled task models Cartesian positions whose
    decoded *velocities* are sent. ``command`` says which decoded quantity drives the env
    (``position`` or ``velocity``), for documentation and metadata; the conversion itself lives in
    :meth:`EnvPlugin.action_from_plan`.

    ``initial_state`` says where the decoder's boundary conditions ``y0, dy0`` come from at plan time:
    ``commanded`` (the previously commanded trajectory point, as MPD does) or ``measured`` (read from
    the observation through :meth:`EnvPlugin.measured_trajectory_state`).
    """

    trajectory: str
    trajectory_dim: int
    command: Literal["position", "velocity"] = "position"
    initial_state: Literal["commanded", "measured"] = "commanded"


@dataclass(frozen=True)
class EnvSpec:
    """What core needs to know about an env, without importing it."""

    #: gymnasium id under which the plugin registers the env, e.g. ``fodmp/PushT-v0``
    gym_id: str
    #: seconds per env step (control period)
    control_dt: float
    #: default episode length in env steps
    max_episode_steps: int
    #: per-step record keys and their shapes (without the time axis), e.g. {"state": (5,)}
    record_shapes: dict[str, tuple[int, ...]]
    #: record key the policy observes (a window of ``horizon.obs`` steps of it)
    obs_key: str
    #: env action dimension
    action_dim: int
    action_mapping: ActionMapping
    #: name of the score reported beside success (e.g. "max_coverage" for Push-T)
    score_name: str = "success"
    #: free-form facts stored with datasets and evals (package versions, task names ...)
    metadata: dict[str, Any] = field(default_factory=dict)


class Expert(ABC):
    """A scripted demonstrator used by ``fodmp collect``.

    The expert may look inside the env (``env.unwrapped``) and plan on copies of the simulator, but it
    acts only through the returned action.
    """

    def reset(self, env: Any, seed: int) -> None:  # noqa: B027 - optional hook, default is stateless
        """Called after every ``env.reset``; ``seed`` is the episode seed."""

    @abstractmethod
    def act(self, obs: Any, info: Mapping[str, Any], env: Any) -> np.ndarray:
        """Return the next env action."""


class EnvPlugin(ABC):
    """An environment family (Push-T, MetaWorld, ...) with its experts and action semantics."""

    #: pydantic model of the env's own recipe fields (the ``env:`` section minus ``name``)
    Config: ClassVar[type[PluginConfig]] = PluginConfig
    #: fields of a small valid config, for :func:`fodmp_cli.api.check_env_plugin` (empty: the Config's defaults)
    example_config: ClassVar[Mapping[str, Any]] = {}

    def __init__(self, config: PluginConfig) -> None:
        self.config = config

    @abstractmethod
    def spec(self) -> EnvSpec:
        """Describe observation/action semantics for this config."""

    @abstractmethod
    def make_env(self, render_mode: str | None = None, **kwargs: Any) -> Any:
        """A gymnasium env for this config. Episodes are seeded through ``env.reset(seed=...)``."""

    @abstractmethod
    def make_expert(self) -> Expert:
        """The scripted expert used by ``fodmp collect``."""

    @abstractmethod
    def record(self, obs: Any, info: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Per-step arrays to store for the observation ``obs`` (keys of ``spec().record_shapes``)."""

    @abstractmethod
    def trajectory_target(self, record: StepRecord, action: np.ndarray) -> np.ndarray:
        """The decoder-space point commanded by ``action`` taken at the step of ``record``.

        For Push-T this is the action itself; for MetaWorld the hand position the delta aims at, plus
        the gripper command. Collected datasets store it under ``spec().action_mapping.trajectory``.
        """

    @abstractmethod
    def action_from_plan(self, pos: np.ndarray, vel: np.ndarray, record: StepRecord) -> np.ndarray:
        """The env action executing the plan point ``pos[D], vel[D]`` from the current ``record``."""

    @abstractmethod
    def measured_trajectory_state(self, record: StepRecord) -> tuple[np.ndarray, np.ndarray]:
        """``(y0, dy0)`` in decoder space as measured from the current step (used at episode start,
        and for every plan when ``action_mapping.initial_state == "measured"``)."""

    def suite(self) -> list[tuple[str, PluginConfig]]:
        """For a config naming a suite of tasks: ``(label, per-task config)`` pairs, else ``[]``.

        ``fodmp collect`` collects each member into its own store (``{task}`` in ``data.path`` is
        replaced by the label). A plugin whose configs are always single tasks keeps this default.
        """
        return []

    def episode_group(self, info: Mapping[str, Any]) -> str | None:
        """A label grouping episodes in evaluation reports (success per group), read from the ``info`` of the
        episode's reset: e.g. a throw's difficulty level. ``None`` (default): no groups."""
        return None

    def is_success(self, info: Mapping[str, Any]) -> bool:
        return bool(info.get("is_success", False))

    def score(self, info: Mapping[str, Any]) -> float:
        """Per-step score; an episode's score is the max over its steps (Diffusion Policy's convention)."""
        return float(self.is_success(info))

    def render_episode(self, episode: Mapping[str, np.ndarray], seed: int, size: int = 256) -> Iterator[np.ndarray]:
        """Frames (``[H, W, 3] uint8``) replaying a recorded episode, for ``fodmp dataset render``."""
        raise NotImplementedError(f"{type(self).__name__} cannot render recorded episodes")
