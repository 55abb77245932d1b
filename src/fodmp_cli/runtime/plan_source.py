"""Where an executor's plans come from, one interface for every way of running a policy.

The episode loop (:func:`fodmp_cli.runtime.episode.run_episode`) asks a :class:`PlanSource` for a plan whenever
the executor's plan in force has run its ``act`` steps, and hands it what arrived before each tick. Sources:

- :class:`InProcessPlanSource`: the policy in this process, as ``fodmp eval`` runs it, in simulated time: a plan
  is ready after the latency model's delay (lockstep when it is 0: the simulation waits for it);
- :class:`RealTimeChunkingSource`: the same for a chunk teacher executed with real-time chunking;
- the zenoh client of ``fodmp robot`` (``fodmp_cli.serve.robot``): a policy node over the network, in wall-clock
  time.

So executing plans, the observation window, the commanded state, seams and the trace are one piece of code
(:class:`~fodmp_cli.runtime.executor.PlanExecutor`) whatever computes the plans.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from fodmp_cli.latency import LatencyModel, ready_tick
from fodmp_cli.runtime.executor import ActivePlan, PlanExecutor, RequestState
from fodmp_cli.runtime.policy import Plan, Policy


class PlanSource(Protocol):
    """What the episode loop needs of a plan source (see the module docstring)."""

    #: ticks between a request and when its plan is to take over (the executor's ``lead_state`` says from which
    #: state the plan is made and where it is entered)
    lead_ticks: int

    def begin_episode(self, seed: int, record: Mapping[str, np.ndarray], executor: PlanExecutor) -> None:
        """Called after the env's reset and the executor's; ``seed`` is the episode seed."""

    def before_tick(self, tick: int, executor: PlanExecutor) -> None:
        """Offer the executor every plan that became available by ``tick``."""

    def can_request(self, tick: int) -> bool:
        """Whether a request may go out now (one request is in flight at a time)."""

    def request(self, tick: int, state: RequestState, executor: PlanExecutor) -> None:
        """Ask for a plan from ``state`` (observation window, ``y0, dy0`` in env units, where it sits in time); a
        plan ready at once is offered to ``executor`` here."""

    def after_command(self, tick: int, executor: PlanExecutor) -> None:
        """Called after the executor commanded ``tick`` (``executor.activated`` is the plan that took over, if
        any)."""

    def episode_summary(self) -> dict[str, Any]:
        """Fields this source adds to the episode's result."""


