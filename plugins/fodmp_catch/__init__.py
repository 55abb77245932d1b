"""Ball catching in MuJoCo as a fodmp env plugin: a net on a Cartesian gantry intercepts thrown balls.

Importing this package registers the gymnasium id ``fodmp/Catch-v0``. Recipe fields (the ``env:``
section) are those of :class:`CatchConfig`. The action is a Cartesian velocity command for the net;
the decoder models end-effector target positions (``ee_target = ee_pos + action * control_dt``) and
the decoded positions become velocity commands again through the exact inverse. See README.md beside
this file for the model, the throws, the noise, success and the expert.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import gymnasium
import numpy as np
from pydantic import ValidationError

from fodmp_catch.config import LEVEL_NAMES, LEVELS, CatchConfig
from fodmp_catch.env import GYM_ID, OBS_DIM, CatchEnv, register_gym_env, scene_geometry
from fodmp_catch.expert import CatchExpert, ExpertSettings
from fodmp_catch.model import BALL_MASS, BALL_RADIUS, NET_INNER
from fodmp_cli.api import ActionMapping, EnvPlugin, EnvSpec, PluginConfig, StepRecord

__all__ = [
    "GYM_ID",
    "LEVELS",
    "LEVEL_NAMES",
    "RECORD_SHAPES",
    "CatchConfig",
    "CatchEnv",
    "CatchExpert",
    "CatchPlugin",
    "ExpertSettings",
]

DEFAULT_MAX_EPISODE_STEPS = 100
register_gym_env(DEFAULT_MAX_EPISODE_STEPS)

#: what record() stores per step (all float32)
RECORD_SHAPES: dict[str, tuple[int, ...]] = {
    "obs": (OBS_DIM,),  # the policy observation (see OBS_LAYOUT)
    "ee_pos": (3,),  # the net's centre, world frame (obs[6:9])
    "ee_vel": (3,),  # its measured velocity (obs[9:12])
    "ball_pos": (3,),  # the ball's true centre: for replays and analysis, never observed by a policy
}
TRAJECTORY_KEY = "ee_target"
OBS_LAYOUT = (
    "ball position estimate xyz (0:3), ball velocity estimate xyz (3:6), net centre xyz (6:9), "
    "net velocity xyz (9:12), released flag (12); world frame: x lateral, y towards the thrower, z up"
)
SUCCESS_DEFINITION = (
    "the ball comes to rest in the net before the episode ends: its centre inside the net's inner volume "
    "(0.26 x 0.22 x 0.20 m) and slower than success_speed relative to the net at the ends of consecutive control "
    "steps spanning success_hold seconds; touching the floor or leaving the scene's bounds ends the episode as a "
    "failure"
)
SCORE_DEFINITION = (
    "per step 1 after a catch, else 0.9 * max(0, 1 - d / 0.5) with d the distance (m) between the ball's and "
    "the net's centres; an episode's score is the max over its steps"
)


def _versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for dist in ("mujoco", "gymnasium"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:  # pragma: no cover - both are dependencies of fodmp
            out[dist] = None
    return out


class CatchPlugin(EnvPlugin):
    """The catch env, its interception expert and the velocity action mapping (see README.md)."""

    Config = CatchConfig
    config: CatchConfig

    def __init__(self, config: PluginConfig | Mapping[str, Any]) -> None:
        if isinstance(config, Mapping):
            config = CatchConfig.model_validate(dict(config))
        if not isinstance(config, CatchConfig):
            raise TypeError(f"CatchPlugin needs a CatchConfig, got {type(config).__name__}")
        super().__init__(config)

    # ------------------------------------------------------------------ EnvPlugin contract

    def spec(self) -> EnvSpec:
        config = self.config
        geometry = scene_geometry(config)
        levels = {
            level.name: {"offset": list(level.offset), "flight_time": list(level.flight_time)}
            for level in config.levels()
        }
        return EnvSpec(
            gym_id=GYM_ID,
            control_dt=config.control_dt,
            max_episode_steps=config.max_episode_steps,
            record_shapes=dict(RECORD_SHAPES),
            obs_key="obs",
            action_dim=3,
            action_mapping=ActionMapping(
                trajectory=TRAJECTORY_KEY, trajectory_dim=3, command="velocity", initial_state="commanded"
            ),
            score_name="catch_score",
            metadata={
                "task": "catch",
                "versions": _versions(),
                "difficulty": config.difficulty,
                "levels": levels,
                "mixed_levels": "level = ('easy', 'medium', 'hard')[episode seed % 3]",
                "success_definition": SUCCESS_DEFINITION,
                "success_speed": config.success_speed,
                "success_hold": config.success_hold,
                "score": SCORE_DEFINITION,
                "terminate_on_success": config.terminate_on_success,
                "obs_layout": OBS_LAYOUT,
                "action": "net velocity command (m/s, xyz); the env limits speed to v_max and acceleration to a_max",
                "trajectory": f"{TRAJECTORY_KEY} = ee_pos + action * control_dt (the point the command aims at)",
                "v_max": config.v_max,
                "a_max": config.a_max,
                "net_start": list(geometry.start),
                "workspace_low": geometry.low().tolist(),
                "workspace_high": geometry.high().tolist(),
                "net_inner_size": list(NET_INNER),
                "ball": {"radius": BALL_RADIUS, "mass": BALL_MASS},
                "physics_dt": config.physics_dt,
                "air_drag": config.air_drag,
                "noise": {
                    "pos_std": [config.noise_pos_start, config.noise_pos_end],
                    "vel_std": [config.noise_vel_start, config.noise_vel_end],
                    "decay_s": config.noise_decay,
                    "model": "std(tau) = end + (start - end) exp(-tau / decay), tau = time since release; white",
                },
                "expert": "fodmp_catch.expert.CatchExpert (Kalman filter, time-optimal-style interception, give)",
            },
        )

    def make_env(self, render_mode: str | None = None, **kwargs: Any) -> gymnasium.Env:
        """``gymnasium.make("fodmp/Catch-v0", ...)`` for this config; keyword arguments override config
        fields (e.g. ``difficulty="hard"``, ``max_episode_steps=150``)."""
        config = self._overridden(kwargs)
        fields = config.model_dump(exclude={"max_episode_steps"})
        return gymnasium.make(GYM_ID, max_episode_steps=config.max_episode_steps, render_mode=render_mode, **fields)

    def make_expert(self) -> CatchExpert:
        return CatchExpert(self.config)

    def record(self, obs: Any, info: Mapping[str, Any]) -> dict[str, np.ndarray]:
        observation = np.asarray(obs, dtype=np.float32)
        if observation.shape != (OBS_DIM,):
            raise ValueError(f"a catch observation has shape ({OBS_DIM},), got {observation.shape}")
        if "ball_pos" not in info:
            raise ValueError(f"info lacks 'ball_pos': the env was not made by CatchPlugin.make_env ({GYM_ID})")
        return {
            "obs": observation,
            "ee_pos": observation[6:9].copy(),
            "ee_vel": observation[9:12].copy(),
            "ball_pos": np.asarray(info["ball_pos"], dtype=np.float32),
        }

    def trajectory_target(self, record: StepRecord, action: np.ndarray) -> np.ndarray:
        """``ee_pos + action * control_dt``: where the velocity command aims one control step ahead."""
        velocity = np.asarray(action, dtype=np.float64).reshape(3)
        return (_ee_pos(record) + velocity * self.config.control_dt).astype(np.float32)

    def action_from_plan(self, pos: np.ndarray, vel: np.ndarray, record: StepRecord) -> np.ndarray:
        """``(pos - ee_pos) / control_dt``, the exact inverse of :meth:`trajectory_target` (``vel`` unused:
        the plan point one step ahead fixes the command; the env limits speed and acceleration)."""
        target = np.asarray(pos, dtype=np.float64).reshape(3)
        return ((target - _ee_pos(record)) / self.config.control_dt).astype(np.float32)

    def measured_trajectory_state(self, record: StepRecord) -> tuple[np.ndarray, np.ndarray]:
        """The net's measured centre and velocity."""
        velocity = np.asarray(record["ee_vel"], dtype=np.float32).reshape(3)
        return _ee_pos(record).astype(np.float32), velocity

    def score(self, info: Mapping[str, Any]) -> float:
        return float(info.get("score", float(self.is_success(info))))

    def episode_group(self, info: Mapping[str, Any]) -> str | None:
        """The throw's difficulty level: evaluation reports give success per level (the paper's protocol)."""
        level = info.get("difficulty")
        return None if level is None else str(level)

    def render_episode(self, episode: Mapping[str, np.ndarray], seed: int, size: int = 256) -> Iterator[np.ndarray]:
        """One frame per recorded step, placing the net and the ball where ``ee_pos`` and ``ball_pos``
        say (no simulation, so the frames are the recorded states exactly); ``seed`` is not needed."""
        missing = [key for key in ("ee_pos", "ball_pos") if key not in episode]
        if missing:
            raise ValueError(f"a catch episode needs {missing} to render; it has {sorted(episode)}")
        ee_pos = np.asarray(episode["ee_pos"], dtype=np.float64)
        ball_pos = np.asarray(episode["ball_pos"], dtype=np.float64)
        if ee_pos.ndim != 2 or ee_pos.shape[1] != 3 or ball_pos.shape != ee_pos.shape:
            raise ValueError(f"episode ee_pos and ball_pos must both be [T, 3], got {ee_pos.shape}, {ball_pos.shape}")
        return self._replay(ee_pos, ball_pos, size)

    def _replay(self, ee_pos: np.ndarray, ball_pos: np.ndarray, size: int) -> Iterator[np.ndarray]:
        env = CatchEnv(render_mode="rgb_array", config=self.config)
        try:
            for net, ball in zip(ee_pos, ball_pos, strict=True):
                env.set_scene(net, ball)
                yield env.render_frame(size)
        finally:
            env.close()

    # ------------------------------------------------------------------ helpers

    def _overridden(self, overrides: Mapping[str, Any]) -> CatchConfig:
        if not overrides:
            return self.config
        unknown = sorted(set(overrides) - set(CatchConfig.model_fields))
        if unknown:
            raise ValueError(f"make_env: unknown keyword {unknown}; accepted: the CatchConfig fields")
        try:
            return CatchConfig.model_validate({**self.config.model_dump(), **overrides})
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, err['loc']))}: {err['msg']}" for err in exc.errors())
            raise ValueError(f"make_env: bad override ({problems})") from None


def _ee_pos(record: StepRecord) -> np.ndarray:
    if "ee_pos" not in record:
        raise ValueError(f"record lacks 'ee_pos' (has {sorted(record)}); CatchPlugin.record makes it")
    return np.asarray(record["ee_pos"], dtype=np.float64).reshape(3)
