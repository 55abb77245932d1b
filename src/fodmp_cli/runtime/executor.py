"""Receding-horizon execution, the one executor of fodmp eval and fodmp robot: observation window, commanded
state, time-indexed plans, seams and the trace.

Commanded state follows the training convention (``data/windows.py``): ``y0`` is the last commanded point and
``dy0`` its finite-difference velocity, so a plan starts where the previous one left the robot; that is what keeps
ProDMP plans continuous across seams. Plans come from a :mod:`~fodmp_cli.runtime.plan_source`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class ActivePlan:
    request_id: int
    start_tick: int
    pos: np.ndarray
    vel: np.ndarray
    sent: float = 0.0  # perf_counter seconds when its request went out


@dataclass
class EpisodeTrace:
    """What one episode executed: commanded points, where plans took over, and what each tick did."""

    commanded: list[np.ndarray] = field(default_factory=list)
    seams: list[int] = field(default_factory=list)
    #: per tick: (request id of the plan in force, index into it), or None for a held tick
    sources: list[tuple[int, int] | None] = field(default_factory=list)
    #: every plan that was put in force, by request id
    plans: dict[int, ActivePlan] = field(default_factory=dict)


class PlanExecutor:
    """Executes ``act`` steps of each plan, then the next plan takes over, from the commanded (or measured) state.

    A plan covers ticks ``start_tick .. start_tick + pred - 1``; at tick ``t`` its point ``t - start_tick``
    is commanded. A request may name a start ``lead`` ticks ahead: its ``y0, dy0`` are then the commanded
    state the robot will have reached by then (the plan in force, or the hold, is deterministic), so a
    reply that arrives within ``lead`` ticks takes over seamlessly at its first point; a later one takes
    over at the point for the current tick.
    """

    def __init__(self, plugin: Any, obs_steps: int, act_steps: int, pred_steps: int, dt: float, initial_state: str):
        self.plugin = plugin
        self.obs_key = plugin.spec().obs_key
        self.obs_steps = obs_steps
        self.act_steps = act_steps
        self.pred_steps = pred_steps
        self.dt = dt
        self.initial_state = initial_state

    def reset(self, record: Mapping[str, np.ndarray]) -> None:
        first = np.asarray(record[self.obs_key], dtype=np.float64).reshape(-1)
        self.history: deque[np.ndarray] = deque([first] * self.obs_steps, maxlen=self.obs_steps)
        y0, dy0 = self.plugin.measured_trajectory_state(record)
        self.y_prev, self.dy_prev = np.asarray(y0, dtype=np.float64), np.asarray(dy0, dtype=np.float64)
        self.plan: ActivePlan | None = None
        self.pending: ActivePlan | None = None  # accepted, starts at a later tick
        self.activated: ActivePlan | None = None  # the plan that took over at the last command(), if any
        self.trace = EpisodeTrace()

    def observe(self, record: Mapping[str, np.ndarray]) -> None:
        self.history.append(np.asarray(record[self.obs_key], dtype=np.float64).reshape(-1))

    def needs_plan(self, tick: int, lead: int = 0) -> bool:
        """Whether a request sent now (for a plan starting at ``tick + lead``) is due: every ``act`` ticks."""
        if self.pending is not None:
            return False
        return self.plan is None or tick + lead - self.plan.start_tick >= self.act_steps

    def request_state(
        self, record: Mapping[str, np.ndarray], tick: int, lead: int = 0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Observation window, ``y0, dy0`` and start tick for a plan requested at ``tick``."""
        if self.initial_state == "measured":  # a measured state cannot be predicted: the plan starts now
            y0, dy0 = (np.asarray(a, dtype=np.float64) for a in self.plugin.measured_trajectory_state(record))
            return np.stack(self.history), y0, dy0, tick
        y, dy = self.y_prev, self.dy_prev
        for t in range(tick, tick + lead):  # what command() will do until the plan starts
            point = self._point(t)
            y, dy = (y, np.zeros_like(y)) if point is None else (point[0], (point[0] - y) / self.dt)
        return np.stack(self.history), y, dy, tick + lead

    def planned_positions(self, tick: int, count: int) -> np.ndarray:
        """``[count, D]``: what this executor will command at ticks ``tick ..`` if no other plan arrives (the plan
        in force or pending, then a hold at its last point): what a real-time chunking request freezes."""
        y, points = self.y_prev, []
        for t in range(tick, tick + count):
            point = self._point(t)
            y = y if point is None else point[0]
            points.append(y)
        return np.stack(points)

    def offer(self, plan: ActivePlan, tick: int) -> str:
        """``accepted``, or why not: ``stale`` (not newer than the plan in force or pending) or ``expired``."""
        newest = self.pending or self.plan
        if newest is not None and plan.start_tick <= newest.start_tick:
            return "stale"
        if tick - plan.start_tick >= self.pred_steps:
            return "expired"
        self.pending = plan
        return "accepted"

    def _point(self, tick: int) -> tuple[np.ndarray, np.ndarray, ActivePlan, int] | None:
        for plan in (self.pending, self.plan):
            if plan is not None and 0 <= tick - plan.start_tick < self.pred_steps:
                index = tick - plan.start_tick
                return plan.pos[index], plan.vel[index], plan, index
        return None

    def command(self, tick: int, record: Mapping[str, np.ndarray]) -> tuple[np.ndarray, bool]:
        """The env action for this tick and whether it is a hold (no plan covers the tick)."""
        self.activated = None
        if self.pending is not None and tick >= self.pending.start_tick:
            self.plan, self.pending, self.activated = self.pending, None, self.pending
            self.trace.seams.append(len(self.trace.commanded))
            self.trace.plans[self.plan.request_id] = self.plan
        point = self._point(tick)  # a pending plan starts later: the plan in force still covers this tick
        if point is not None:
            pos, vel, plan, index = point
            self.trace.sources.append((plan.request_id, index))
            self.dy_prev = (pos - self.y_prev) / self.dt
        else:
            # Safe action: stay at the last commanded point, commanded velocity zero.
            pos, vel = self.y_prev.copy(), np.zeros_like(self.y_prev)
            self.trace.sources.append(None)
            self.dy_prev = vel
        self.y_prev = pos
        self.trace.commanded.append(pos)
        return np.asarray(self.plugin.action_from_plan(pos, vel, record)), point is None
