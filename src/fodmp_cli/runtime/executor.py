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

from fodmp_cli.latency import parse_lead_state


@dataclass
class ActivePlan:
    request_id: int
    #: the tick of the plan's point 0: at tick ``t`` its point ``t - start_tick`` is commanded
    start_tick: int
    pos: np.ndarray
    vel: np.ndarray
    sent: float = 0.0  # perf_counter seconds when its request went out
    #: the first tick it may take over at, where later than its start (requested ahead from the current state)
    takeover_at: int | None = None

    @property
    def takeover_tick(self) -> int:
        return self.start_tick if self.takeover_at is None else self.takeover_at


@dataclass(frozen=True)
class RequestState:
    """What a plan request carries (the observation window, ``y0, dy0`` in env units) and where the plan sits in
    time: its point 0 belongs to ``start_tick`` and it takes over at ``takeover_tick`` at the earliest."""

    obs: np.ndarray
    y0: np.ndarray
    dy0: np.ndarray
    start_tick: int
    takeover_tick: int

    @property
    def inputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.obs, self.y0, self.dy0

    def plan(self, request_id: int, pos: np.ndarray, vel: np.ndarray, sent: float = 0.0) -> ActivePlan:
        """The plan that answers this request."""
        return ActivePlan(request_id, self.start_tick, pos, vel, sent, self.takeover_tick)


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
    is commanded. A request may go out ``lead`` ticks before the plan in force has run its ``act`` steps, so that
    its reply is there when they end; ``lead_state`` says how such a plan is made:

    - ``current`` (default): from the state at the request (the commanded one, which is what the observation
      window shows), indexed by the ticks elapsed since the request; it takes over ``lead`` ticks later at its
      point ``lead``, or on arrival at the point for that tick if it is late;
    - ``predicted``: from the commanded state the robot will have reached ``lead`` ticks later (the plan in force,
      or the hold, is deterministic), starting then: a reply within the lead takes over at its first point; a
      later one at the point for the current tick.

    With a lead of 0 both are the same: a plan starts where it is requested.
    """

    def __init__(
        self,
        plugin: Any,
        obs_steps: int,
        act_steps: int,
        pred_steps: int,
        dt: float,
        initial_state: str,
        lead_state: str = "current",
    ):
        self.lead_state = parse_lead_state(lead_state)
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
        """Whether a request sent now (for a plan to take over at ``tick + lead``) is due: every ``act`` ticks."""
        if self.pending is not None:
            return False
        # Due when the plan in force would have run its act steps by the time a reply sent now is expected, counted
        # from the tick it was to take over at: one request every act ticks whatever the rule.
        return self.plan is None or tick + lead - self.plan.takeover_tick >= self.act_steps

    def request_state(self, record: Mapping[str, np.ndarray], tick: int, lead: int = 0) -> RequestState:
        """What a plan requested at ``tick``, ``lead`` ticks before it is to take over, is made from."""
        window = np.stack(self.history)
        if self.initial_state == "measured":
            y0, dy0 = (np.asarray(a, dtype=np.float64) for a in self.plugin.measured_trajectory_state(record))
            # A measured state cannot be predicted: under "predicted" the plan starts now, as with no lead.
            return RequestState(window, y0, dy0, tick, tick + lead if self.lead_state == "current" else tick)
        if self.lead_state == "current":
            return RequestState(window, self.y_prev, self.dy_prev, tick, tick + lead)
        y, dy = self.y_prev, self.dy_prev
        for t in range(tick, tick + lead):  # what command() will do until the plan starts
            point = self._point(t)
            y, dy = (y, np.zeros_like(y)) if point is None else (point[0], (point[0] - y) / self.dt)
        return RequestState(window, y, dy, tick + lead, tick + lead)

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
        if max(tick, plan.takeover_tick) - plan.start_tick >= self.pred_steps:  # nothing of it would execute
            return "expired"
        self.pending = plan
        return "accepted"

    def _point(self, tick: int) -> tuple[np.ndarray, np.ndarray, ActivePlan, int] | None:
        for plan in (self.pending, self.plan):
            if plan is None or (plan is self.pending and tick < plan.takeover_tick):
                continue
            if 0 <= tick - plan.start_tick < self.pred_steps:
                index = tick - plan.start_tick
                return plan.pos[index], plan.vel[index], plan, index
        return None

    def command(self, tick: int, record: Mapping[str, np.ndarray]) -> tuple[np.ndarray, bool]:
        """The env action for this tick and whether it is a hold (no plan covers the tick)."""
        self.activated = None
        if self.pending is not None and tick >= self.pending.takeover_tick:
            self.plan, self.pending, self.activated = self.pending, None, self.pending
            self.trace.seams.append(len(self.trace.commanded))
            self.trace.plans[self.plan.request_id] = self.plan
        point = self._point(tick)  # a pending plan takes over later: the plan in force still covers this tick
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
