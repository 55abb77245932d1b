"""The ``env:`` section for ``name: catch`` and the throw difficulty levels.

A level is a pair of ranges: how far the interception point lies from the net's start (metres, in the
catching plane) and how long the ball flies (seconds, release to the catching plane). Both are drawn
uniformly per episode. What the level really controls is the *slack*, the time a policy may lose (to
latency, to a late decision) and still catch. Two measures of it, both in ``info["throw"]``:

* ``slack``: REFERENCE section 11's, the flight time minus the least time the net needs to travel the
  offset rest to rest with ``v_max`` and ``a_max`` (:func:`fodmp_catch.throws.min_move_time`);
* ``reach_slack``: the flight time minus the least time to bring the ball inside the net's capture
  radius from rest, without having to stop there (:func:`fodmp_catch.throws.reach_time`): the net is
  26 cm wide and may arrive moving, which buys about 0.1 s over the rest-to-rest figure on hard throws.
  On hard throws this one predicts what the expert tolerates: its largest added observation delay that
  still catches is ``reach_slack`` minus one control step or so (``benchmarks/catch_expert.py``
  measures it per throw).

With the defaults (2 m/s, 15 m/s^2):

======= ============= ============== ============= ==================
level   offset (m)    flight (s)     slack (s)     reach_slack (s)
======= ============= ============== ============= ==================
easy    0.20 - 0.30   0.90 - 1.00    0.62 - 0.77   0.73 - 0.88
medium  0.30 - 0.40   0.60 - 0.75    0.27 - 0.47   0.38 - 0.58
hard    0.50 - 0.55   0.40 - 0.48    -0.01 - 0.10  0.11 - 0.21
======= ============= ============== ============= ==================

Hard throws are firm (3 m in 0.4-0.48 s, about 7 m/s) rather than the 0.55-0.7 s a rest-to-rest
argument suggests: with the net's capture radius, 0.55 s flights leave the expert about 0.25 s to
spare, more than MPD's 169 ms per plan, and the level would not separate slow policies from fast ones.
Easy offsets start at 0.2 m because the open net is forgiving for steep, slow throws: a net that never
moves caught 75 % of easy throws with offsets of 0.1-0.2 m, ~15 % at 0.2-0.3 m.

``mixed`` picks the level from the episode seed: ``("easy", "medium", "hard")[seed % 3]``, so any run of
3k consecutive seeds has exactly k episodes per level (60 consecutive eval seeds: 20 per level, the
paper's protocol). ``custom`` takes both ranges from ``custom_offset_range`` and
``custom_flight_time_range`` (e.g. for a slack sweep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from fodmp_cli.api import PluginConfig

__all__ = ["INTERCEPT_MARGIN", "LEVELS", "LEVEL_NAMES", "CatchConfig", "Level"]

Difficulty = Literal["easy", "medium", "hard", "mixed", "custom"]
#: the levels ``mixed`` cycles through, in the order ``seed % 3`` picks them
LEVEL_NAMES: tuple[str, ...] = ("easy", "medium", "hard")
#: interception points keep this distance (m) from the edges of the net's travel in x and z
INTERCEPT_MARGIN = 0.05
#: lowest height (m) of the net's centre that the workspace may reach
MIN_NET_HEIGHT = 0.3
#: flight times a throw may be given at all (s): shorter is a fastball, longer leaves the scene's range
FLIGHT_TIME_LIMITS = (0.2, 2.0)


@dataclass(frozen=True)
class Level:
    name: str
    #: distance of the interception point from the net's start (m), low and high
    offset: tuple[float, float]
    #: flight time from release to the catching plane (s), low and high
    flight_time: tuple[float, float]


LEVELS: dict[str, Level] = {
    "easy": Level("easy", (0.2, 0.3), (0.9, 1.0)),
    "medium": Level("medium", (0.3, 0.4), (0.6, 0.75)),
    "hard": Level("hard", (0.5, 0.55), (0.4, 0.48)),
}


def _ordered_pair(value: tuple[float, float], label: str) -> tuple[float, float]:
    low, high = float(value[0]), float(value[1])
    if not (math.isfinite(low) and math.isfinite(high)) or low > high:
        raise ValueError(f"{label} must be [low, high] with low <= high, got [{low}, {high}]")
    return low, high


class CatchConfig(PluginConfig):
    """Fields of ``env:`` for ``name: catch`` (all lengths in metres, times in seconds)."""

    max_episode_steps: int = Field(100, ge=1, description="env steps before truncation (100 = 2 s at 50 Hz)")
    terminate_on_success: bool = Field(True, description="end the episode once the ball rests in the net")
    control_dt: float = Field(0.02, gt=0.0, le=0.1, description="control period, seconds per env step")
    physics_dt: float = Field(0.002, gt=0.0, le=0.002, description="MuJoCo timestep (<= 2 ms, >= 500 Hz)")
    v_max: float = Field(2.0, gt=0.0, description="end-effector speed limit (m/s), enforced by the env")
    a_max: float = Field(15.0, gt=0.0, description="end-effector acceleration limit (m/s^2), enforced by the env")
    workspace_width: float = Field(1.2, gt=0.0, le=4.0, description="travel of the net's centre in x (lateral)")
    workspace_height: float = Field(0.8, gt=0.0, le=1.6, description="travel of the net's centre in z (up)")
    workspace_depth: float = Field(
        0.4, gt=0.0, le=1.0, description="travel in y (towards the thrower): 3/4 behind the start, 1/4 in front"
    )
    start_height: float = Field(1.0, ge=0.9, le=2.0, description="height of the net's centre at rest")
    throw_distance: float = Field(3.0, ge=1.0, le=8.0, description="nominal distance of the release point")
    release_wait_range: tuple[float, float] = Field(
        (0.1, 0.4), description="wait before the release, [low, high] s (the robot cannot start early)"
    )
    air_drag: float = Field(
        0.0, ge=0.0, le=0.2, description="quadratic drag, acceleration -air_drag |v| v (1/m); tennis ball ~0.02"
    )
    noise_pos_start: float = Field(0.03, ge=0.0, le=0.5, description="ball position estimate std at release (m)")
    noise_pos_end: float = Field(0.005, ge=0.0, le=0.5, description="ball position estimate std late in flight")
    noise_vel_start: float = Field(0.3, ge=0.0, le=5.0, description="ball velocity estimate std at release (m/s)")
    noise_vel_end: float = Field(0.03, ge=0.0, le=5.0, description="ball velocity estimate std late in flight")
    noise_decay: float = Field(0.15, gt=0.0, le=5.0, description="time constant of the std's decay after release")
    tracker: Literal["filtered", "raw"] = Field(
        "filtered",
        description="what the observation's ball estimate is: the tracker's Kalman-filtered estimate of its noisy "
        "detections (filtered), or the detections themselves (raw)",
    )
    success_speed: float = Field(0.3, gt=0.0, description="ball speed relative to the net below which it rests")
    success_hold: float = Field(0.1, ge=0.0, description="time the ball must rest in the net for a catch")
    render_size: int = Field(256, ge=16, le=1024, description="rendered frame height and width in pixels")
    camera_name: Literal["side", "behind"] = Field("side", description="camera for render_mode rgb_array")
    # the throw's fields come last: their validators check them against the workspace fields above
    difficulty: Difficulty = Field(
        "mixed",
        validate_default=True,
        description="throw level: easy | medium | hard | mixed (level = seed % 3) | custom",
    )
    custom_offset_range: tuple[float, float] | None = Field(
        None, description="difficulty custom: interception distance from the net's start, [low, high] m"
    )
    custom_flight_time_range: tuple[float, float] | None = Field(
        None, description="difficulty custom: flight time from release to the catching plane, [low, high] s"
    )

    @field_validator("custom_offset_range")
    @classmethod
    def _offset_range(cls, value: tuple[float, float] | None, info: ValidationInfo) -> tuple[float, float] | None:
        if value is None:
            return None
        low, high = _ordered_pair(value, "custom_offset_range")
        if low < 0.0:
            raise ValueError(f"custom_offset_range is a distance, its low end must be >= 0, got {low}")
        _check_reach(high, info, "custom_offset_range")
        return low, high

    @field_validator("custom_flight_time_range")
    @classmethod
    def _flight_range(cls, value: tuple[float, float] | None) -> tuple[float, float] | None:
        if value is None:
            return None
        low, high = _ordered_pair(value, "custom_flight_time_range")
        lo_limit, hi_limit = FLIGHT_TIME_LIMITS
        if low < lo_limit or high > hi_limit:
            raise ValueError(
                f"custom_flight_time_range must lie within [{lo_limit}, {hi_limit}] s (release to the catching "
                f"plane), got [{low}, {high}]"
            )
        return low, high

    @field_validator("physics_dt")
    @classmethod
    def _divides_control_dt(cls, physics_dt: float, info: ValidationInfo) -> float:
        control_dt = info.data.get("control_dt")
        if control_dt is not None:
            ratio = control_dt / physics_dt
            if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
                raise ValueError(
                    f"physics_dt must divide control_dt ({control_dt}) into a whole number of substeps, "
                    f"got {physics_dt} ({ratio:.4g} substeps)"
                )
        return physics_dt

    @field_validator("release_wait_range")
    @classmethod
    def _wait_range(cls, value: tuple[float, float]) -> tuple[float, float]:
        low, high = _ordered_pair(value, "release_wait_range")
        if low < 0.0 or high > 2.0:
            raise ValueError(f"release_wait_range must lie within [0, 2] s, got [{low}, {high}]")
        return low, high

    @field_validator("difficulty")
    @classmethod
    def _levels_fit_the_workspace(cls, difficulty: str, info: ValidationInfo) -> str:
        for level in _levels_of(difficulty, None, None):
            _check_reach(level.offset[1], info, f"difficulty {difficulty!r} (level {level.name!r})")
        return difficulty

    @model_validator(mode="after")
    def _custom_ranges_only_for_custom(self) -> CatchConfig:
        given = [
            name for name in ("custom_offset_range", "custom_flight_time_range") if getattr(self, name) is not None
        ]
        if self.difficulty == "custom" and len(given) != 2:
            raise ValueError("difficulty 'custom' needs both custom_offset_range and custom_flight_time_range")
        if self.difficulty != "custom" and given:
            raise ValueError(
                f"{', '.join(given)} only apply to difficulty 'custom' (difficulty is {self.difficulty!r})"
            )
        if self.start_height - self.workspace_height / 2 < MIN_NET_HEIGHT:
            raise ValueError(
                f"start_height {self.start_height:g} less half of workspace_height {self.workspace_height:g} must "
                f"be >= {MIN_NET_HEIGHT} m, so the lowest net stays clear of the floor"
            )
        if self.noise_pos_end > self.noise_pos_start or self.noise_vel_end > self.noise_vel_start:
            raise ValueError("noise_*_end must not exceed noise_*_start: the tracker's estimate improves in flight")
        return self

    # ------------------------------------------------------------------ derived

    @property
    def substeps(self) -> int:
        return round(self.control_dt / self.physics_dt)

    def levels(self) -> tuple[Level, ...]:
        """The levels episodes are drawn from (three for mixed, in ``seed % 3`` order)."""
        return _levels_of(self.difficulty, self.custom_offset_range, self.custom_flight_time_range)

    def level_for_seed(self, seed: int) -> Level:
        levels = self.levels()
        return levels[seed % len(levels)]


def _levels_of(
    difficulty: str, offset: tuple[float, float] | None, flight: tuple[float, float] | None
) -> tuple[Level, ...]:
    if difficulty == "mixed":
        return tuple(LEVELS[name] for name in LEVEL_NAMES)
    if difficulty == "custom":
        if offset is None or flight is None:
            return ()
        return (Level("custom", offset, flight),)
    return (LEVELS[difficulty],)


def _check_reach(offset: float, info: ValidationInfo, what: str) -> None:
    """Refuse interception points farther from the start than the net's travel reaches (minus the margin)."""
    data = info.data
    if "workspace_width" not in data or "workspace_height" not in data:
        return  # a workspace field failed its own validation; that error is reported
    reach = max(data["workspace_width"], data["workspace_height"]) / 2 - INTERCEPT_MARGIN
    if offset > reach + 1e-9:
        raise ValueError(
            f"{what} puts interception points up to {offset:g} m from the net's start, outside the workspace: "
            f"workspace_width {data['workspace_width']:g} and workspace_height {data['workspace_height']:g} "
            f"reach {reach:.3g} m (half the larger one less a {INTERCEPT_MARGIN} m margin)"
        )
