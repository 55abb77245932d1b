"""Compare two `fodmp eval` reports seed by seed: is the gap between two methods more than chance?

    python benchmarks/paired.py runs/pusht/student/eval.json runs/pusht/teacher/eval.json --out paired.json

Two reports on the same seeds share each episode's start, so their outcomes are paired. Wilson intervals on each
rate ignore that and are far wider than the uncertainty of the difference. This script reports, on the seeds both
reports hold:

* the two success rates and the discordant seeds (A only, B only);
* McNemar's exact two-sided p-value for "A and B succeed equally often" (a binomial test on the discordant seeds);
* the mean score difference with a 95% interval from the per-seed differences (reports from before
  ``scores_by_seed`` was recorded give none).

Prints one line per comparison; ``--out`` writes the JSON. Numbers, not timings.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: under equal rates each discordant seed is a fair coin flip."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def load_report(path: Path) -> dict[str, Any]:
    try:
        report = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"error: {path}: not a readable eval report ({exc})") from None
    if not isinstance(report, dict) or not isinstance(report.get("successes_by_seed"), dict):
        raise SystemExit(f"error: {path}: no successes_by_seed; is this a `fodmp eval` report?")
    return report


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Paired statistics of report ``a`` against report ``b`` on the seeds both hold."""
    seeds = sorted(set(a["successes_by_seed"]) & set(b["successes_by_seed"]), key=int)
    if not seeds:
        raise ValueError("the two reports share no seed")
    pairs = [(bool(a["successes_by_seed"][s]), bool(b["successes_by_seed"][s])) for s in seeds]
    only_a = sum(x and not y for x, y in pairs)
    only_b = sum(y and not x for x, y in pairs)
    n = len(seeds)
    out: dict[str, Any] = {
        "seeds": n,
        "seed_range": f"{seeds[0]}..{seeds[-1]}",
        "success_a": sum(x for x, _ in pairs) / n,
        "success_b": sum(y for _, y in pairs) / n,
        "success_difference": (only_a - only_b) / n,
        "both": sum(x and y for x, y in pairs),
        "only_a": only_a,
        "only_b": only_b,
        "neither": sum(not x and not y for x, y in pairs),
        "mcnemar_exact_p": mcnemar_exact_p(only_a, only_b),
        "score_difference": None,
        "score_difference_ci95": None,
    }
    scores_a, scores_b = a.get("scores_by_seed"), b.get("scores_by_seed")
    has_scores = isinstance(scores_a, dict) and isinstance(scores_b, dict)
    if has_scores and all(s in scores_a and s in scores_b for s in seeds):
        diffs = [float(scores_a[s]) - float(scores_b[s]) for s in seeds]
        mean = sum(diffs) / n
        sd = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1)) if n > 1 else 0.0
        half = 1.96 * sd / math.sqrt(n)
        out["score_difference"] = mean
        out["score_difference_ci95"] = [mean - half, mean + half]
    return out


def describe(report: dict[str, Any], path: Path) -> str:
    override = report.get("sampler_steps_override")
    method = report.get("method", "?") if override is None else f"{report.get('method', '?')}@{override}"
    return f"{method} ({path})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("a", type=Path, help="eval report A (e.g. the student's)")
    parser.add_argument("b", type=Path, nargs="+", help="eval report(s) B to compare A with (e.g. teacher, DP)")
    parser.add_argument("--out", type=Path, help="write the comparisons here as JSON")
    args = parser.parse_args()
    a = load_report(args.a)
    rows = []
    for path in args.b:
        b = load_report(path)
        try:
            stats = compare(a, b)
        except ValueError as exc:
            raise SystemExit(f"error: {args.a} and {path}: {exc}") from None
        rows.append({"a": describe(a, args.a), "b": describe(b, path), **stats})
        score = ""
        if stats["score_difference"] is not None:
            lo, hi = stats["score_difference_ci95"]
            score = f", score {stats['score_difference']:+.3f} ({lo:+.3f} to {hi:+.3f})"
        print(
            f"{rows[-1]['a']} vs {rows[-1]['b']}: {stats['success_a']:.0%} vs {stats['success_b']:.0%} on "
            f"{stats['seeds']} seeds ({stats['only_a']} only A, {stats['only_b']} only B), "
            f"McNemar p = {stats['mcnemar_exact_p']:.3g}{score}"
        )
    if args.out is not None:
        args.out.write_text(json.dumps({"comparisons": rows}, indent=2) + "\n")
        print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
