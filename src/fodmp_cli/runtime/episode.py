"""One closed-loop episode: the env, the executor and a plan source, shared by fodmp eval and fodmp robot."""

from __future__ import annotations

from typing import Any

import numpy as np

from fodmp_cli.runtime.executor import PlanExecutor
from fodmp_cli.runtime.metrics import smoothness
from fodmp_cli.runtime.plan_source import PlanSource


class EpisodeOutcome:
    """Success, score and length of one episode as it unfolds; shared by `fodmp eval` and `fodmp robot`."""

    def __init__(self, plugin: Any, first_info: Any) -> None:
        self.plugin = plugin
        self.success = False
        self.score = float(plugin.score(first_info))
        self.steps = 0
        self.first_success_step: int | None = None

    def update(self, info: Any, steps: int) -> None:
        self.steps = steps
        self.score = max(self.score, float(self.plugin.score(info)))
        if not self.success and self.plugin.is_success(info):
            self.success, self.first_success_step = True, steps

    def as_dict(self) -> dict[str, Any]:
        return {
            "success": self.success,
            "score": self.score,
            "steps": self.steps,
            "first_success_step": self.first_success_step,
        }


def run_episode(
    env: Any, plugin: Any, executor: PlanExecutor, source: PlanSource, seed: int, max_steps: int
) -> dict[str, Any]:
    """One episode from ``env.reset(seed=seed)``: every tick, plans that arrived go to the executor, a request
    goes out when the plan in force has run its ``act`` steps, and the executor commands the tick."""
    obs, info = env.reset(seed=seed)
    record = plugin.record(obs, info)
    executor.reset(record)
    source.begin_episode(seed, record, executor)
    outcome = EpisodeOutcome(plugin, info)
    group = plugin.episode_group(info)
    held = 0
    lead = source.lead_ticks
    for tick in range(max_steps):
        source.before_tick(tick, executor)
        if executor.needs_plan(tick, lead) and source.can_request(tick):
            source.request(tick, executor.request_state(record, tick, lead), executor)
        action, was_held = executor.command(tick, record)
        held += was_held
        source.after_command(tick, executor)
        obs, _, terminated, truncated, info = env.step(action)
        record = plugin.record(obs, info)
        executor.observe(record)
        outcome.update(info, tick + 1)
        if terminated or truncated:
            break
    trace = executor.trace
    return {
        "seed": seed,
        **outcome.as_dict(),
        "group": group,
        "held_ticks": held,
        "plans_used": len(trace.seams),
        "smoothness": smoothness(np.asarray(trace.commanded), trace.seams, executor.dt),
        # what was commanded each tick and where plans took over (reports plot one episode's motion)
        "trace": {"dt": executor.dt, "commanded": np.asarray(trace.commanded).tolist(), "seams": list(trace.seams)},
        **source.episode_summary(),
    }
