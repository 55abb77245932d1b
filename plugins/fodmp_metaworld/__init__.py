"""MetaWorld (v3 tasks on MuJoCo) as a fodmp env plugin: seeded MT1 episodes, scripted experts, suites.

The decoder models the commanded end-effector set-point plus the gripper command (4 DoF, position
commanded, boundary conditions from the previously commanded point); :mod:`fodmp_metaworld.mapping`
holds the exact conversion from and to MetaWorld's delta actions. See README.md beside this file.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar, Literal

import gymnasium
import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from fodmp_cli.api import ActionMapping, EnvPlugin, EnvSpec, PluginConfig, StepRecord
from fodmp_metaworld.env import GYM_ID, register_gym_env
from fodmp_metaworld.expert import MetaWorldExpert
from fodmp_metaworld.mapping import COMMAND_DIM, DeltaPositionMapping
from fodmp_metaworld.sim import package_versions, task_constants
from fodmp_metaworld.tasks import SUITES, validate_camera, validate_task

__all__ = ["GYM_ID", "RECORD_SHAPES", "SUITES", "MetaWorldConfig", "MetaWorldExpert", "MetaWorldPlugin"]

register_gym_env()

OBS_DIM = 39
#: what record() stores per step (all float32)
RECORD_SHAPES: dict[str, tuple[int, ...]] = {
    "obs": (OBS_DIM,),  # MetaWorld's full observation: hand, gripper, objects, previous frame, goal
    "ee_pos": (3,),  # measured hand position (obs[0:3])
    "gripper": (1,),  # measured finger opening, 0 closed .. 1 open (obs[3])
    "ee_command": (COMMAND_DIM,),  # command in force: mocap xyz and gripper ctrl, in decoder space
    "ee_command_vel": (COMMAND_DIM,),  # its change over the last step per second
}
TRAJECTORY_KEY = "ee_target"
#: config fields that make_env(**kwargs) may override
ENV_OVERRIDES = frozenset(
    {"max_episode_steps", "terminate_on_success", "render_size", "camera_name", "goals", "mt1_seed"}
)
SUCCESS_DEFINITION = "info['success'] == 1 (MetaWorld's task-specific test) at any step of the episode"


class MetaWorldConfig(PluginConfig):
    """The ``env:`` section for ``name: metaworld``: one task, or one of the paper's suites."""

    task: str | None = Field(None, description="MT1 task name, e.g. push-v3 (exactly one of task/suite)")
    suite: Literal["easy", "medium", "hard"] | None = Field(
        None,
        description="easy: reach, push, button-press; medium: dial-turn, door-open, handle-press; "
        "hard: peg-insert-side, assembly, hammer",
    )
    max_episode_steps: int = Field(500, ge=1, le=500, description="episode length (MetaWorld's limit: 500)")
    terminate_on_success: bool = Field(True, description="end the episode at the first successful step")
    goals: Literal["per_seed", "mt1"] = Field(
        "per_seed",
        description="per_seed: each episode seed draws its own goal; mt1: a seed picks one of MT1's 50 goals",
    )
    mt1_seed: int = Field(0, ge=0, description="make seed of MT1's 50 pre-generated goals (goals: mt1)")
    render_size: int = Field(128, ge=16, le=2048, description="rendered frame height and width in pixels")
    camera_name: str = Field("corner", description="MuJoCo camera to render from")

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str | None) -> str | None:
        return None if task is None else validate_task(task)

    @model_validator(mode="after")
    def _one_task_source(self) -> MetaWorldConfig:
        if (self.task is None) == (self.suite is None):
            given = "both" if self.task is not None else "neither"
            raise ValueError(f"give exactly one of 'task' or 'suite' ({given} given)")
        for task in self.tasks():
            validate_camera(task, self.camera_name)
        return self

    def tasks(self) -> tuple[str, ...]:
        """The task, or the suite's members."""
        return (self.task,) if self.task is not None else SUITES[self.suite]  # type: ignore[index]


