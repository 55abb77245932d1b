"""The ``pusht`` env plugin: Diffusion Policy's Push-T on pymunk 7, with a planning expert.

Importing this package registers the gymnasium id ``fodmp/PushT-v0``. Recipe fields (the ``env:``
section) are those of :class:`PushTConfig`. Datasets follow Diffusion Policy's layout:
``data/state [N, 5]``, ``data/keypoint [N, 9, 2]``, ``data/action [N, 2]``, ``data/n_contacts [N, 1]``,
plus ``data/agent_pos``, ``data/agent_vel`` and, in keypoints mode, the 20-D policy observation
``data/obs``.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Literal

import gymnasium
import numpy as np
from pydantic import Field

from fodmp_cli.api import ActionMapping, EnvPlugin, EnvSpec, Expert, PluginConfig, StepRecord
from fodmp_pusht import geometry, physics
from fodmp_pusht.env import PushTEnv, keypoint_obs
from fodmp_pusht.expert import ExpertSettings, PushTExpert

__all__ = ["GYM_ID", "PushTConfig", "PushTEnv", "PushTExpert", "PushTPlugin"]

GYM_ID = "fodmp/PushT-v0"
DEFAULT_MAX_EPISODE_STEPS = 300

if GYM_ID not in gymnasium.registry:
    gymnasium.register(id=GYM_ID, entry_point="fodmp_pusht.env:PushTEnv", max_episode_steps=DEFAULT_MAX_EPISODE_STEPS)


class PushTConfig(PluginConfig):
    obs_mode: Literal["state", "keypoints"] = Field(
        "keypoints", description="policy observation: 20-D keypoints + agent (keypoints) or 5-D state"
    )
    max_episode_steps: int = Field(DEFAULT_MAX_EPISODE_STEPS, ge=1, description="env steps before truncation")
    render_size: int = Field(256, ge=16, le=2048, description="pixels of rendered frames (square)")
    terminate_on_success: bool = Field(True, description="end an episode once coverage > 0.95")
    expert_travel_speed: float = Field(
        25.0, gt=0, le=100, description="expert's top speed between pushes, px per env step"
    )
    expert_push_speed: float = Field(12.0, gt=0, le=50, description="expert's top pushing speed, px per env step")
    expert_accel: float = Field(8.0, gt=0, le=50, description="expert's target acceleration, px per step^2")


def _version(package: str) -> str | None:
    try:
        return version(package)
    except PackageNotFoundError:
        return None


class PushTPlugin(EnvPlugin):
    Config = PushTConfig

    def __init__(self, config: PluginConfig) -> None:
        if not isinstance(config, PushTConfig):
            raise ValueError(f"PushTPlugin needs a PushTConfig, got {type(config).__name__}")
        super().__init__(config)
        self.cfg: PushTConfig = config

    def spec(self) -> EnvSpec:
        shapes: dict[str, tuple[int, ...]] = {
            "state": (5,),
            "keypoint": (geometry.N_KEYPOINTS, 2),
            "agent_pos": (2,),
            "agent_vel": (2,),
            "n_contacts": (1,),
        }
        if self.cfg.obs_mode == "keypoints":
            shapes["obs"] = (2 * geometry.N_KEYPOINTS + 2,)
        return EnvSpec(
            gym_id=GYM_ID,
            control_dt=1.0 / physics.CONTROL_HZ,
            max_episode_steps=self.cfg.max_episode_steps,
            record_shapes=shapes,
            obs_key="obs" if self.cfg.obs_mode == "keypoints" else "state",
            action_dim=2,
            action_mapping=ActionMapping(
                trajectory="action", trajectory_dim=2, command="position", initial_state="commanded"
            ),
            score_name="max_coverage",
            metadata={
                "task": "pusht",
                "obs_mode": self.cfg.obs_mode,
                "pymunk": _version("pymunk"),
                "shapely": _version("shapely"),
                "gymnasium": _version("gymnasium"),
                "sim_hz": physics.SIM_HZ,
                "control_hz": physics.CONTROL_HZ,
                "pd_gains": [physics.K_P, physics.K_V],
                "goal_pose": geometry.GOAL_POSE.tolist(),
                "success": f"coverage > {geometry.SUCCESS_COVERAGE}",
                "score": "max over steps of clip(coverage / 0.95, 0, 1)",
                "terminate_on_success": self.cfg.terminate_on_success,
                "local_keypoints": geometry.LOCAL_KEYPOINTS.tolist(),
                "obs_layout": "keypoints: kp0x, kp0y, ..., kp8x, kp8y, agent x, agent y; state: ax, ay, bx, by, angle",
                "reset": "Diffusion Policy's: RandomState(seed); agent randint [50,450)^2, block [100,400)^2, "
                "angle randn*2pi-pi",
            },
        )

    def make_env(self, render_mode: str | None = None, **kwargs: Any) -> Any:
        options: dict[str, Any] = {
            "obs_mode": self.cfg.obs_mode,
            "render_size": self.cfg.render_size,
            "terminate_on_success": self.cfg.terminate_on_success,
            "max_episode_steps": self.cfg.max_episode_steps,
        }
        options.update(kwargs)
        return gymnasium.make(GYM_ID, render_mode=render_mode, **options)

    def make_expert(self) -> Expert:
        return PushTExpert(
            ExpertSettings(
                travel_speed=self.cfg.expert_travel_speed,
                max_push_speed=self.cfg.expert_push_speed,
                accel=self.cfg.expert_accel,
            )
        )

    def record(self, obs: Any, info: Mapping[str, Any]) -> dict[str, np.ndarray]:
        for key in ("agent_pos", "block_pose"):
            if key not in info:
                raise ValueError(f"Push-T info lacks {key!r}; record() needs the info returned by the env")
        agent = np.asarray(info["agent_pos"], dtype=np.float64)
        pose = np.asarray(info["block_pose"], dtype=np.float64)
        state = np.array([agent[0], agent[1], pose[0], pose[1], pose[2] % (2 * np.pi)])
        out = {
            "state": state.astype(np.float32),
            "keypoint": geometry.keypoints(pose).astype(np.float32),
            "agent_pos": agent.astype(np.float32),
            "agent_vel": np.asarray(info.get("agent_vel", (0.0, 0.0)), dtype=np.float32),
            "n_contacts": np.array([info.get("n_contacts", 0)], dtype=np.float32),
        }
        if self.cfg.obs_mode == "keypoints":
            out["obs"] = keypoint_obs(agent, pose).astype(np.float32)
        return out

    def trajectory_target(self, record: StepRecord, action: np.ndarray) -> np.ndarray:
        return np.asarray(action, dtype=np.float32).reshape(2).copy()

    def action_from_plan(self, pos: np.ndarray, vel: np.ndarray, record: StepRecord) -> np.ndarray:
        return np.clip(np.asarray(pos, dtype=np.float64).reshape(2), 0.0, geometry.WORKSPACE)

    def measured_trajectory_state(self, record: StepRecord) -> tuple[np.ndarray, np.ndarray]:
        # the trajectory is the commanded target; the agent trails it, so its position and velocity
        # (px/s) are the best measured stand-in
        y0 = np.asarray(record["agent_pos"], dtype=np.float64).reshape(2)
        dy0 = np.asarray(record.get("agent_vel", np.zeros(2)), dtype=np.float64).reshape(2)
        return y0, dy0

    def score(self, info: Mapping[str, Any]) -> float:
        return geometry.normalized_reward(float(info.get("coverage", 0.0)))

    def render_episode(self, episode: Mapping[str, np.ndarray], seed: int, size: int = 256) -> Iterator[np.ndarray]:
        """Replays ``episode["state"]`` (``[T, 5]``) through ``reset_to_state`` per step, drawing the
        step's ``episode["action"]`` (if stored) as a red cross. ``seed`` is not needed: states fix
        every frame."""
        if "state" not in episode:
            raise ValueError(f"a Push-T episode needs a 'state' array to render, found keys {sorted(episode)}")
        states = np.asarray(episode["state"], dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != 5:
            raise ValueError(f"episode 'state' must be [T, 5], got {list(states.shape)}")
        actions = episode.get("action")
        if actions is not None:
            actions = np.asarray(actions, dtype=np.float64)
            if actions.shape != (states.shape[0], 2):
                raise ValueError(f"episode 'action' must be [{states.shape[0]}, 2], got {list(actions.shape)}")
        env = PushTEnv(obs_mode="state", render_mode="rgb_array", render_size=size)
        try:
            for t, state in enumerate(states):
                env.reset(options={"reset_to_state": state})
                env.latest_action = None if actions is None else actions[t]
                yield env.render_frame(size)
        finally:
            env.close()