class InProcessPlanSource:
    """The policy in this process, planning when asked: ``fodmp eval``'s source, in simulated time.

    Each plan is computed at once but becomes available only after the latency model's delay
    (:mod:`~fodmp_cli.latency`): at the first tick at or after ``request time + delay``. Latency ``0`` is lockstep,
    the plan in force at its own tick. One request is in flight at a time, as on one accelerator; it is issued
    ``lead_ticks`` before the plan is to take over (:func:`~fodmp_cli.latency.lead_ticks`). Each episode reseeds
    the policy with the episode seed, so an episode's plans do not depend on what ran before it.
    ``record_inputs`` keeps every plan's inputs (for ``fodmp eval --record-inputs``).
    """

    def __init__(
        self,
        policy: Policy,
        latency: LatencyModel | None = None,
        lead_ticks: int = 0,
        record_inputs: bool = False,
    ) -> None:
        self.policy = policy
        self.latency = latency or LatencyModel("lockstep")
        self.lead_ticks = lead_ticks
        self.record_inputs = record_inputs
        self._requests = 0
        self._begin()

    def _begin(self) -> None:
        self.plan_ms: list[float] = []
        self.delay_ms: list[float] = []
        self.plan_inputs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.late_plans = 0  # available after the tick they were to take over at: entered at a later point
        self.discarded: dict[str, int] = {"stale": 0, "expired": 0}
        self._in_flight: tuple[int, ActivePlan] | None = None  # (ready tick, plan)

    def begin_episode(self, seed: int, record: Mapping[str, np.ndarray], executor: PlanExecutor) -> None:
        self.policy.reseed(seed)
        self._begin()

    def before_tick(self, tick: int, executor: PlanExecutor) -> None:
        if self._in_flight is not None and self._in_flight[0] <= tick:
            self._deliver(tick, executor)

    def can_request(self, tick: int) -> bool:
        return self._in_flight is None

    def _plan(self, tick: int, state: RequestState, executor: PlanExecutor) -> Plan:
        return self.policy.plan(*state.inputs)

    def request(self, tick: int, state: RequestState, executor: PlanExecutor) -> None:
        plan = self._plan(tick, state, executor)
        self._requests += 1
        delay = self.latency.delay_s(plan.compute_ms)
        self.plan_ms.append(plan.compute_ms)
        self.delay_ms.append(delay * 1000.0)
        if self.record_inputs:
            self.plan_inputs.append(state.inputs)
        ready = ready_tick(tick, delay, self.policy.dt)
        self._in_flight = (ready, state.plan(self._requests, plan.pos, plan.vel))
        if ready <= tick:
            self._deliver(tick, executor)

    def _deliver(self, tick: int, executor: PlanExecutor) -> None:
        assert self._in_flight is not None
        ready, plan = self._in_flight
        self._in_flight = None
        if ready > plan.takeover_tick:
            self.late_plans += 1
        verdict = executor.offer(plan, tick)
        if verdict != "accepted":
            self.discarded[verdict] += 1

    def after_command(self, tick: int, executor: PlanExecutor) -> None:
        pass

    def episode_summary(self) -> dict[str, Any]:
        summary: dict[str, Any] = {
            "plan_ms": list(self.plan_ms),
            "delay_ms": list(self.delay_ms),
            "late_plans": self.late_plans,
            "discarded_plans": dict(self.discarded),
        }
        if self.record_inputs:
            summary["plan_inputs"] = [
                {"obs": o.tolist(), "y0": y.tolist(), "dy0": d.tolist()} for o, y, d in self.plan_inputs
            ]
        return summary


class RealTimeChunkingSource(InProcessPlanSource):
    """Real-time chunking (Black, Galliker, Levine 2025) of a chunk teacher (Diffusion Policy): training-free.

    A chunk is requested every ``act`` steps (``s``) and indexed from its request; the ``d`` actions that execute
    while it is computed (``d``: ``frozen_ticks``, the expected delay in ticks) are the old chunk's, so they are
    frozen (weight 1) and the new chunk is inpainted toward them by guidance
    (:class:`~fodmp_cli.models.denoiser.Guide`); the next ones, up to ``H - s`` (H the chunk's length), are guided
    with weights decaying exponentially toward the old chunk's remaining actions; the rest is free. The chunk takes
    over at its point ``d``, continuing what was executed, and runs ``s`` steps.
    """

    def __init__(self, policy: Policy, latency: LatencyModel, frozen_ticks: int, record_inputs: bool = False) -> None:
        # No lead: a chunk is indexed from its request, its first d points being the frozen, already executing ones.
        super().__init__(policy, latency, lead_ticks=0, record_inputs=record_inputs)
        self.frozen_ticks = frozen_ticks

    def _plan(self, tick: int, state: RequestState, executor: PlanExecutor) -> Plan:
        policy = self.policy
        target = executor.planned_positions(tick, policy.pred_steps)
        weights = rtc_weights(policy.pred_steps, policy.act_steps, self.frozen_ticks)
        return policy.plan(*state.inputs, guide=(target, weights))


def rtc_weights(horizon: int, executed: int, delay: int) -> np.ndarray:
    """Real-time chunking's soft mask over a chunk of ``horizon`` steps (their Eq. 5): 1 on the ``delay`` frozen
    steps, exponentially decaying weights up to ``horizon - executed``, 0 after."""
    delay = min(max(delay, 0), horizon)
    end = max(horizon - executed, delay)
    weights = np.zeros(horizon)
    weights[:delay] = 1.0
    for i in range(delay, end):
        c = (end - i) / (end - delay + 1)
        weights[i] = c * (np.exp(c) - 1) / (np.e - 1)
    return weights
