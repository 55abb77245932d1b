"""A scripted interception planner for the catch env: filter the ball, predict, move the net, give.

It reads only the observation (the tracker's noisy ball estimate, the net's state, the released flag)
and the config (noise model, limits, workspace), and acts only through the velocity command.

Every control step after the release:

1. **Filter.** With the env's default ``tracker: filtered`` the observation is already a filtered estimate,
   which the expert takes as it is. With ``tracker: raw`` (white-noise detections) it runs the same Kalman
   filter itself (``tracker.py``), started from the first estimate in flight plus one pseudo-measurement: the
   ball left the held position it was seen at, some time within the last control step (uniform, so the
   release time is known to ``control_dt / sqrt(12)``).
2. **Predict** when the ball crosses the catching plane (``y`` of the net's start) and where.
3. **Share** the acceleration budget (``0.95 a_max``): the give below takes what its velocity bump
   needs (at least ``min_accel_y`` for corrections in y), the x/z move the rest.
4. **Move** the net's centre to the crossing point in x and z with a time-optimal-style law: speed
   ``min(sqrt(2 a |e|), |e| / 0.04)`` towards the remaining error ``e``, with ``a`` chosen from the time
   left (``1.5 * 4 |e| / T^2``, the triangular profile's acceleration with a margin, at least
   ``min_accel`` and at least what stops the net's current motion within ``|e|``, at most the x/z
   budget), and the command itself rate limited to ``a``. Easy throws get slow, smooth moves; hard
   ones the full acceleration. It aims to arrive ``arrive_early`` seconds before the ball.
5. **Give.** In y the net stands ``give * duration / 4`` in front of the plane, then rides back (-y)
   with the ball on a raised-cosine velocity bump of peak ``give`` over ``give_duration`` seconds
   centred on the crossing, passing the plane as the ball does: that softens the catch. ``give`` is
   ``give_speed`` scaled down to nothing as the spare time of the x/z move (crossing time less the
   rest-to-rest move time) falls from 0.3 s to 0.1 s, and is frozen just before the bump starts; a
   hard throw keeps its whole budget for the interception.
6. **Settle.** After the bump the command ramps to rest at ``settle_accel`` (below g, so a caught ball
   is not thrown up out of the open net).

Re-planning every step with the refined estimate is what makes it catch: the first estimates are off
by centimetres per step of look-ahead, the last ones by millimetres.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fodmp_catch.config import INTERCEPT_MARGIN, CatchConfig
from fodmp_catch.env import scene_geometry
from fodmp_catch.throws import flight, min_move_time
from fodmp_catch.tracker import BallFilter

__all__ = ["CatchExpert", "ExpertSettings"]


@dataclass(frozen=True)
class ExpertSettings:
    arrive_early: float = 0.04  # s before the ball's crossing the x/z move aims to be done
    give_speed: float = 0.8  # m/s peak speed of the net riding back (-y) with the ball, at full budget
    give_duration: float = 0.3  # s of the give's velocity bump, centred on the crossing
    settle_accel: float = 4.0  # m/s^2 ramp to rest after the give
    near_gain_time: float = 0.04  # s: speed = error / this near the target (linear zone of the law)
    min_accel: float = 3.0  # m/s^2 floor of the chosen x/z acceleration
    min_accel_y: float = 2.0  # m/s^2 kept for y corrections when there is no give
    accel_margin: float = 1.5  # chosen acceleration = this x the triangular profile's
    limit_fraction: float = 0.95  # use at most this fraction of v_max and a_max
    z_bias: float = 0.0  # m the net aims below (+) the predicted crossing height


class CatchExpert:
    """The scripted expert ``fodmp collect`` uses for the catch env (see the module docstring)."""

    def __init__(self, config: CatchConfig, settings: ExpertSettings | None = None) -> None:
        self.config = config
        self.settings = settings or ExpertSettings()
        geometry = scene_geometry(config)
        self.start = np.asarray(geometry.start, dtype=np.float64)
        self.low = geometry.low()
        self.high = geometry.high()
        margin = np.array([INTERCEPT_MARGIN / 2, 0.0, INTERCEPT_MARGIN / 2])
        self.target_low, self.target_high = self.low + margin, self.high - margin
        self.plane_y = float(self.start[1])
        self.reset(None, 0)

    # ------------------------------------------------------------------ Expert API

    def reset(self, env: Any, seed: int) -> None:
        self.filter = BallFilter(self.config)
        self.held = np.zeros(3)
        self.time = 0.0  # since the episode's first observation
        self.release_time = 0.0  # expected time of the release (middle of the step it happened in)
        self.command = np.zeros(3)
        self.target = self.start.copy()
        self.crossing_time: float | None = None  # expected time of the ball's crossing of the plane
        self.give = self.settings.give_speed
        self.give_frozen = False
        self.settling = False
        self.accel_xz = self.settings.min_accel
        self.accel_y = self.settings.min_accel

    def act(self, obs: Any, info: Mapping[str, Any], env: Any) -> np.ndarray:
        observation = np.asarray(obs, dtype=np.float64).reshape(-1)
        ball, net_pos = observation[0:6], observation[6:9]
        dt = self.config.control_dt
        if observation[12] < 0.5:
            self.held = ball[:3].copy()
            desired = np.zeros(3)
        else:
            if self.config.tracker == "filtered":
                # the env's tracker already filters its detections: its estimate is the expert's too
                self.filter.x, self.filter.started = ball.copy(), True
            elif not self.filter.started:
                self.release_time = self.time - dt / 2
                self.filter.start(ball, self.held, dt / 2, dt / math.sqrt(12.0))
            else:
                self.filter.predict(dt)
                self.filter.update(ball, self.time - self.release_time)
            desired = self._plan(net_pos)
        command = self._ramp(desired)
        self.time += dt
        return command.astype(np.float32)

    # ------------------------------------------------------------------ planning

    def _crossing(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        """Seconds until the ball's predicted centre crosses the catching plane, and its state then."""
        p, v = self.filter.x[:3], self.filter.x[3:]
        if v[1] >= -0.5:
            return None
        t = (self.plane_y - p[1]) / v[1]
        if t < 0.0:
            return None
        drag = self.config.air_drag
        if drag > 0.0:
            for _ in range(4):  # Newton on y(t) = plane, y' = vy (drag slows the ball, so refine)
                p_t, v_t = flight(p, v, t, drag, step=0.01)
                if abs(v_t[1]) < 1e-6:
                    break
                t = max(0.0, t - (p_t[1] - self.plane_y) / v_t[1])
        p_t, v_t = flight(p, v, t, drag, step=0.01)
        return t, p_t, v_t

    def _plan(self, net_pos: np.ndarray) -> np.ndarray:
        s = self.settings
        if self.crossing_time is not None and self.time > self.crossing_time + s.give_duration / 2:
            self.settling = True
        if self.settling:
            return np.zeros(3)
        crossing = self._crossing()
        if crossing is not None:
            t_cross, ball_at, _ = crossing
            self.crossing_time = self.time + t_cross
            target = np.array([ball_at[0], self.plane_y, ball_at[2] - s.z_bias])
            self.target = np.clip(target, self.target_low, self.target_high)
        if self.crossing_time is None:
            return np.zeros(3)  # the ball is not coming this way (yet): stay
        t_cross = self.crossing_time - self.time
        a_cap = s.limit_fraction * self.config.a_max
        v_cap = s.limit_fraction * self.config.v_max
        error = self.target - net_pos
        error[1] = 0.0
        distance = float(np.linalg.norm(error))
        # y: the give, a velocity bump (raised cosine) centred on the crossing, scaled by the spare time; its
        # share of the acceleration budget is fixed first, x/z get the rest
        if not self.give_frozen:
            budget = t_cross - float(min_move_time(distance, self.config.v_max, self.config.a_max))
            self.give = s.give_speed * float(np.clip((budget - 0.1) / 0.2, 0.0, 1.0))
            if t_cross < s.give_duration / 2 + 0.05:
                self.give_frozen = True  # the give is about to start: commit to its size
        self.accel_y = min(max(s.min_accel_y, 1.2 * math.pi * self.give / s.give_duration), a_cap)
        a_xz_cap = math.sqrt(a_cap**2 - self.accel_y**2)
        # x/z: time-optimal-style approach, as gentle as the time left allows, but always able to stop
        time_left = t_cross - s.arrive_early
        moving = float(np.hypot(self.command[0], self.command[2]))
        stopping = 1.2 * moving**2 / (2.0 * max(distance, 1e-3))
        if time_left > 1e-3:
            accel = max(s.accel_margin * 4.0 * distance / time_left**2, stopping, s.min_accel)
        else:
            accel = a_xz_cap
        self.accel_xz = accel = min(accel, a_xz_cap)
        speed = min(v_cap, math.sqrt(2.0 * accel * distance), distance / s.near_gain_time)
        desired = error / distance * speed if distance > 1e-9 else np.zeros(3)
        half = s.give_duration / 2
        phase = float(np.clip((-t_cross + half) / s.give_duration, 0.0, 1.0))  # 0 before, 1 after the bump
        feedforward = -self.give * 0.5 * (1.0 - math.cos(2.0 * math.pi * phase))
        # position along the bump: from +give*duration/4 (before) through the plane to -give*duration/4
        travelled = self.give * s.give_duration * (phase - math.sin(2.0 * math.pi * phase) / (2.0 * math.pi)) / 2
        y_target = self.plane_y + self.give * s.give_duration / 4 - travelled
        error_y = y_target - net_pos[1]
        speed_y = min(math.sqrt(2.0 * self.accel_y * abs(error_y)), abs(error_y) / s.near_gain_time)
        desired[1] = feedforward + math.copysign(speed_y, error_y)
        norm = float(np.linalg.norm(desired))
        if norm > v_cap:
            desired *= v_cap / norm
        return desired

    def _ramp(self, desired: np.ndarray) -> np.ndarray:
        """Move the command towards ``desired`` within the chosen accelerations (x/z and y separately)."""
        dt = self.config.control_dt
        change = desired - self.command
        if self.settling or not self.filter.started:
            limit = self.settings.settle_accel * dt
            norm = float(np.linalg.norm(change))
            if norm > limit:
                change *= limit / norm
        else:
            change_xz = np.array([change[0], 0.0, change[2]])
            limit = self.accel_xz * dt
            norm = float(np.linalg.norm(change_xz))
            if norm > limit:
                change_xz *= limit / norm
            change_y = float(np.clip(change[1], -self.accel_y * dt, self.accel_y * dt))
            change = np.array([change_xz[0], change_y, change_xz[2]])
        self.command = self.command + change
        return self.command
