"""The gymnasium env ``fodmp/Catch-v0``: catch a thrown tennis ball with a net on a Cartesian gantry.

Step: the action is a Cartesian velocity command for the net (m/s, 3-D). The env, not the policy,
enforces the actuation limits at every physics substep (2 ms by default, 10 per 20 ms control step):

1. the command is scaled to speed ``<= v_max``;
2. towards a workspace edge, each axis's command is capped at ``sqrt(2 * 0.55 a_max * room)`` (``room``
   the distance left to the edge), so the net brakes in time and stops at the edge; the joint ranges
   are a hard stop behind that;
3. the servo reference velocity moves towards the capped command by at most ``a_max * physics_dt``
   (a vector limit: speed and acceleration are Euclidean norms, as for an arm's end effector);
4. high-gain velocity servos on the three slides track the reference (time constant ~1 ms; a first
   order lag, so the net's measured speed and acceleration never exceed the reference's).

Throw: the ball is held at the release point for ``release_wait`` (the robot sees it, still), then
released with the throw's velocity (:mod:`fodmp_catch.throws`) and flies under gravity (plus the
optional quadratic drag, applied as a force every substep).

Observation (13-D float32): the tracker's ball position estimate (3) and velocity estimate (3), the
net's centre position (3) and velocity (3), all in world coordinates, and the released flag (1).
Before the release the estimate is the held ball, exactly, with velocity 0. In flight the tracker
(:mod:`fodmp_catch.tracker`) detects the ball with white Gaussian noise whose std decays with the time
``tau`` since the release, ``std(tau) = end + (start - end) exp(-tau / noise_decay)`` (position and
velocity separately), and reports its Kalman-filtered estimate (``tracker: filtered``, default; ``raw``
reports the detections). The noise comes from a generator seeded by the throw's ``noise_seed``, so an
episode is a function of its seed (or of its replayed throw).

Success (``info["is_success"]``): the ball's centre lies inside the net's inner volume and moves
slower than ``success_speed`` relative to the net, at the ends of consecutive control steps spanning
``success_hold`` seconds (0.3 m/s for 0.1 s: 5 steps at 50 Hz); once reached it stays true.
Failure, which terminates the episode: the ball touches the floor (checked every substep), or leaves
the scene's bounds (more than 0.5 m beside the net's travel, 0.4 m behind it, or above 6 m).
Score (``info["score"]``, per step): 1 after a catch, else ``0.9 * max(0, 1 - d / 0.5)`` with ``d`` the
distance from the ball's centre to the net's centre; an episode's score is its maximum over steps.
Reward = score.

``reset(seed=s)`` draws the throw from a generator seeded by ``s`` (the level, for ``mixed``, is
``("easy", "medium", "hard")[s % 3]``); ``info["throw"]`` holds what was drawn, and
``reset(options={"throw": info["throw"]})`` replays it exactly. ``info["difficulty"]`` is the level.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from fodmp_catch.config import CatchConfig
from fodmp_catch.model import BALL_RADIUS, NET_INNER, Geometry, build_model
from fodmp_catch.throws import RELEASE_HEIGHT, Throw, ThrowOptions, draw_throw, parse_throw
from fodmp_catch.tracker import BallTracker

GYM_ID = "fodmp/Catch-v0"
OBS_DIM = 13
#: bound of every observation entry (m or m/s), for the declared observation space
OBS_BOUND = 50.0
#: score of a miss decays to 0 at this distance (m) between the ball's and the net's centres
SCORE_RADIUS = 0.5
#: a miss scores at most this much
MISS_SCORE_MAX = 0.9
#: how far (m) the ball may go beside / behind the net's travel before the episode fails
BOUNDS_SIDE, BOUNDS_BEHIND, BOUNDS_TOP = 0.5, 0.4, 6.0
#: fraction of a_max the servo reference brakes with towards a workspace edge: three axes braking at once
#: still fit the a_max budget (sqrt(3) * 0.55 < 1)
EDGE_BRAKING = 0.55
#: the ball touches the floor when its centre is this close (m) above its radius
FLOOR_CONTACT = 1e-3


def register_gym_env(max_episode_steps: int) -> None:
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ID, entry_point="fodmp_catch.env:CatchEnv", max_episode_steps=max_episode_steps)


def scene_geometry(config: CatchConfig) -> Geometry:
    """The net's start (centre of x travel, ``y = 0``, ``start_height``) and its joint ranges."""
    half_w, half_h, depth = config.workspace_width / 2, config.workspace_height / 2, config.workspace_depth
    return Geometry(
        start=(0.0, 0.0, config.start_height),
        ranges=((-half_w, half_w), (-0.75 * depth, 0.25 * depth), (-half_h, half_h)),
        thrower=(0.0, config.throw_distance, RELEASE_HEIGHT),
    )


