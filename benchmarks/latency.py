"""Per-plan latency of policy files at batch 1 (network calls + decode, as `fodmp eval` times them).

    python benchmarks/latency.py runs/metaworld-push/teacher runs/metaworld-push/teacher@35 \
        runs/metaworld-push/student --plans 500

``PATH@N`` samples that policy with N steps instead of its own (``fodmp eval --sampler-steps N``): e.g. a
teacher at MPD's evaluation setting of 35 ODE levels.

Plans use a fixed observation window from the policy's own normalizer range, after warm-up, on one
intra-op thread (the serving default). Run it on a quiet machine: it measures wall-clock time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from fodmp_cli.evaluate import resolve_policy_path
from fodmp_cli.policy import Policy


def parse_target(text: str) -> tuple[Path, int | None]:
    """``PATH`` or ``PATH@STEPS``."""
    path, sep, steps = text.rpartition("@")
    if not sep or not steps.isdigit():
        return Path(text), None
    return Path(path), int(steps)


def measure(target: str, plans: int, warmup: int) -> dict:
    path, steps = parse_target(target)
    policy = Policy.from_file(resolve_policy_path(path), sampler_steps=steps)
    obs_offset = policy.normalizer.offsets["obs"].numpy()
    traj_offset = policy.normalizer.offsets["traj"].numpy()
    obs = np.tile(obs_offset, (policy.obs_steps, 1))
    y0, dy0 = traj_offset.copy(), np.zeros_like(traj_offset)
    for _ in range(warmup):
        policy.plan(obs, y0, dy0)
    times = []
    for _ in range(plans):
        start = time.perf_counter()
        policy.plan(obs, y0, dy0)
        times.append((time.perf_counter() - start) * 1000)
    ms = np.array(times)
    return {
        "policy": target,
        "method": policy.method,
        "kind": policy.kind,
        "network_calls": policy.network_calls,
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "plans": plans,
        "threads": torch.get_num_threads(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", help="run directories or policy files, each optionally @STEPS")
    parser.add_argument("--plans", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/latency.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = [measure(p, args.plans, args.warmup) for p in args.policies]
    result = {"rows": rows}
    if len(rows) >= 2:
        result["speedup_p50_first_over_others"] = [rows[0]["p50_ms"] / r["p50_ms"] for r in rows[1:]]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
