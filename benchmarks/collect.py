"""Expert data collection throughput: episodes per minute of ``fodmp collect`` with 1 and 2 workers.

Each worker count collects the same recipe into a fresh store (in a temporary folder); the wall time
includes starting the workers (spawned interpreters that import torch and the env) and writing the
zarr store, i.e. what a user waits for. Worker start-up is also timed on its own (a pool started and
configured, then closed), so ``episodes_per_minute_after_startup`` estimates the steady rate that long
collections see. The stores are compared afterwards: the same recipe must give the same dataset
whatever the worker count.

    python benchmarks/collect.py [--recipe recipes/pusht.yaml] [--episodes 6] [--workers 1 2]
                                 [--out benchmarks/results/collect-<recipe name>.json]

Prints one JSON object and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from fodmp_cli import registry
from fodmp_cli.data.collect_pool import make_pool
from fodmp_cli.data.replay_buffer import ReplayBuffer
from fodmp_cli.recipe import Recipe, load_recipe
from fodmp_cli.stages.collect import collect


def _same_datasets(paths: list[str], others: list[str]) -> bool:
    for mine, theirs in zip(paths, others, strict=True):
        a, b = ReplayBuffer.open(mine), ReplayBuffer.open(theirs)
        if a.keys != b.keys or not np.array_equal(a.episode_ends, b.episode_ends):
            return False
        if not all(np.array_equal(a.array(key), b.array(key)) for key in a.keys):
            return False
        if not np.array_equal(a.episode_seeds, b.episode_seeds):
            return False
    return True


def startup_seconds(recipe: Recipe, workers: int) -> float:
    """Seconds to start ``workers`` workers and build the env plugin in each (0 for the in-process one)."""
    if workers == 1:
        return 0.0
    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    suite = plugin.suite()
    config = (suite[0][1] if suite else recipe.env_config).model_dump(mode="json")
    started = time.perf_counter()
    pool = make_pool(recipe.env.name, workers)
    try:
        pool.configure(config)
        return time.perf_counter() - started
    finally:
        pool.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipe", type=Path, default=Path("recipes/pusht.yaml"))
    parser.add_argument("--episodes", type=int, default=6, help="successful episodes per run")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    load_before = os.getloadavg()[0]
    runs: list[dict[str, Any]] = []
    stores: dict[int, list[str]] = {}
    with tempfile.TemporaryDirectory(prefix="fodmp-collect-bench-") as tmp:
        for workers in args.workers:
            overrides = [*args.overrides, f"data.episodes={args.episodes}", f"data.workers={workers}"]
            recipe = load_recipe(args.recipe, overrides)
            summary = collect(recipe, out=str(Path(tmp) / f"w{workers}" / "data.zarr"), quiet=True)
            stores[workers] = summary["paths"]
            startup = startup_seconds(recipe, workers)
            steady = summary["seconds"] - startup
            runs.append(
                {
                    "workers": workers,
                    "seconds": summary["seconds"],
                    "episodes": summary["new_episodes"],
                    "episodes_per_minute": summary["episodes_per_minute"],
                    "startup_seconds": round(startup, 3),
                    "episodes_per_minute_after_startup": round(60 * summary["new_episodes"] / steady, 2)
                    if steady > 0
                    else None,
                    "steps": summary["steps"],
                    "steps_per_second": round(summary["steps"] / summary["seconds"], 1),
                    "attempts": summary["attempts"],
                    "expert_success_rate": summary["success_rate"],
                }
            )
        first = stores[args.workers[0]]
        identical = all(_same_datasets(first, stores[w]) for w in args.workers[1:])
    recipe = load_recipe(args.recipe, args.overrides)
    result = {
        "benchmark": "collect",
        "recipe": str(args.recipe),
        "env": recipe.env.name,
        "episodes": args.episodes,
        "runs": runs,
        "speedup": {
            str(r["workers"]): round(r["episodes_per_minute"] / runs[0]["episodes_per_minute"], 2) for r in runs
        },
        "identical_across_workers": identical,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            # a shared machine's other work shows here: W workers only help with W idle cores
            "load_average_1min": {"before": round(load_before, 2), "after": round(os.getloadavg()[0], 2)},
        },
        "note": "seconds include worker start-up (spawned interpreters importing torch and the env) and zarr writes",
    }
    out = args.out or Path("benchmarks/results") / f"collect-{recipe.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
