"""Throws: drawing one for a level, solving its release velocity, and the slack it leaves the robot.

A throw is fixed by its release point, the wait before the release, the release velocity and the seed
of the tracker noise. Drawn throws are *designed* backwards from an interception point and a flight
time: the point lies in the catching plane (``y`` of the net's start), at a distance ``offset`` from the
net's start in a uniformly drawn direction (directions that leave the interception region, the net's
travel less ``INTERCEPT_MARGIN``, are drawn again), and the release velocity makes the ball reach it
after ``flight_time``:

* without drag, ``v0 = (p* - p0 - g T^2 / 2) / T`` (ballistic flight ``p(t) = p0 + v0 t + g t^2 / 2``);
* with drag (``a = g - k |v| v``), by Newton's method on RK4 flights (1 ms steps), started from the
  drag-free solution; it lands within 1e-6 m of the point.

MuJoCo integrates the flight with semi-implicit Euler, whose path is the same parabola shifted by
``g t h / 2`` downwards (h the physics step; 5.9 mm after 0.6 s at h = 2 ms): far below the net's size, so throws are
solved for the exact ODE and the tests allow exactly that error.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from fodmp_catch.config import INTERCEPT_MARGIN, CatchConfig, Level
from fodmp_catch.model import BALL_RADIUS, NET_INNER

__all__ = [
    "CAPTURE_RADIUS",
    "GRAVITY",
    "Throw",
    "ThrowOptions",
    "draw_throw",
    "flight",
    "min_move_time",
    "parse_throw",
    "reach_time",
    "solve_release_velocity",
]

GRAVITY = np.array([0.0, 0.0, -9.81])
#: spread of the release point around (0, throw_distance, RELEASE_HEIGHT): x, y, z half-widths
RELEASE_SPREAD = (0.3, 0.15, 0.15)
RELEASE_HEIGHT = 1.2
_RK4_STEP = 0.001
#: how far (m) the ball's centre may pass from the net's centre, sideways, and still enter it
CAPTURE_RADIUS = NET_INNER[0] / 2 - BALL_RADIUS


def min_move_time(distance: float | np.ndarray, v_max: float, a_max: float) -> float | np.ndarray:
    """Least time to move ``distance`` rest to rest with speed <= v_max and acceleration <= a_max.

    ``2 sqrt(d / a)`` for a triangular profile (d <= v^2 / a), else ``d / v + v / a`` (REFERENCE section 11).
    """
    d = np.asarray(distance, dtype=np.float64)
    out = np.where(d <= v_max**2 / a_max, 2.0 * np.sqrt(np.maximum(d, 0.0) / a_max), d / v_max + v_max / a_max)
    return float(out) if out.ndim == 0 else out


def reach_time(distance: float | np.ndarray, v_max: float, a_max: float) -> float | np.ndarray:
    """Least time to cover ``distance`` from rest with speed <= v_max and acceleration <= a_max, arriving
    at any speed: ``sqrt(2 d / a)`` while accelerating (d <= v^2 / 2a), else ``d / v + v / 2a``."""
    d = np.maximum(np.asarray(distance, dtype=np.float64), 0.0)
    out = np.where(d <= v_max**2 / (2 * a_max), np.sqrt(2.0 * d / a_max), d / v_max + v_max / (2 * a_max))
    return float(out) if out.ndim == 0 else out


def _accel(v: np.ndarray, drag: float) -> np.ndarray:
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return GRAVITY - drag * speed * v


def flight(
    p0: np.ndarray, v0: np.ndarray, t: float, drag: float = 0.0, step: float = _RK4_STEP
) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity after ``t`` seconds of free flight (closed form without drag, else RK4 with
    steps of at most ``step`` seconds).

    ``p0, v0`` may carry leading batch dimensions (``[..., 3]``).
    """
    p0 = np.asarray(p0, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    if drag == 0.0:
        return p0 + v0 * t + 0.5 * GRAVITY * t * t, v0 + GRAVITY * t
    steps = max(1, math.ceil(t / step))
    h = t / steps
    p, v = p0.copy(), v0.copy()
    for _ in range(steps):
        k1v, k1p = _accel(v, drag), v
        k2v, k2p = _accel(v + 0.5 * h * k1v, drag), v + 0.5 * h * k1v
        k3v, k3p = _accel(v + 0.5 * h * k2v, drag), v + 0.5 * h * k2v
        k4v, k4p = _accel(v + h * k3v, drag), v + h * k3v
        p = p + h / 6.0 * (k1p + 2 * k2p + 2 * k3p + k4p)
        v = v + h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return p, v


def solve_release_velocity(p0: np.ndarray, target: np.ndarray, t: float, drag: float = 0.0) -> np.ndarray:
    """The release velocity that takes the ball from ``p0`` to ``target`` in ``t`` seconds."""
    p0 = np.asarray(p0, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    v0 = (target - p0 - 0.5 * GRAVITY * t * t) / t
    if drag == 0.0:
        return v0
    eps = 1e-4
    for _ in range(20):
        batch = np.vstack([v0, v0 + eps * np.eye(3)])
        landed, _ = flight(np.broadcast_to(p0, batch.shape), batch, t, drag)
        error = landed[0] - target
        if np.linalg.norm(error) < 1e-7:
            break
        jacobian = (landed[1:] - landed[0]).T / eps  # d landed / d v0
        v0 = v0 - np.linalg.solve(jacobian, error)
    return v0


class Throw(BaseModel):
    """One throw, as ``info["throw"]`` carries it and ``reset(options={"throw": ...})`` takes it back.

    Exact replay needs ``release_pos``, ``release_wait``, ``release_vel`` and ``noise_seed``; a throw
    given by ``intercept`` and ``flight_time`` instead of ``release_vel`` is solved for it. The other
    fields describe the throw (its level, the interception distance from the net's start, the slack).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    level: str = "custom"
    release_pos: tuple[float, float, float]
    release_wait: float = Field(ge=0.0, le=2.0)
    release_vel: tuple[float, float, float] | None = None
    intercept: tuple[float, float, float] | None = None
    flight_time: float | None = Field(None, gt=0.0, le=5.0)
    offset: float | None = None
    slack: float | None = None
    reach_slack: float | None = None
    noise_seed: int = Field(0, ge=0)

    @field_validator("release_pos", "release_vel", "intercept")
    @classmethod
    def _finite(cls, value: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if value is not None and not all(math.isfinite(v) for v in value):
            raise ValueError(f"must be 3 finite numbers, got {list(value)}")
        return value

    def as_info(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.model_dump().items()}


class ThrowOptions:
    """Geometry a throw is checked against: the net's start and the interception region."""

    def __init__(self, config: CatchConfig, start: np.ndarray, low: np.ndarray, high: np.ndarray) -> None:
        self.config = config
        self.start = np.asarray(start, dtype=np.float64)
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)

    def region(self) -> tuple[np.ndarray, np.ndarray]:
        """Box of allowed interception points: the net's travel less the margin in x and z."""
        margin = np.array([INTERCEPT_MARGIN, 0.0, INTERCEPT_MARGIN])
        return self.low + margin, self.high - margin

    def describe(self, intercept: np.ndarray, flight_time: float) -> dict[str, float]:
        """``offset``, ``slack`` and ``reach_slack`` of a throw through ``intercept`` after ``flight_time``."""
        v_max, a_max = self.config.v_max, self.config.a_max
        offset = float(np.hypot(intercept[0] - self.start[0], intercept[2] - self.start[2]))
        return {
            "offset": offset,
            "slack": float(flight_time - min_move_time(offset, v_max, a_max)),
            "reach_slack": float(flight_time - reach_time(offset - CAPTURE_RADIUS, v_max, a_max)),
        }


def draw_throw(rng: np.random.Generator, level: Level, options: ThrowOptions) -> Throw:
    """A throw of ``level``: release point, wait, interception point and flight time drawn from ``rng``."""
    config = options.config
    spread = np.asarray(RELEASE_SPREAD)
    nominal = np.array([options.start[0], options.start[1] + config.throw_distance, RELEASE_HEIGHT])
    release = nominal + rng.uniform(-spread, spread)
    wait = float(rng.uniform(*config.release_wait_range))
    offset = float(rng.uniform(*level.offset))
    flight_time = float(rng.uniform(*level.flight_time))
    low, high = options.region()
    for _ in range(1000):
        angle = rng.uniform(0.0, 2.0 * math.pi)
        intercept = options.start + offset * np.array([math.cos(angle), 0.0, math.sin(angle)])
        if np.all(intercept >= low - 1e-9) and np.all(intercept <= high + 1e-9):
            break
    else:  # pragma: no cover - the config validators guarantee a lateral direction fits
        raise ValueError(f"no direction puts an interception point {offset:.3f} m from the start inside the region")
    noise_seed = int(rng.integers(0, 2**31 - 1))
    velocity = solve_release_velocity(release, intercept, flight_time, config.air_drag)
    return Throw(
        level=level.name,
        release_pos=tuple(release.tolist()),
        release_wait=wait,
        release_vel=tuple(velocity.tolist()),
        intercept=tuple(intercept.tolist()),
        flight_time=flight_time,
        noise_seed=noise_seed,
        **options.describe(intercept, flight_time),
    )


def parse_throw(value: Any, options: ThrowOptions) -> Throw:
    """Validate ``options["throw"]`` (a dict or Throw); solve its release velocity if it has none.

    Raises ValueError naming the bad key: unknown keys, missing ones, an interception point outside the
    interception region.
    """
    if isinstance(value, Throw):
        throw = value
    else:
        if not isinstance(value, dict):
            raise ValueError(f"options['throw'] must be a dict (as info['throw'] is), got {type(value).__name__}")
        try:
            throw = Throw.model_validate(value)
        except ValidationError as exc:
            problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'throw'}: {e['msg']}" for e in exc.errors())
            raise ValueError(f"options['throw'] is not a valid throw ({problems})") from None
    update: dict[str, Any] = {}
    if throw.intercept is not None:
        intercept = np.asarray(throw.intercept)
        low, high = options.region()
        if np.any(intercept < low - 1e-9) or np.any(intercept > high + 1e-9):
            raise ValueError(
                f"options['throw']['intercept'] {np.round(intercept, 4).tolist()} lies outside the workspace's "
                f"interception region x [{low[0]:.3g}, {high[0]:.3g}], z [{low[2]:.3g}, {high[2]:.3g}] "
                f"(the net's travel less {INTERCEPT_MARGIN} m)"
            )
    if throw.release_vel is None:
        if throw.intercept is None or throw.flight_time is None:
            raise ValueError("options['throw'] needs 'release_vel', or 'intercept' and 'flight_time' to solve it from")
        drag = options.config.air_drag
        velocity = solve_release_velocity(throw.release_pos, throw.intercept, throw.flight_time, drag)
        update["release_vel"] = tuple(velocity.tolist())
    if throw.intercept is not None and throw.flight_time is not None:
        update.update(options.describe(np.asarray(throw.intercept), throw.flight_time))
    return throw.model_copy(update=update) if update else throw
