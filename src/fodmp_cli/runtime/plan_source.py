"""Where an executor's plans come from, one interface for every way of running a policy.

The episode loop (:func:`fodmp_cli.runtime.episode.run_episode`) asks a :class:`PlanSource` for a plan whenever
the executor's plan in force has run its ``act`` steps, and hands it what arrived before each tick. Sources:

- :class:`InProcessPlanSource`: the policy in this process, as ``fodmp eval`` runs it. Each plan is ready at the
  tick it was requested at (lockstep: the simulation waits for it).
- the zenoh client of ``fodmp robot`` (``fodmp_cli.serve.robot``): a policy node over the network, in wall-clock
  time.

So executing plans, the observation window, the commanded state, seams and the trace are one piece of code
(:class:`~fodmp_cli.runtime.executor.PlanExecutor`) whatever computes the plans.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from fodmp_cli.runtime.executor import ActivePlan, PlanExecutor
from fodmp_cli.runtime.policy import Policy


class PlanSource(Protocol):
    """What the episode loop needs of a plan source (see the module docstring)."""

    #: ticks ahead of the request that its plan starts at: its ``y0, dy0`` are the commanded state predicted for
    #: then, so a plan that arrives within the lead takes over at its first point
    lead_ticks: int

    def begin_episode(self, seed: int, record: Mapping[str, np.ndarray], executor: PlanExecutor) -> None:
        """Called after the env's reset and the executor's; ``seed`` is the episode seed."""

    def before_tick(self, tick: int, executor: PlanExecutor) -> None:
        """Offer the executor every plan that became available by ``tick``."""

    def can_request(self, tick: int) -> bool:
        """Whether a request may go out now (one request is in flight at a time)."""

    def request(
        self, tick: int, start_tick: int, inputs: tuple[np.ndarray, np.ndarray, np.ndarray], executor: PlanExecutor
    ) -> None:
        """Ask for a plan from ``inputs = (observation window, y0, dy0)`` (env units) that starts at
        ``start_tick``; a plan ready at once is offered to ``executor`` here."""

    def after_command(self, tick: int, executor: PlanExecutor) -> None:
        """Called after the executor commanded ``tick`` (``executor.activated`` is the plan that took over, if
        any)."""

    def episode_summary(self) -> dict[str, Any]:
        """Fields this source adds to the episode's result."""


class InProcessPlanSource:
    """The policy in this process, planning when asked: ``fodmp eval``'s source.

    Each episode reseeds the policy with the episode seed, so an episode's plans do not depend on what ran before
    it. ``record_inputs`` keeps every plan's inputs (for ``fodmp eval --record-inputs``).
    """

    lead_ticks = 0

    def __init__(self, policy: Policy, record_inputs: bool = False) -> None:
        self.policy = policy
        self.record_inputs = record_inputs
        self._requests = 0
        self.plan_ms: list[float] = []
        self.plan_inputs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def begin_episode(self, seed: int, record: Mapping[str, np.ndarray], executor: PlanExecutor) -> None:
        self.policy.reseed(seed)
        self.plan_ms, self.plan_inputs = [], []

    def before_tick(self, tick: int, executor: PlanExecutor) -> None:
        pass  # every plan is offered when it is made

    def can_request(self, tick: int) -> bool:
        return True

    def request(
        self, tick: int, start_tick: int, inputs: tuple[np.ndarray, np.ndarray, np.ndarray], executor: PlanExecutor
    ) -> None:
        plan = self.policy.plan(*inputs)
        self._requests += 1
        self.plan_ms.append(plan.compute_ms)
        if self.record_inputs:
            self.plan_inputs.append(inputs)
        executor.offer(ActivePlan(self._requests, start_tick, plan.pos, plan.vel), tick)

    def after_command(self, tick: int, executor: PlanExecutor) -> None:
        pass

    def episode_summary(self) -> dict[str, Any]:
        summary: dict[str, Any] = {"plan_ms": list(self.plan_ms)}
        if self.record_inputs:
            summary["plan_inputs"] = [
                {"obs": o.tolist(), "y0": y.tolist(), "dy0": d.tolist()} for o, y, d in self.plan_inputs
            ]
        return summary
