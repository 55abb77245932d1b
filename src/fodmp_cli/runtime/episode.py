"""One closed-loop episode: the env, the executor and a plan source, shared by fodmp eval and fodmp robot."""

from __future__ import annotations

from typing import Any

import numpy as np

from fodmp_cli.runtime.metrics import smoothness
from fodmp_cli.runtime.policy import (
    Policy,
    RecedingHorizonController,
)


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
    policy: Policy, plugin: Any, env: Any, seed: int, max_steps: int, record_inputs: bool = False
) -> dict[str, Any]:
    initial_state = policy.meta["action_mapping"]["initial_state"]
    controller = RecedingHorizonController(policy, plugin, initial_state, record_inputs=record_inputs)
    policy.reseed(seed)
    obs, info = env.reset(seed=seed)
    record = plugin.record(obs, info)
    controller.reset(record)
    outcome = EpisodeOutcome(plugin, info)
    for step in range(max_steps):
        action = controller.act(record)
        obs, _, terminated, truncated, info = env.step(action)
        record = plugin.record(obs, info)
        controller.observe(record)
        outcome.update(info, step + 1)
        if terminated or truncated:
            break
    commanded = np.asarray(controller.stats.commanded)
    result = {
        "seed": seed,
        **outcome.as_dict(),
        "plan_ms": controller.stats.plan_ms,
        "smoothness": smoothness(commanded, controller.stats.seams, policy.dt),
    }
    if record_inputs:
        inputs = controller.stats.plan_inputs
        result["plan_inputs"] = [{"obs": o.tolist(), "y0": y.tolist(), "dy0": d.tolist()} for o, y, d in inputs]
    return result
