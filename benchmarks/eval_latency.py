"""Plan latency in the eval loop: the issue's measure, the policies' plans timed inside their own rollouts.

Each policy is rolled out on the same seeds, one policy at a time on one thread (``fodmp eval``'s rollouts set it),
and the policies take turns over ``--repeats`` rounds, so a slow stretch of the machine lands in one round rather
than on one policy; drift within a round is not shared (compare the rounds). Unlike ``latency.py`` the
simulator runs between plans: each plan starts with whatever the env's step left in the caches. That is where a
student whose planning weights outgrow a core's L2 likely loses against one whose weights fit (docs/results.md, "Narrow
students on every task").
Nothing is written into the run directories (the reports go to ``--out`` only).

    python benchmarks/eval_latency.py runs/metaworld-reach/teacher runs/metaworld-reach/student-w384 \
        --episodes 30 --repeats 2 --out benchmarks/results/eval-latency-reach-w384.json
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch
from threadpoolctl import threadpool_info

from fodmp_cli.artifacts import check_output_path
from fodmp_cli.errors import UserError
from fodmp_cli.runtime.policy_file import resolve_policy_path
from fodmp_cli.stages.evaluate import evaluate


def measure(policies: list[str], episodes: int, seed: int, repeats: int) -> dict:
    """``rounds[r][i]``: policy i's eval-loop latency in round r; ratios of the first policy's p50 to each other's."""
    paths = [resolve_policy_path(Path(p)) for p in policies]  # a file target: evaluate writes no report
    rounds = []
    for _ in range(repeats):
        rows = []
        for policy, path in zip(policies, paths, strict=True):
            report = evaluate(path, episodes, seed, quiet=True)
            latency = report["latency_ms"]
            rows.append(
                {
                    "policy": policy,
                    "method": report["method"],
                    "network_calls_per_plan": report["network_calls_per_plan"],
                    "p50_ms": latency["p50"],
                    "p99_ms": latency["p99"],
                    "plans": latency["plans"],
                    "planner": latency["planner"],
                    "success_rate": report["success_rate"],
                }
            )
        rounds.append(rows)
    ratios = [[rows[0]["p50_ms"] / row["p50_ms"] for row in rows[1:]] for rows in rounds]
    return {
        "episodes": episodes,
        "seed": seed,
        "threads": torch.get_num_threads(),  # as the rollouts left it: fodmp eval plans on one thread
        # The fused plans' GEMVs run on numpy's BLAS, whose threads the rollouts set too (fodmp_cli/threads.py).
        "blas_threads": sorted({info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas"}),
        "rounds": rounds,
        "speedup_p50_first_over_others": ratios,
        # Per other policy, over the rounds: the median ratio (a single round can catch the machine mid-drift).
        "median_speedup": [statistics.median(r[i] for r in ratios) for i in range(len(policies) - 1)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", help="run directories or policy files; the first is the reference")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1_000_000, help="first eval seed (apart from the data's)")
    parser.add_argument("--repeats", type=int, default=2, help="rounds of the policies taking turns")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/eval-latency.json"))
    args = parser.parse_args()
    if len(args.policies) < 2 or args.episodes < 1 or args.repeats < 1:
        parser.error("give a reference policy and at least one other, --episodes >= 1 and --repeats >= 1")
    try:
        check_output_path(args.out, "--out", "file")  # before minutes of rollouts
        result = measure(args.policies, args.episodes, args.seed, args.repeats)
    except UserError as exc:  # a missing run, seeds that overlap the data's: the message, not a traceback
        raise SystemExit(f"error: {exc}") from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    for rows, ratios in zip(result["rounds"], result["speedup_p50_first_over_others"], strict=True):
        cells = [f"{Path(r['policy']).name} {r['p50_ms']:.3f} ms" for r in rows]
        print(" | ".join(cells), "| speed-up", " ".join(f"{x:.1f}x" for x in ratios))
    print("median speed-up:", " ".join(f"{x:.1f}x" for x in result["median_speedup"]))


if __name__ == "__main__":
    main()
