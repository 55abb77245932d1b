"""MetaWorld scripted experts: success rate, steps to first success and env speed per task, suite averages.

    python benchmarks/metaworld_experts.py --episodes 20 [--tasks push-v3 door-open-v3 ...] [--seed 0]
        [--max-steps 500] [--out benchmarks/results/metaworld_experts.json]

Episodes run through the plugin's own env (``fodmp/MetaWorld-v0``, per-seed goals, ending at the first
success) with the seeds ``fodmp collect`` would use for a recipe with ``--seed``, so the figures are
those of the data a recipe collects. Without ``--tasks`` the nine tasks of the easy/medium/hard suites
run. Prints one JSON object and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

from fodmp_cli.data.seeds import SEED_SCHEME, episode_seed
from fodmp_cli.registry import load_env
from fodmp_metaworld import SUITES
from fodmp_metaworld.sim import package_versions

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "metaworld_experts.json"


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def run_task(task: str, seeds: list[int], max_steps: int) -> dict[str, object]:
    cls = load_env("metaworld")
    plugin = cls(cls.Config(task=task, max_episode_steps=max_steps))
    started = time.perf_counter()
    env = plugin.make_env()
    make_s = time.perf_counter() - started
    expert = plugin.make_expert()
    step_s = expert_s = 0.0
    steps_total = 0
    first_success: list[int | None] = []
    try:
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            expert.reset(env, seed)
            success_at = None
            for step in range(max_steps):
                t0 = time.perf_counter()
                action = expert.act(obs, info, env)
                t1 = time.perf_counter()
                obs, _, terminated, truncated, info = env.step(action)
                t2 = time.perf_counter()
                expert_s += t1 - t0
                step_s += t2 - t1
                steps_total += 1
                if success_at is None and plugin.is_success(info):
                    success_at = step + 1
                if terminated or truncated:
                    break
            first_success.append(success_at)
    finally:
        env.close()
    successful = [s for s in first_success if s is not None]
    low, high = wilson(len(successful), len(seeds))
    return {
        "task": task,
        "episodes": len(seeds),
        "successes": len(successful),
        "success_rate": len(successful) / len(seeds),
        "success_ci95": [round(low, 4), round(high, 4)],
        "mean_steps_to_success": round(statistics.fmean(successful), 2) if successful else None,
        "max_steps_to_success": max(successful) if successful else None,
        "failed_seeds": [seed for seed, s in zip(seeds, first_success, strict=True) if s is None],
        "env_steps_per_s": round(steps_total / step_s, 1) if step_s > 0 else None,
        "expert_ms_per_step": round(1e3 * expert_s / steps_total, 4) if steps_total else None,
        "make_env_s": round(make_s, 3),
    }


def main(argv: list[str] | None = None) -> int:
    nine = [task for members in SUITES.values() for task in members]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--tasks", nargs="+", default=nine, metavar="TASK")
    parser.add_argument("--seed", type=int, default=0, help="recipe seed whose collect seeds are used")
    parser.add_argument("--max-steps", type=int, default=500)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")

    seeds = [episode_seed(args.seed, i) for i in range(args.episodes)]
    results = {}
    for index, task in enumerate(args.tasks, start=1):
        started = time.perf_counter()
        results[task] = run_task(task, seeds, args.max_steps)
        r = results[task]
        print(
            f"[{index}/{len(args.tasks)}] {task}: success {r['successes']}/{r['episodes']}, "
            f"mean steps {r['mean_steps_to_success']}, {r['env_steps_per_s']} env steps/s "
            f"({time.perf_counter() - started:.1f} s)",
            file=sys.stderr,
            flush=True,
        )
    suites = {}
    for suite, members in SUITES.items():
        rows = [results[t] for t in members if t in results]
        if len(rows) != len(members):
            continue  # only suites whose every task ran get an average
        steps = [r["mean_steps_to_success"] for r in rows if r["mean_steps_to_success"] is not None]
        suites[suite] = {
            "tasks": list(members),
            "mean_success_rate": round(statistics.fmean(r["success_rate"] for r in rows), 4),
            "mean_steps_to_success": round(statistics.fmean(steps), 2) if steps else None,
        }
    report = {
        "benchmark": "metaworld_experts",
        "episodes_per_task": args.episodes,
        "seeds": {"recipe_seed": args.seed, "scheme": SEED_SCHEME, "first": seeds[:5]},
        "max_steps": args.max_steps,
        "success_definition": "info['success'] == 1 at any step; episodes end at the first success",
        "goals": "per_seed",
        "tasks": results,
        "suites": suites,
        "versions": {**package_versions(), "python": platform.python_version()},
        "machine": {"platform": platform.platform(), "processor": platform.processor() or None},
    }
    text = json.dumps(report, indent=2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(args.out.suffix + ".tmp")
    tmp.write_text(text + "\n")
    tmp.replace(args.out)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