class MetaWorldPlugin(EnvPlugin):
    """MetaWorld MT1 tasks; see the module docstring and README.md for the action representation."""

    Config = MetaWorldConfig
    example_config: ClassVar[Mapping[str, Any]] = {"task": "reach-v3", "max_episode_steps": 50}
    config: MetaWorldConfig

    def __init__(self, config: PluginConfig | Mapping[str, Any]) -> None:
        if isinstance(config, Mapping):
            config = MetaWorldConfig.model_validate(dict(config))
        if not isinstance(config, MetaWorldConfig):
            raise TypeError(f"MetaWorldPlugin needs a MetaWorldConfig, got {type(config).__name__}")
        super().__init__(config)

    # ------------------------------------------------------------------ task and constants

    @property
    def task(self) -> str:
        if self.config.task is None:
            raise ValueError(
                f"this config names suite {self.config.suite!r}, not one task: expand it with suite() "
                f"({', '.join(self.config.tasks())})"
            )
        return self.config.task

    @functools.cached_property
    def _mapping(self) -> DeltaPositionMapping:
        return DeltaPositionMapping.from_constants(task_constants(self.task))

    # ------------------------------------------------------------------ EnvPlugin contract

    def spec(self) -> EnvSpec:
        tasks = self.config.tasks()
        constants = {task: task_constants(task) for task in tasks}
        control_dts = {c.control_dt for c in constants.values()}
        if len(control_dts) != 1:  # pragma: no cover - every v3 task steps 5 x 2.5 ms
            raise ValueError(f"suite {self.config.suite!r} mixes control periods {sorted(control_dts)}")
        first = constants[tasks[0]]
        metadata: dict[str, Any] = {
            "versions": package_versions(),
            "task": self.config.task,
            "suite": self.config.suite,
            "tasks": list(tasks),
            "goals": self.config.goals,
            "mt1_seed": self.config.mt1_seed,
            "terminate_on_success": self.config.terminate_on_success,
            "success_definition": SUCCESS_DEFINITION,
            "action": "xyz: mocap delta / action_scale in [-1, 1]; 4th: gripper ctrl in [-1, 1] (+1 closes)",
            "action_scale": first.action_scale,
            "mocap_low": list(first.mocap_low),
            "mocap_high": list(first.mocap_high),
            "trajectory": f"{TRAJECTORY_KEY} = (commanded mocap xyz after the action, gripper command)",
        }
        if self.config.task is not None:
            metadata["expert"] = f"metaworld.policies.{MetaWorldExpert(self.config.task).policy_name}"
        return EnvSpec(
            gym_id=GYM_ID,
            control_dt=first.control_dt,
            max_episode_steps=self.config.max_episode_steps,
            record_shapes=dict(RECORD_SHAPES),
            obs_key="obs",
            action_dim=4,
            action_mapping=ActionMapping(
                trajectory=TRAJECTORY_KEY,
                trajectory_dim=COMMAND_DIM,
                command="position",
                initial_state="commanded",
            ),
            score_name="success",
            metadata=metadata,
        )

    def make_env(self, render_mode: str | None = None, **kwargs: Any) -> gymnasium.Env:
        """``gymnasium.make("fodmp/MetaWorld-v0", ...)`` for this config's task; keyword arguments
        override the config fields named in ``ENV_OVERRIDES`` (e.g. ``max_episode_steps``)."""
        config = self._overridden(kwargs)
        return gymnasium.make(
            GYM_ID,
            max_episode_steps=config.max_episode_steps,
            task=self.task,
            goals=config.goals,
            mt1_seed=config.mt1_seed,
            terminate_on_success=config.terminate_on_success,
            render_mode=render_mode,
            render_size=config.render_size,
            camera_name=config.camera_name,
        )

    def make_expert(self) -> MetaWorldExpert:
        return MetaWorldExpert(self.task)

    def record(self, obs: Any, info: Mapping[str, Any]) -> dict[str, np.ndarray]:
        observation = np.asarray(obs, dtype=np.float32)
        if observation.shape != (OBS_DIM,):
            raise ValueError(f"a MetaWorld observation has shape ({OBS_DIM},), got {observation.shape}")
        missing = [key for key in ("ee_command", "ee_command_vel") if key not in info]
        if missing:
            raise ValueError(f"info lacks {missing}: the env was not made by MetaWorldPlugin.make_env ({GYM_ID})")
        return {
            "obs": observation,
            "ee_pos": observation[0:3].copy(),
            "gripper": observation[3:4].copy(),
            "ee_command": np.asarray(info["ee_command"], dtype=np.float32),
            "ee_command_vel": np.asarray(info["ee_command_vel"], dtype=np.float32),
        }

    def trajectory_target(self, record: StepRecord, action: np.ndarray) -> np.ndarray:
        """The command ``action`` sets: ``clip(mocap + clip(a[:3]) * action_scale)`` and ``clip(a[3])``."""
        return self._mapping.target(_command(record), action).astype(np.float32)

    def action_from_plan(self, pos: np.ndarray, vel: np.ndarray, record: StepRecord) -> np.ndarray:
        """Delta ``(pos[:3] - mocap) / action_scale`` clipped to [-1, 1], gripper ``pos[3]`` clipped.

        ``vel`` is not needed: MetaWorld is position commanded and the next plan point is one step ahead.
        """
        return self._mapping.action(_command(record), pos)

    def measured_trajectory_state(self, record: StepRecord) -> tuple[np.ndarray, np.ndarray]:
        """The command in force and its rate, read from the simulator (see README: why not the hand)."""
        velocity = np.asarray(record["ee_command_vel"], dtype=np.float32).reshape(COMMAND_DIM)
        return _command(record).astype(np.float32), velocity

    def suite(self) -> list[tuple[str, PluginConfig]]:
        if self.config.suite is None:
            return []
        return [(task, self.config.model_copy(update={"task": task, "suite": None})) for task in self.config.tasks()]

    def render_episode(self, episode: Mapping[str, np.ndarray], seed: int, size: int = 256) -> Iterator[np.ndarray]:
        """Replay a recorded episode from ``reset(seed)`` with its stored actions; ``len(action) + 1`` frames.

        Replaying actions is exact: the seed fixes the initial state, stored actions are the float32
        values that were executed, and MuJoCo is deterministic on one build. A first observation that
        does not match ``episode["obs"][0]`` means a wrong seed or config and raises a ValueError.
        """
        if "action" not in episode:
            raise ValueError(f"episode needs an 'action' array to replay; it has {sorted(episode)}")
        actions = np.asarray(episode["action"], dtype=np.float32)
        if actions.ndim != 2 or actions.shape[1] != 4:
            raise ValueError(f"episode['action'] must be [T, 4], got {list(actions.shape)}")
        limit = task_constants(self.task).max_path_length
        if len(actions) > limit:
            raise ValueError(f"episode has {len(actions)} actions; MetaWorld episodes end at {limit} steps")
        return self._replay(episode, actions, seed, size, limit)

    def _replay(
        self, episode: Mapping[str, np.ndarray], actions: np.ndarray, seed: int, size: int, limit: int
    ) -> Iterator[np.ndarray]:
        env = self.make_env(
            render_mode="rgb_array", render_size=size, max_episode_steps=limit, terminate_on_success=False
        )
        try:
            obs, _ = env.reset(seed=seed)
            recorded = np.asarray(episode["obs"], dtype=np.float32) if "obs" in episode else None
            if recorded is not None and not np.allclose(recorded[0], obs, atol=1e-5):
                raise ValueError(
                    f"reset(seed={seed}) does not reproduce the episode's first observation: wrong seed, "
                    f"or it was recorded with another env config (task {self.task!r}, goals "
                    f"{self.config.goals!r}, mt1_seed {self.config.mt1_seed})"
                )
            yield env.render()
            for action in actions:
                env.step(action)
                yield env.render()
        finally:
            env.close()

    # ------------------------------------------------------------------ helpers

    def _overridden(self, overrides: Mapping[str, Any]) -> MetaWorldConfig:
        unknown = sorted(set(overrides) - ENV_OVERRIDES)
        if unknown:
            accepted = ", ".join(sorted(ENV_OVERRIDES))
            raise ValueError(f"make_env: unknown keyword {unknown}; accepted: {accepted}")
        if not overrides:
            return self.config
        try:
            return MetaWorldConfig.model_validate({**self.config.model_dump(), **overrides})
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, err['loc']))}: {err['msg']}" for err in exc.errors())
            raise ValueError(f"make_env: bad override ({problems})") from None


def _command(record: StepRecord) -> np.ndarray:
    if "ee_command" not in record:
        raise ValueError(f"record lacks 'ee_command' (has {sorted(record)}); MetaWorldPlugin.record makes it")
    return np.asarray(record["ee_command"], dtype=np.float64).reshape(COMMAND_DIM)
