"""``PushTEnv``: Diffusion Policy's Push-T as a gymnasium env (registered as ``fodmp/PushT-v0``).

Observation modes:

* ``state``: 5-D ``[agent x, agent y, block x, block y, block angle mod 2 pi]`` (``PushTEnv``).
* ``keypoints``: 20-D, the nine block keypoints (x, y pairs) then the agent position, as the 20 values
  Diffusion Policy's low-dim policies read from ``PushTKeypointsEnv`` (its visibility mask is left out:
  every keypoint is always visible).

Action: absolute agent target ``(x, y)`` in ``[0, 512]^2``, tracked by a PD controller for 10 physics
substeps. Reward ``clip(coverage / 0.95, 0, 1)``; ``terminated`` when coverage > 0.95 (the original's
``done``) unless ``terminate_on_success=False``; truncation is gymnasium's TimeLimit (``max_episode_steps``).

``reset(seed=s)`` draws the initial state exactly as the original does for seed ``s`` (a legacy
``RandomState(s)``), so seed ``s`` here starts where Diffusion Policy's seed ``s`` starts.
``reset(options={"reset_to_state": [ax, ay, bx, by, angle]})`` places the scene exactly there.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fodmp_pusht import geometry, render
from fodmp_pusht.physics import CONTROL_HZ, PushTSim

ObsMode = Literal["state", "keypoints"]
OBS_MODES: tuple[str, ...] = ("state", "keypoints")
_WS = geometry.WORKSPACE
# Observation bounds reach past the workspace: the original reset can place the stem's foot up to ~20 px
# beyond a wall (the block is then pushed back in), and the PD-tracked agent can overshoot an edge target.
_OBS_LOW, _OBS_HIGH = -64.0, _WS + 64.0


def initial_state(seed: int) -> np.ndarray:
    """Diffusion Policy's reset distribution for ``seed``: agent uniform-int [50, 450)^2, block [100, 400)^2,
    angle ``randn * 2 pi - pi`` (wrapped to [0, 2 pi) when observed)."""
    rs = np.random.RandomState(seed=seed)
    return np.array(
        [
            rs.randint(50, 450),
            rs.randint(50, 450),
            rs.randint(100, 400),
            rs.randint(100, 400),
            rs.randn() * 2 * np.pi - np.pi,
        ],
        dtype=np.float64,
    )


def keypoint_obs(agent_pos: np.ndarray, block_pose: np.ndarray) -> np.ndarray:
    """The 20-D keypoint observation: 9 block keypoints flattened (x0, y0, x1, ...) then the agent xy."""
    return np.concatenate([geometry.keypoints(block_pose).reshape(-1), np.asarray(agent_pos, np.float64)])


class PushTEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}  # noqa: RUF012 - gymnasium's API
    reward_range = (0.0, 1.0)

    def __init__(
        self,
        obs_mode: ObsMode = "keypoints",
        render_mode: str | None = None,
        render_size: int = 256,
        render_action: bool = True,
        terminate_on_success: bool = True,
    ) -> None:
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {', '.join(OBS_MODES)}, got {obs_mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if int(render_size) < 1:
            raise ValueError(f"render_size must be a positive number of pixels, got {render_size}")
        self.obs_mode: ObsMode = obs_mode
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.render_action = render_action
        self.terminate_on_success = terminate_on_success
        self.goal_pose = geometry.GOAL_POSE.copy()
        self.action_space = spaces.Box(low=0.0, high=_WS, shape=(2,), dtype=np.float64)
        if obs_mode == "state":
            self.observation_space = spaces.Box(
                low=np.array([_OBS_LOW] * 4 + [0.0]),
                high=np.array([_OBS_HIGH] * 4 + [2 * np.pi]),
                dtype=np.float64,
            )
        else:
            self.observation_space = spaces.Box(low=_OBS_LOW, high=_OBS_HIGH, shape=(20,), dtype=np.float64)
        self.sim = PushTSim()
        self.latest_action: np.ndarray | None = None
        self._n_contacts = 0

    # ---------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        state = options.pop("reset_to_state", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; the only one is 'reset_to_state'")
        if state is None:
            # an unseeded reset continues the env's own seeded stream, so a sequence of resets after one
            # seeded reset is reproducible too
            episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
            state = initial_state(episode_seed)
        # a fresh space per episode: no contact caches or velocities leak from the previous one
        self.sim = PushTSim()
        self.sim.set_state(np.asarray(state, dtype=np.float64))
        self.latest_action = None
        self._n_contacts = 0
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        target = np.asarray(action, dtype=np.float64).reshape(-1)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ValueError(f"a Push-T action is 2 finite numbers (target x, y), got {action!r}")
        self.latest_action = target
        self._n_contacts = self.sim.step(target)
        info = self._info()
        reward = geometry.normalized_reward(info["coverage"])
        terminated = bool(info["is_success"]) and self.terminate_on_success
        return self._obs(), reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; make the env with render_mode='rgb_array'")
            return None
        return self.render_frame(self.render_size)

    def render_frame(self, size: int) -> np.ndarray:
        """The current scene at ``size`` pixels, whatever the env's ``render_mode``."""
        action = self.latest_action if self.render_action else None
        return render.render_state(self.sim.agent_pos, self.sim.block_pose, size, action)

    # ---------------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        if self.obs_mode == "state":
            return self.sim.state()
        return keypoint_obs(self.sim.agent_pos, self.sim.block_pose)

    def _info(self) -> dict[str, Any]:
        pose = self.sim.block_pose
        cov = geometry.coverage(pose)
        return {
            "coverage": cov,
            "is_success": cov > geometry.SUCCESS_COVERAGE,
            "block_pose": pose,
            "agent_pos": self.sim.agent_pos,
            "agent_vel": self.sim.agent_vel,
            "goal_pose": self.goal_pose.copy(),
            "n_contacts": self._n_contacts,
        }