class CatchEnv(gymnasium.Env):
    """Entry point of ``fodmp/Catch-v0``; keyword arguments are :class:`CatchConfig` fields."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self, render_mode: str | None = None, config: CatchConfig | Mapping[str, Any] | None = None, **fields: Any
    ) -> None:
        if config is None:
            config = CatchConfig(**fields)
        elif isinstance(config, Mapping):
            config = CatchConfig(**{**dict(config), **fields})
        elif fields:
            config = CatchConfig(**{**config.model_dump(), **fields})
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config: CatchConfig = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / config.control_dt}
        self.geometry = scene_geometry(config)
        self.model = build_model(self.geometry, config.physics_dt)
        self.data = mujoco.MjData(self.model)
        self._start = np.asarray(self.geometry.start, dtype=np.float64)
        self._low_rel = np.array([r[0] for r in self.geometry.ranges])
        self._high_rel = np.array([r[1] for r in self.geometry.ranges])
        self._low, self._high = self._start + self._low_rel, self._start + self._high_rel
        self._throw_options = ThrowOptions(config, self._start, self._low, self._high)
        self._net_site = self.model.site("net_centre").id
        self._ball_body = self.model.body("ball").id
        self._h = config.physics_dt
        self._dv_max = config.a_max * config.physics_dt
        inner = np.asarray(NET_INNER) / 2
        self._inner_half = inner
        self._bounds_low = np.array([self._low[0] - BOUNDS_SIDE, self._low[1] - BOUNDS_BEHIND, -np.inf])
        self._bounds_high = np.array([self._high[0] + BOUNDS_SIDE, np.inf, BOUNDS_TOP])
        self.action_space = spaces.Box(-config.v_max, config.v_max, shape=(3,), dtype=np.float32)
        # generous finite bounds: positions stay within a few metres (the episode ends when the ball leaves the
        # scene), speeds within ~15 m/s
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(OBS_DIM,), dtype=np.float32)
        self._renderer: mujoco.Renderer | None = None
        # episode state (set by reset)
        self.throw: Throw | None = None
        self._throw_info: dict[str, Any] = {}
        self._episode_seed: int | None = None
        self._v_ref = np.zeros(3)
        self._release_velocity = np.zeros(3)
        self._release_pos = np.zeros(3)
        self._release_substep = 0
        self._substep = 0
        self._released = False
        self._rest_time = 0.0
        self._caught = False
        self._failure: str | None = None
        self._tracker = BallTracker(self.config, np.random.default_rng(0))
        self._obs = np.zeros(OBS_DIM, dtype=np.float32)
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        throw_option = options.pop("throw", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; the only one is 'throw'")
        # an unseeded reset continues the env's seeded stream (gymnasium's convention)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        if throw_option is None:
            level = self.config.level_for_seed(episode_seed)
            throw = draw_throw(np.random.default_rng(episode_seed), level, self._throw_options)
        else:
            throw = parse_throw(throw_option, self._throw_options)
        self._episode_seed = episode_seed
        self.throw = throw
        self._throw_info = throw.as_info()
        self._release_pos = np.asarray(throw.release_pos, dtype=np.float64)
        self._release_velocity = np.asarray(throw.release_vel, dtype=np.float64)
        self._release_substep = round(throw.release_wait / self._h)
        self._substep = 0
        self._released = False
        self._rest_time = 0.0
        self._caught = False
        self._failure = None
        self._tracker = BallTracker(self.config, np.random.default_rng(throw.noise_seed))
        self._v_ref = np.zeros(3)
        mujoco.mj_resetData(self.model, self.data)
        self._hold_ball()
        mujoco.mj_forward(self.model, self.data)
        self._obs = self._observe()
        return self._obs.copy(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.throw is None:
            raise RuntimeError("call reset() before step()")
        command = np.asarray(action, dtype=np.float64).reshape(-1)
        if command.shape != (3,) or not np.all(np.isfinite(command)):
            raise ValueError(f"a catch action is 3 finite numbers (net velocity m/s), got {action!r}")
        speed = float(np.linalg.norm(command))
        if speed > self.config.v_max:
            command = command * (self.config.v_max / speed)
        model, data = self.model, self.data
        touched_floor = False
        for _ in range(self.config.substeps):
            if not self._released:
                if self._substep >= self._release_substep:
                    self._released = True
                    data.qvel[3:6] = self._release_velocity
                else:
                    self._hold_ball()
            data.ctrl[:] = self._servo_reference(command)
            if self._released and self.config.air_drag > 0.0:
                velocity = data.qvel[3:6]
                drag = -self.config.air_drag * float(np.linalg.norm(velocity)) * velocity
                data.xfrc_applied[self._ball_body, :3] = model.body_mass[self._ball_body] * drag
            mujoco.mj_step(model, data)
            self._substep += 1
            if data.qpos[5] - BALL_RADIUS < FLOOR_CONTACT:
                touched_floor = True
        self._obs = self._observe()
        inside, relative_speed = self._ball_in_net()
        if inside and relative_speed < self.config.success_speed:
            self._rest_time += self.config.control_dt
        else:
            self._rest_time = 0.0
        if not self._caught and self._rest_time >= self.config.success_hold - 1e-9 and inside:
            self._caught = True
        if self._failure is None and not self._caught:
            ball = data.qpos[3:6]
            if touched_floor:
                self._failure = "floor"
            elif np.any(ball < self._bounds_low) or np.any(ball > self._bounds_high):
                self._failure = "out_of_bounds"
        info = self._info(inside)
        terminated = self._failure is not None or (self._caught and self.config.terminate_on_success)
        return self._obs.copy(), float(info["score"]), bool(terminated), False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without render_mode; make the env with render_mode='rgb_array'")
            return None
        return self.render_frame(self.config.render_size)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ rendering

    def render_frame(self, size: int) -> np.ndarray:
        """The current scene from ``config.camera_name`` as ``[size, size, 3]`` uint8."""
        if self._renderer is None or self._renderer.height != size:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = mujoco.Renderer(self.model, height=size, width=size)
        self._renderer.update_scene(self.data, camera=self.config.camera_name)
        return np.ascontiguousarray(self._renderer.render())

    def set_scene(self, ee_pos: np.ndarray, ball_pos: np.ndarray) -> None:
        """Place the net's centre and the ball (world coordinates) without simulating: for replays."""
        self.data.qpos[0:3] = np.asarray(ee_pos, dtype=np.float64) - self._start
        self.data.qpos[3:6] = np.asarray(ball_pos, dtype=np.float64)
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ internals

    def _hold_ball(self) -> None:
        self.data.qpos[3:6] = self._release_pos
        self.data.qpos[6:10] = (1.0, 0.0, 0.0, 0.0)
        self.data.qvel[3:9] = 0.0

    def _servo_reference(self, command: np.ndarray) -> np.ndarray:
        """Move the servo reference towards ``command`` within the speed, acceleration and edge limits."""
        position = self.data.qpos[0:3]
        a_max = self.config.a_max
        room_high = np.maximum(self._high_rel - position, 0.0)
        room_low = np.maximum(position - self._low_rel, 0.0)
        # brake for the edge at EDGE_BRAKING of a_max, so the rate limit has room to spare when the other
        # axes change too
        brake = 2.0 * EDGE_BRAKING * a_max
        cap_low, cap_high = -np.sqrt(brake * room_low), np.sqrt(brake * room_high)
        target = np.clip(command, cap_low, cap_high)
        # an axis moving faster towards an edge than its braking curve allows is brought back onto the curve
        # first; what is left of the acceleration budget moves the reference towards the command
        urgent = _limit_norm(np.clip(self._v_ref, cap_low, cap_high) - self._v_ref, self._dv_max)
        reference = self._v_ref + urgent
        budget = max(self._dv_max - float(np.linalg.norm(urgent)), 0.0)  # |urgent + rest| <= |urgent| + |rest|
        change = urgent + _limit_norm(target - reference, budget)
        self._v_ref = self._v_ref + change
        return self._v_ref

    def _time_since_release(self) -> float | None:
        if not self._released:
            return None
        return (self._substep - self._release_substep) * self._h

    def _observe(self) -> np.ndarray:
        data = self.data
        tau = self._time_since_release() or 0.0
        estimate = self._tracker.observe(self._released, data.qpos[3:6].copy(), data.qvel[3:6].copy(), tau)
        return np.concatenate(
            [estimate, data.site_xpos[self._net_site], data.qvel[0:3], [float(self._released)]]
        ).astype(np.float32)

    def _ball_in_net(self) -> tuple[bool, float]:
        relative = self.data.qpos[3:6] - self.data.site_xpos[self._net_site]
        inside = bool(np.all(np.abs(relative) <= self._inner_half))
        relative_speed = float(np.linalg.norm(self.data.qvel[3:6] - self.data.qvel[0:3]))
        return inside, relative_speed

    def _info(self, inside: bool | None = None) -> dict[str, Any]:
        data = self.data
        ball_pos = data.qpos[3:6].copy()
        net_pos = data.site_xpos[self._net_site].copy()
        distance = float(np.linalg.norm(ball_pos - net_pos))
        if inside is None:
            inside = self._ball_in_net()[0]
        score = 1.0 if self._caught else MISS_SCORE_MAX * max(0.0, 1.0 - distance / SCORE_RADIUS)
        return {
            "is_success": self._caught,
            "failure": self._failure,
            "difficulty": self._throw_info.get("level"),
            "throw": {k: (list(v) if isinstance(v, list) else v) for k, v in self._throw_info.items()},
            "episode_seed": self._episode_seed,
            "released": self._released,
            "time": self._substep * self._h,
            "time_since_release": self._time_since_release(),
            "ee_pos": net_pos,
            "ee_vel": data.qvel[0:3].copy(),
            "ball_pos": ball_pos,
            "ball_vel": data.qvel[3:6].copy(),
            "ball_in_net": inside,
            "ball_net_distance": distance,
            "rest_time": self._rest_time,
            "score": score,
        }


def _limit_norm(vector: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector * (limit / norm) if norm > limit else vector
