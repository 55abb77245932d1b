"""Is one method ahead of another on average over tasks? Paired per task, then averaged.

    python benchmarks/task_average.py --a runs/*/student/eval.json --b runs/*/dp/eval.json --out average.json

The goal "FODMP >= DP on average over tasks" weighs every task equally, whatever its number of seeds. Each task's
two reports are paired seed by seed (``paired.py``); the average gap is the mean of the per-task gaps, and, the
tasks' seeds being independent, its variance is the sum of the per-task paired variances over the number of tasks
squared. The script prints both averages, the gap with an approximate 95% interval (normal) and a two-sided
p-value for "no gap on average"; both are approximations, fair with tens of discordant seeds over the tasks, and
absent where the outcomes have no spread at all (e.g. one task, 10/10 against 0/10).
Each side must hold one report per task, the same tasks on both sides (a task is
the env with its task or observation mode); ``--out`` writes the JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from paired import ReportError, compare, describe, load_report, task_of


def paired_variance(only_a: int, only_b: int, n: int) -> float:
    """Variance of one task's paired success difference (the Wald variance behind ``paired.py``'s interval)."""
    return max(only_a + only_b - (only_a - only_b) ** 2 / n, 0.0) / n**2


def normal_two_sided_p(z: float) -> float:
    return math.erfc(abs(z) / math.sqrt(2.0))


def by_task(paths: list[Path], side: str) -> dict[tuple[Any, Any], tuple[Path, dict[str, Any]]]:
    tasks: dict[tuple[Any, Any], tuple[Path, dict[str, Any]]] = {}
    for path in paths:
        report = load_report(path)
        task = task_of(report)
        if None in task:
            raise ReportError(f"{path}: the report names no env and task, so it cannot be matched to a task")
        if task in tasks:
            raise ReportError(f"--{side}: {tasks[task][0]} and {path} are both of {task[0]} {task[1]}")
        tasks[task] = (path, report)
    return tasks


def average_gap(paths_a: list[Path], paths_b: list[Path]) -> dict[str, Any]:
    a, b = by_task(paths_a, "a"), by_task(paths_b, "b")
    if set(a) != set(b):
        missing = sorted(
            f"{env} {task} (only in --{side}: {x[(env, task)][0]})"
            for side, x, y in (("a", a, b), ("b", b, a))
            for env, task in set(x) - set(y)
        )
        raise ReportError(f"the two sides must cover the same tasks: {', '.join(missing)}")
    tasks = []
    for task in sorted(a, key=str):
        (path_a, report_a), (path_b, report_b) = a[task], b[task]
        try:
            stats = compare(report_a, report_b)
        except ReportError as exc:
            raise ReportError(f"{path_a} and {path_b}: {exc}") from None
        tasks.append(
            {"env": task[0], "task": task[1], "a": describe(report_a, path_a), "b": describe(report_b, path_b), **stats}
        )
    return average_of(tasks)


def average_of(tasks: list[dict[str, Any]]) -> dict[str, Any]:
    """The equal-weight average of per-task paired comparisons (:func:`paired.compare`'s statistics), each task's
    variance from its discordant seeds; returns them under ``per_task`` with their variances."""
    tasks = [{**t, "variance": paired_variance(t["only_a"], t["only_b"], t["seeds"])} for t in tasks]
    count = len(tasks)
    gap = sum(t["success_difference"] for t in tasks) / count
    se = math.sqrt(sum(t["variance"] for t in tasks)) / count
    return {
        "tasks": count,
        "average_a": sum(t["success_a"] for t in tasks) / count,
        "average_b": sum(t["success_b"] for t in tasks) / count,
        "average_difference": gap,
        # With no spread (every task identical, or wholly one-sided) the normal approximation says nothing.
        "average_difference_ci95": [gap - 1.96 * se, gap + 1.96 * se] if se > 0 or gap == 0 else None,
        "p_value": normal_two_sided_p(gap / se) if se > 0 else (1.0 if gap == 0 else None),
        "per_task": tasks,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--a", type=Path, nargs="+", required=True, help="method A's eval reports, one per task")
    parser.add_argument("--b", type=Path, nargs="+", required=True, help="method B's eval reports, same tasks")
    parser.add_argument("--out", type=Path, help="write the result here as JSON")
    args = parser.parse_args()
    try:
        result = average_gap(args.a, args.b)
        if args.out is not None:
            try:
                args.out.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
            except OSError as exc:
                raise ReportError(f"{args.out}: cannot write it ({exc.strerror or exc})") from None
    except ReportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    for t in result["per_task"]:
        gap = t["success_difference"]
        print(
            f"{t['env']} {t['task']}: {t['success_a']:.1%} vs {t['success_b']:.1%} on {t['seeds']} seeds ({gap:+.1%})"
        )
    spread = "no interval: the outcomes have no spread to judge it by; see paired.py per task)"
    if result["p_value"] is not None:
        lo, hi = result["average_difference_ci95"]
        spread = f"{lo:+.2%} to {hi:+.2%}), p = {result['p_value']:.3g}"
    print(
        f"average over {result['tasks']} tasks: {result['average_a']:.2%} vs {result['average_b']:.2%}, difference "
        f"{result['average_difference']:+.2%} ({spread}"
    )


if __name__ == "__main__":
    main()
