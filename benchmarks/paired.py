"""Compare two `fodmp eval` reports seed by seed: is the gap between two methods more than chance?

    python benchmarks/paired.py runs/pusht/student/eval.json runs/pusht/teacher/eval.json --out paired.json

Two reports on the same seeds share each episode's start, so their outcomes are paired: pairing removes the
between-seed variance, and the success gap is judged on the discordant seeds (where one method succeeds and the
other fails) only. On the seeds both reports hold, this script reports:

* the two success rates and the discordant seeds (A only, B only);
* McNemar's exact two-sided p-value for "A and B succeed equally often" (a binomial test on the discordant seeds),
  and an approximate 95% interval for the success difference (Wald, paired);
* the mean score difference with an approximate 95% interval (normal, from the per-seed differences; none for
  reports from before ``scores_by_seed`` was recorded, or with fewer than two shared seeds).

Each p-value is for one comparison: run many and some small ones come by chance (correct for multiplicity, e.g.
Holm, before calling a gap real). Reports of different envs or tasks are refused: their seeds share numbers, not
episodes. Prints one line per comparison; ``--out`` writes the JSON. Numbers, not timings.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from fodmp_cli.reports import report_method


class ReportError(ValueError):
    """A report, or a pair of reports, that cannot be compared; the message names what is wrong."""


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: under equal rates each discordant seed is a fair coin flip."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    # Integer arithmetic throughout: 2.0**n overflows a float past ~1000 discordant seeds.
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2.0 * tail)


def paired_difference_ci95(only_a: int, only_b: int, n: int) -> list[float]:
    """Approximate 95% interval of P(A) - P(B) from paired outcomes (Wald; fine at hundreds of seeds)."""
    diff = (only_a - only_b) / n
    se = math.sqrt(max(only_a + only_b - (only_a - only_b) ** 2 / n, 0.0)) / n
    return [diff - 1.96 * se, diff + 1.96 * se]


def _check_seeds(path: Path, table: Any, name: str, check: Any, what: str) -> None:
    if not isinstance(table, dict):
        raise ReportError(f"{path}: {name} is not a table of seeds")
    for seed, value in table.items():
        if not str(seed).lstrip("-").isdigit():
            raise ReportError(f"{path}: {name}: seed {seed!r} is not an integer")
        if not check(value):
            raise ReportError(f"{path}: {name}[{seed}] is {value!r}, not {what}")


def _is_finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def load_report(path: Path) -> dict[str, Any]:
    """An eval report, checked for what the comparison reads; :class:`ReportError` names what is wrong."""
    try:
        report = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise ReportError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: not a JSON eval report ({exc})") from None
    if not isinstance(report, dict) or "successes_by_seed" not in report:
        raise ReportError(f"{path}: no successes_by_seed; is this a `fodmp eval` report?")
    _check_seeds(path, report["successes_by_seed"], "successes_by_seed", lambda v: isinstance(v, bool), "true/false")
    if report.get("scores_by_seed") is not None:
        _check_seeds(path, report["scores_by_seed"], "scores_by_seed", _is_finite_number, "a finite number")
    return report


def task_of(report: dict[str, Any]) -> tuple[Any, Any]:
    config = report.get("env_config") or {}
    return report.get("env"), config.get("task") or config.get("obs_mode")


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Paired statistics of report ``a`` against report ``b`` on the seeds both hold."""
    if None not in task_of(a) + task_of(b) and task_of(a) != task_of(b):
        raise ReportError(f"the reports are of different tasks ({task_of(a)} and {task_of(b)}): nothing to pair")
    seeds = sorted(set(a["successes_by_seed"]) & set(b["successes_by_seed"]), key=int)
    if not seeds:
        raise ReportError("the two reports share no seed")
    pairs = [(a["successes_by_seed"][s], b["successes_by_seed"][s]) for s in seeds]
    only_a = sum(x and not y for x, y in pairs)
    only_b = sum(y and not x for x, y in pairs)
    n = len(seeds)
    out: dict[str, Any] = {
        "seeds": n,
        "seed_span": f"{seeds[0]}..{seeds[-1]}",  # first and last shared seed; they need not be contiguous
        "success_a": sum(x for x, _ in pairs) / n,
        "success_b": sum(y for _, y in pairs) / n,
        "success_difference": (only_a - only_b) / n,
        "success_difference_ci95": paired_difference_ci95(only_a, only_b, n),
        "both": sum(x and y for x, y in pairs),
        "only_a": only_a,
        "only_b": only_b,
        "neither": sum(not x and not y for x, y in pairs),
        "mcnemar_exact_p": mcnemar_exact_p(only_a, only_b),
        "score_difference": None,
        "score_difference_ci95": None,
    }
    scores_a, scores_b = a.get("scores_by_seed") or {}, b.get("scores_by_seed") or {}
    if n >= 2 and all(s in scores_a and s in scores_b for s in seeds):
        diffs = [float(scores_a[s]) - float(scores_b[s]) for s in seeds]
        mean = sum(diffs) / n
        half = 1.96 * math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1)) / math.sqrt(n)
        out["score_difference"] = mean
        out["score_difference_ci95"] = [mean - half, mean + half]
    return out


def describe(report: dict[str, Any], path: Path) -> str:
    return f"{report_method(report, path)} ({path})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("a", type=Path, help="eval report A (e.g. the student's)")
    parser.add_argument("b", type=Path, nargs="+", help="eval report(s) B to compare A with (e.g. teacher, DP)")
    parser.add_argument("--out", type=Path, help="write the comparisons here as JSON")
    args = parser.parse_args()
    try:
        rows = run(args.a, args.b, args.out)
    except ReportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if args.out is not None:
        print(f"wrote {args.out} ({len(rows)} comparisons)", file=sys.stderr)


def run(path_a: Path, paths_b: list[Path], out: Path | None) -> list[dict[str, Any]]:
    a = load_report(path_a)
    rows = []
    for path in paths_b:
        b = load_report(path)
        try:
            stats = compare(a, b)
        except ReportError as exc:
            raise ReportError(f"{path_a} and {path}: {exc}") from None
        rows.append({"a": describe(a, path_a), "b": describe(b, path), **stats})
        lo, hi = stats["success_difference_ci95"]
        score = ""
        if stats["score_difference"] is not None:
            slo, shi = stats["score_difference_ci95"]
            score = f", score {stats['score_difference']:+.3f} ({slo:+.3f} to {shi:+.3f})"
        print(
            f"{rows[-1]['a']} vs {rows[-1]['b']}: {stats['success_a']:.0%} vs {stats['success_b']:.0%} on "
            f"{stats['seeds']} seeds ({stats['only_a']} only A, {stats['only_b']} only B), difference "
            f"{stats['success_difference']:+.1%} ({lo:+.1%} to {hi:+.1%}), McNemar p = {stats['mcnemar_exact_p']:.3g}"
            f"{score}"
        )
    if out is not None:
        try:
            out.write_text(json.dumps({"comparisons": rows}, indent=2, allow_nan=False) + "\n")
        except OSError as exc:
            raise ReportError(f"{out}: cannot write it ({exc.strerror or exc})") from None
    return rows


if __name__ == "__main__":
    main()
