"""A planning expert for Push-T: try pushes on throw-away copies of the simulator, then make the best one.

Each plan is one *push*: a contact point on the T's outline, a push direction (the inward normal, or
tilted by a few tens of degrees so the pusher slides along the face) and a push length. Executing it
means travelling around the block to a pre-contact point on the contact's normal (a collision-free
path, see :mod:`fodmp_pusht.paths`), running in along the normal and pushing at a steady speed, so
the targets form smooth, purposeful strokes.

Choosing the push, in two rounds:

1. *Screening*: for every contact sample, a push along the inward normal is simulated from the
   pre-contact point (agent at rest) and the block's pose error is recorded after every step.
2. *Refinement*: for the most promising contacts, the full plan (travel + push, direction tilted or
   not, two lengths) is simulated from the exact current state, agent velocity included.

A plan's value is the rate at which it shrinks the *log* of the pose error per env step spent
(travel included): scale-free, so the same rule makes long, fast strokes when the block is far and
millimetre corrections near the goal. The pose error is the RMS distance between the block's nine
keypoints and the goal's, which weighs position and orientation in one pixel unit.

The expert acts only through the action (absolute targets, at most ``travel_speed`` px apart per step)
and never touches the env's state; its only randomness (a per-plan jitter of where contacts are
sampled, for varied demonstrations) comes from an RNG seeded with the episode seed.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fodmp_cli.api import Expert
from fodmp_pusht import geometry
from fodmp_pusht.paths import (
    CLEARANCE,
    NODE_OFFSET,
    PathPlanner,
    R,
    closest_block_point,
    corner_speed,
    distance_to_block,
    targets_along,
)
from fodmp_pusht.physics import PushTSim

_GOAL_KEYPOINTS = geometry.keypoints(geometry.GOAL_POSE)
#: gap between the agent's surface and the block at the pre-contact point
_PRE_CONTACT_GAP = 2.0
#: where the run-in along the contact normal starts (outside the travel obstacle)
_ENTRY = R + CLEARANCE + NODE_OFFSET + 1.0
#: steps spent holding the last push target so the lagging agent finishes the stroke
_HOLD_STEPS = 1
#: constant added to a plan's duration in its value, so tiny plans are not favoured for their brevity
_STEP_OVERHEAD = 3.0


def pose_error(pose: np.ndarray) -> float:
    """RMS distance (px) between the block's keypoints at ``pose`` and the goal's."""
    diff = geometry.keypoints(pose) - _GOAL_KEYPOINTS
    return float(np.sqrt(np.mean(np.sum(diff * diff, axis=1))))


@dataclass(frozen=True)
class Edge:
    start: tuple[float, float]
    end: tuple[float, float]
    normal: tuple[float, float]  # outward, local frame


# Faces of the T (local frame) where the agent can touch it squarely. Faces meeting a concave corner are
# trimmed so the run-in point stays clear of the other face (see paths.CLEARANCE / NODE_OFFSET).
_NOTCH_X = 15.0 + R + CLEARANCE + 1.0  # |x| where bar-underside contacts start
_NOTCH_Y = 30.0 + R + CLEARANCE + 1.0  # y where stem-side contacts start
_EDGES = (
    Edge((-57.0, 0.0), (57.0, 0.0), (0.0, -1.0)),  # bar top
    Edge((-60.0, 3.0), (-60.0, 27.0), (-1.0, 0.0)),  # bar left end
    Edge((60.0, 3.0), (60.0, 27.0), (1.0, 0.0)),  # bar right end
    Edge((-57.0, 30.0), (-_NOTCH_X, 30.0), (0.0, 1.0)),  # bar underside, left
    Edge((_NOTCH_X, 30.0), (57.0, 30.0), (0.0, 1.0)),  # bar underside, right
    Edge((-15.0, _NOTCH_Y), (-15.0, 117.0), (-1.0, 0.0)),  # stem left side
    Edge((15.0, _NOTCH_Y), (15.0, 117.0), (1.0, 0.0)),  # stem right side
    Edge((-12.0, 120.0), (12.0, 120.0), (0.0, 1.0)),  # stem foot
)


@dataclass(frozen=True)
class ExpertSettings:
    """Speeds in px per env step (0.1 s)."""

    travel_speed: float = 25.0
    accel: float = 8.0
    max_push_speed: float = 12.0
    min_push_speed: float = 1.5
    contact_spacing: float = 10.0
    refine_contacts: int = 5
    tilt: float = 0.45  # radians of push-direction tilt tried in refinement


@dataclass
class _Plan:
    targets: list[np.ndarray]
    value: float


def _contact_samples(spacing: float, jitter: float) -> tuple[np.ndarray, np.ndarray]:
    """Local contact points and outward normals along every usable face, offset by ``jitter`` in [0, 1)."""
    points, normals = [], []
    for edge in _EDGES:
        a, b = np.array(edge.start), np.array(edge.end)
        length = float(np.hypot(*(b - a)))
        count = max(1, int(length // spacing))
        for i in range(count):
            t = (i + jitter) / count if count > 1 else 0.5
            points.append(a + t * (b - a))
            normals.append(np.array(edge.normal))
    return np.array(points), np.array(normals)


class PushTExpert(Expert):
    def __init__(self, settings: ExpertSettings | None = None) -> None:
        self.settings = settings or ExpertSettings()
        self._rng = np.random.default_rng(0)
        self._queue: list[np.ndarray] = []
        self._last_target: np.ndarray | None = None

    def reset(self, env: Any, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._queue = []
        self._last_target = None

    def act(self, obs: Any, info: Mapping[str, Any], env: Any) -> np.ndarray:
        sim: PushTSim = env.unwrapped.sim
        if self._last_target is None:
            self._last_target = sim.agent_pos
        if info.get("is_success", False):
            # nothing left to do (when the env does not end the episode at success): stay put
            self._queue = []
            return np.clip(self._last_target, 0.0, geometry.WORKSPACE)
        if not self._queue:
            plan = self._plan(sim)
            # no push helps (rare): hold the last target for a step and look again from there
            self._queue = list(plan.targets) if plan is not None else [self._last_target]
        target = np.clip(self._queue.pop(0), 0.0, geometry.WORKSPACE)
        self._last_target = target
        return target

    # ---------------------------------------------------------------------------------------------
    def _plan(self, sim: PushTSim) -> _Plan | None:
        s = self.settings
        pose = sim.block_pose
        agent, agent_vel = sim.agent_pos, sim.agent_vel
        error0 = max(pose_error(pose), 0.05)
        push_speed = float(np.clip(error0 / 5.0, s.min_push_speed, s.max_push_speed))
        max_push_steps = int(np.clip(math.ceil(1.5 * error0 / push_speed) + 2, 3, 12))
        planner = PathPlanner(pose)
        # travel continues from the last commanded target (where the lagging agent is heading), so the
        # commanded trajectory has no jump back at the seam between two plans; plans end on a held target
        origin = self._last_target if self._last_target is not None else agent
        start, start_path = self._start(planner, origin)

        points, normals = _contact_samples(s.contact_spacing, float(self._rng.uniform()))
        screened: list[tuple[float, int, int]] = []
        routes: dict[int, list[np.ndarray]] = {}
        for idx, (c, n) in enumerate(zip(points, normals, strict=True)):
            pre = c + n * (R + _PRE_CONTACT_GAP)
            route = self._route(planner, start, start_path, c, n)
            if route is None:
                continue
            routes[idx] = route[0]
            travel_steps = route[1] / s.travel_speed + 2.0
            pre_world = planner.world([pre])[0]
            push_dir = planner.world([-n])[0] - planner.world([np.zeros(2)])[0]
            errors = _simulate_push(pose, pre_world, push_dir, push_speed, max_push_steps)
            for k in range(1, max_push_steps + 1):
                e = max(errors[min(k + _HOLD_STEPS, len(errors) - 1)], 0.05)
                value = math.log(error0 / e) / (travel_steps + k + _HOLD_STEPS + _STEP_OVERHEAD)
                screened.append((value, idx, k))
        if not screened:
            return None
        screened.sort(key=lambda item: -item[0])
        chosen_contacts: list[tuple[int, int]] = []
        for _, idx, k in screened:
            if all(idx != j for j, _ in chosen_contacts):
                chosen_contacts.append((idx, k))
            if len(chosen_contacts) >= s.refine_contacts:
                break

        best: _Plan | None = None
        state0 = np.array([agent[0], agent[1], pose[0], pose[1], pose[2]])
        for idx, k in chosen_contacts:
            for tilt in (0.0, -s.tilt, s.tilt):
                for steps in sorted({k, max(1, k // 2)}):
                    # plans start from a held target, so travel starts from rest
                    targets = self._targets(planner, routes[idx], normals[idx], tilt, push_speed, steps, 0.0)
                    sim_try = PushTSim.from_state(state0, agent_vel)
                    for t in targets:
                        sim_try.step(t)
                    e = max(pose_error(sim_try.block_pose), 0.05)
                    value = math.log(error0 / e) / (len(targets) + _STEP_OVERHEAD)
                    if best is None or value > best.value:
                        best = _Plan(targets, value)
        if best is None or best.value <= 0.0:
            return None
        return best

    def _start(self, planner: PathPlanner, agent: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Where travel starts (local frame): the agent itself, or if it is too close to the block (just
        after a push), the nearest point it can back off to in a straight line without digging in."""
        local = planner.local(agent)
        if not planner.inside(local):
            return local, [local]
        near = closest_block_point(local)
        away = local - near
        norm = float(np.hypot(*away))
        first = math.atan2(away[1], away[0]) if norm > 1e-6 else -math.pi / 2
        # straight away from the block first, then ever more sideways, ever further
        for distance in (R + CLEARANCE + 2.0, R + CLEARANCE + 8.0, R + CLEARANCE + 20.0, 2.5 * R + 40.0):
            for turn in (0.0, 0.5, -0.5, 1.0, -1.0, 1.5, -1.5):
                heading = first + turn
                point = local + (distance - min(norm, distance)) * np.array([math.cos(heading), math.sin(heading)])
                if not planner.inside(point) and _clear_of_block(local, point):
                    return point, [local, point]
        return local, [local]

    def _route(
        self, planner: PathPlanner, start: np.ndarray, start_path: list[np.ndarray], c: np.ndarray, n: np.ndarray
    ) -> tuple[list[np.ndarray], float] | None:
        """Local waypoints from the agent to the contact's pre-contact point, and their length."""
        entry = c + n * _ENTRY
        pre = c + n * (R + _PRE_CONTACT_GAP)
        # already on this face, near the contact: slide straight over instead of going around
        agent = start_path[0]
        if float(np.hypot(*(agent - pre))) < 2.5 * R and _clear_of_block(agent, pre):
            return [agent, pre], float(np.hypot(*(agent - pre)))
        found = planner.shortest(start, entry)
        if found is None:
            return None
        path, length = found
        head = start_path[:-1]
        lead = sum(float(np.hypot(*(b - a))) for a, b in itertools.pairwise(start_path))
        return [*head, *path, pre], lead + length + float(np.hypot(*(entry - pre)))

    def _targets(
        self,
        planner: PathPlanner,
        route_local: list[np.ndarray],
        n: np.ndarray,
        tilt: float,
        push_speed: float,
        push_steps: int,
        start_speed: float,
    ) -> list[np.ndarray]:
        """World targets: travel along ``route_local`` to the pre-contact point, then the push stroke
        along the inward normal ``-n`` tilted by ``tilt``, then one held step."""
        s = self.settings
        # clip before timing the path, so a detour past the table's edge slows down instead of the clipped
        # targets stopping dead (the rollout that scores the plan sees any contact the clipping causes)
        route = [np.clip(p, 0.0, geometry.WORKSPACE) for p in planner.world(route_local)]
        ct, st = math.cos(tilt), math.sin(tilt)
        inward = -n
        direction_local = np.array([ct * inward[0] - st * inward[1], st * inward[0] + ct * inward[1]])
        direction = planner.world([direction_local])[0] - planner.world([np.zeros(2)])[0]
        pre = route[-1]
        # the run-in turns into the push direction at the pre-contact point: take that corner slowly too
        arrive = route[-1] - route[-2]
        arrive_len = float(np.hypot(*arrive))
        cos_turn = float(np.dot(arrive, direction)) / arrive_len if arrive_len > 1e-9 else 1.0
        sin_half = math.sqrt(max(0.0, (1.0 - cos_turn) / 2.0))
        entry_speed = min(push_speed, corner_speed(sin_half, s.accel))
        travel = targets_along(route, start_speed, s.travel_speed, entry_speed, s.accel)
        push_end = pre + direction * push_speed * push_steps
        push = targets_along([pre, push_end], entry_speed, push_speed, push_speed, s.accel)
        return [*travel, *push, *([push[-1]] * _HOLD_STEPS)]


def _clear_of_block(p: np.ndarray, q: np.ndarray) -> bool:
    """Whether the agent's centre can move from p to q (local frame) without sinking into the block
    (deeper than it already is at p: a push's last target lies a little inside the agent's radius)."""
    floor = min(R - 0.5, distance_to_block(p) - 1e-6)
    return all(distance_to_block(p + t * (q - p)) >= floor for t in np.linspace(0.0, 1.0, 6)[1:])


def _simulate_push(
    pose: np.ndarray, pre_world: np.ndarray, direction: np.ndarray, speed: float, steps: int
) -> list[float]:
    """Pose error after each step of a straight push from rest at ``pre_world`` (then holding)."""
    sim = PushTSim.from_state(np.array([pre_world[0], pre_world[1], pose[0], pose[1], pose[2]]))
    errors = [pose_error(pose)]
    target = pre_world
    for i in range(steps + _HOLD_STEPS):
        if i < steps:
            target = pre_world + direction * speed * (i + 1)
        sim.step(target)
        errors.append(pose_error(sim.block_pose))
    return errors
