"""Collect `fodmp eval` reports (eval.json files) into one JSON document and a markdown table.

python benchmarks/table.py runs/metaworld-push/{dp,manicm,teacher,student}/eval.json --out table.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fodmp_cli.reports import report_method


def row(path: Path) -> dict:
    r = json.loads(path.read_text())
    return {
        "report": str(path),
        "method": report_method(r, path),  # e.g. "mpd@1": the teacher's one-step denoiser is a row of its own
        "env": r["env"],
        "task": r["env_config"].get("task") or r["env_config"].get("obs_mode"),
        "episodes": r["episodes"],
        "success_rate": r["success_rate"],
        "success_ci95": r["success_ci95"],
        "mean_score": r["mean_score"],
        "network_calls_per_plan": r["network_calls_per_plan"],
        # Steps of each plan executed before a replan, whatever the policy was trained under; reports from before
        # it was recorded executed their policy file's horizon.act, which they do not name.
        "act_steps": r.get("act_steps"),
        "latency_p50_ms": r["latency_ms"]["p50"],
        "latency_p99_ms": r["latency_ms"]["p99"],
        "mean_squared_jerk": r["smoothness"]["mean_squared_jerk"],
        "seeds": f"{r['seeds'][0]}..{r['seeds'][-1]}",
        "model_sha256": r["model_sha256"][:12],
    }


def markdown(rows: list[dict], latency: bool = True) -> str:
    """One row per report; ``latency=False`` leaves out eval's in-situ plan latencies (meaningless when the
    evaluations shared a loaded machine: measure those with benchmarks/latency.py instead)."""
    lat_head, lat_rule = ("p50 ms | p99 ms | ", "---|---|") if latency else ("", "")
    out = [
        f"| env | task | method | success (95% CI) | score | calls/plan | act | {lat_head}mean sq. jerk | seeds |",
        f"|---|---|---|---|---|---|---|{lat_rule}---|---|",
    ]
    for r in rows:
        lo, hi = r["success_ci95"]
        lat = f"{r['latency_p50_ms']:.2f} | {r['latency_p99_ms']:.2f} | " if latency else ""
        act = "" if r.get("act_steps") is None else r["act_steps"]
        out.append(
            f"| {r['env']} | {r['task']} | {r['method']} | {r['success_rate']:.0%} ({lo:.0%}-{hi:.0%}) | "
            f"{r['mean_score']:.3f} | {r['network_calls_per_plan']} | {act} | {lat}{r['mean_squared_jerk']:.3g} | "
            f"{r['seeds']} |"
        )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("reports", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/table.json"))
    parser.add_argument("--no-latency", action="store_true", help="leave out eval's in-situ latency columns")
    args = parser.parse_args()
    rows = [row(p) for p in args.reports]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rows": rows}, indent=2))
    print(json.dumps({"rows": rows}, indent=2))
    print(markdown(rows, latency=not args.no_latency))


if __name__ == "__main__":
    main()
