"""Per-plan latency of policy files at batch 1 (network calls + decode, as `fodmp eval` times them).

    python benchmarks/latency.py runs/metaworld-push/teacher runs/metaworld-push/teacher@35 \
        runs/metaworld-push/student --plans 500

``PATH@N`` samples that policy with N steps instead of its own (``fodmp eval --sampler-steps N``): e.g. a
teacher at MPD's evaluation setting of 35 ODE levels. Residual-MLP policies (teachers, one-step students) plan
through their fused form (``runtime/fused.py``), as in ``fodmp eval`` and ``serve``; ``--general`` also times each of
them on the general path, the sampler loop (``PATH [general]``).

Plans use a fixed observation window from the policy's own normalizer range, after warm-up, on one
intra-op thread (the serving default); the policies take turns plan by plan, so their ratios hold even when the
machine's speed drifts. Run it on a quiet machine all the same: it measures wall-clock time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from fodmp_cli.runtime.policy import Policy
from fodmp_cli.runtime.policy_file import resolve_policy_path
from fodmp_cli.threads import set_threads


def parse_target(text: str) -> tuple[Path, int | None]:
    """``PATH`` or ``PATH@STEPS``."""
    path, sep, steps = text.rpartition("@")
    if not sep or not steps.isdigit():
        return Path(text), None
    return Path(path), int(steps)


class Subject:
    """One policy under test, with a fixed observation window from its own normalizer range."""

    def __init__(self, target: str, fused: bool = True) -> None:
        path, steps = parse_target(target)
        self.target = target if fused else f"{target} [general]"
        self.policy = Policy.from_file(resolve_policy_path(path), sampler_steps=steps, fused=fused)
        traj_offset = self.policy.normalizer.offsets["traj"].numpy()
        self.obs = np.tile(self.policy.normalizer.offsets["obs"].numpy(), (self.policy.obs_steps, 1))
        self.y0, self.dy0 = traj_offset.copy(), np.zeros_like(traj_offset)
        self.times: list[float] = []

    def plan_ms(self) -> float:
        start = time.perf_counter()
        self.policy.plan(self.obs, self.y0, self.dy0)
        return (time.perf_counter() - start) * 1000

    def row(self) -> dict:
        ms = np.array(self.times)
        return {
            "policy": self.target,
            "method": self.policy.method,
            "kind": self.policy.kind,
            "network_calls": self.policy.network_calls,
            "planner": self.policy.planner,
            "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()),
            "plans": len(ms),
            "threads": torch.get_num_threads(),
        }


def measure(targets: list[str], plans: int, warmup: int, sequential: bool = False, general: bool = False) -> list[dict]:
    """Round robin by default: plan i of every policy runs before plan i + 1 of any, so a shared machine's slow
    and fast moments fall on all policies alike. It is also the colder measurement: each plan starts after other
    weights went through the caches, as on a robot where the simulator runs between plans. ``sequential``
    times each policy's plans back to back instead (warm caches: the best case)."""
    subjects = [Subject(t) for t in targets]
    if general:  # each fused policy once more, planning the general way (the sampler loop)
        subjects += [Subject(s.target, fused=False) for s in subjects if s.policy.planner == "fused"]
    for subject in subjects:
        for _ in range(warmup):
            subject.plan_ms()
    if sequential:
        for subject in subjects:
            subject.times.extend(subject.plan_ms() for _ in range(plans))
    else:
        for _ in range(plans):
            for subject in subjects:
                subject.times.append(subject.plan_ms())
    return [s.row() for s in subjects]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", help="run directories or policy files, each optionally @STEPS")
    parser.add_argument("--plans", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--sequential", action="store_true", help="each policy's plans back to back (warm caches)")
    parser.add_argument("--general", action="store_true", help="also time each fused policy on the general path")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/latency.json"))
    args = parser.parse_args()
    set_threads(args.threads)
    rows = measure(args.policies, args.plans, args.warmup, args.sequential, general=args.general)
    result = {"rows": rows, "order": "sequential" if args.sequential else "round_robin"}
    if len(rows) >= 2:
        result["speedup_p50_first_over_others"] = [rows[0]["p50_ms"] / r["p50_ms"] for r in rows[1:]]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
