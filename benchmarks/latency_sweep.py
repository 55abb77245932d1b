"""Success against simulated inference latency, for several policies on the same seeds (docs/latency.md).

For every policy: the evaluation at its own measured latency, at the paper's per-method latency (Table I: DP 120 ms,
ManiCM 16 ms, MPD 169 ms, FODMP 17 ms, standing for its GPU and vision encoders), and at every latency of a sweep.
``--rtc`` adds a teacher executed with real-time chunking as a method of its own (``dp+rtc``). Writes JSON, a
markdown table beside it and, where matplotlib is installed, the success-versus-latency curves as a PNG.

    python benchmarks/latency_sweep.py runs/catch/teacher runs/catch/student runs/catch/dp runs/catch/manicm \\
        --rtc runs/catch/dp --episodes 60 --out benchmarks/results/latency-sweep-catch.json

Each evaluation's report is written into its run directory (``eval-lat{...}.json``) and reused when it is there for
the same policy file, seeds and settings, so an interrupted sweep resumes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from fodmp_cli.artifacts import atomic_write_json, file_sha256
from fodmp_cli.errors import UserError
from fodmp_cli.latency import LatencyModel, lead_file_suffix, parse_lead_state, parse_lead_ticks
from fodmp_cli.runtime.policy_file import read_policy_metadata, resolve_policy_path
from fodmp_cli.stages.evaluate import Execution, evaluate

#: the paper's per-step inference times (Table I, ms), by method
PAPER_MS = {"dp": 120.0, "manicm": 16.0, "mpd": 169.0, "fodmp": 17.0}
SWEEP = ["0", "20ms", "40ms", "80ms", "120ms", "170ms"]


def _cached(
    path: Path, policy: Path, seeds: list[int], model: str, rtc: bool, lead: int | str, lead_state: str
) -> dict[str, Any] | None:
    try:
        report = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    simulated = report.get("simulated_latency", {})
    # The same lead rule as eval's report names tell rules apart (none applies in lockstep); reports from before
    # the lead state was recorded were made under "predicted".
    rule = lead_file_suffix(simulated.get("lead_setting", "auto"), simulated.get("lead_state", "predicted"), rtc)
    same = (
        report.get("model_sha256") == file_sha256(policy)
        and report.get("seeds") == seeds
        and simulated.get("rtc") == rtc
        and (model == "0" or rule == lead_file_suffix(lead, lead_state, rtc))
        and (model == "measured" or simulated.get("model") == model)
    )
    return report if same else None


def one(run: Path, latency: str, rtc: bool, args: argparse.Namespace) -> dict[str, Any]:
    """One evaluation (reused when its report is current), as a row."""
    policy = resolve_policy_path(run)
    seeds = [args.seed + i for i in range(args.episodes)]
    model = LatencyModel.parse(latency)
    name = Execution(model, args.lead, rtc, args.lead_state).report_name(None, None)  # eval's own default name
    path = (run if run.is_dir() else run.parent) / name
    cached = model.kind != "scaled"
    report = _cached(path, policy, seeds, model.describe(), rtc, args.lead, args.lead_state) if cached else None
    if report is None:
        report = evaluate(
            run,
            episodes=args.episodes,
            seed=args.seed,
            workers=args.workers,
            out=path,
            quiet=args.quiet,
            latency=latency,
            lead=args.lead,
            lead_state=args.lead_state,
            rtc=rtc,
        )
    simulated = report["simulated_latency"]
    method = report["method"] + ("+rtc" if rtc else "")
    row = {
        "method": method,
        "policy": str(policy),
        "latency": simulated["model"],
        "latency_ms": simulated["applied_delay_ms"]["p50"] or 0.0,
        "lead_ticks": simulated["lead_ticks"],
        "success_rate": report["success_rate"],
        "success_ci95": report["success_ci95"],
        "success_by_group": report.get("success_by_group"),
        "held_ticks": simulated["held_ticks"],
        "late_plans": simulated["late_plans"],
        "plans": simulated["plans"],
        "plan_ms_p50": report["latency_ms"]["p50"],
        "seam_velocity_jump": report["smoothness"].get("seam_velocity_jump"),
        "nonseam_velocity_jump": report["smoothness"].get("nonseam_velocity_jump"),
        "mean_squared_jerk": report["smoothness"]["mean_squared_jerk"],
        "report": str(path),
    }
    print(json.dumps(row), file=sys.stderr, flush=True)
    return row


def markdown(rows: list[dict[str, Any]]) -> str:
    groups = sorted({g for r in rows for g in (r["success_by_group"] or {})})
    head = ["method", "setting", "latency", "success (95% CI)", *groups, "held ticks", "late plans", "seam dv / other"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        by_group = r["success_by_group"] or {}
        jumps = f"{r['seam_velocity_jump']:.3g} / {r['nonseam_velocity_jump']:.3g}" if r["seam_velocity_jump"] else ""
        cells = [
            r["method"],
            r["setting"],
            r["latency"],
            f"{r['success_rate']:.1%} ({r['success_ci95'][0]:.0%}-{r['success_ci95'][1]:.0%})",
            *(f"{by_group[g]['success_rate']:.0%}" if g in by_group else "" for g in groups),
            str(r["held_ticks"]),
            f"{r['late_plans']}/{r['plans']}",
            jumps,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list[dict[str, Any]], out: Path) -> Path | None:
    """Success against latency, one curve per method, each method's paper latency marked; None without
    matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # an optional dependency: the JSON and the table carry the same figures
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for method in dict.fromkeys(r["method"] for r in rows):
        sweep = sorted(
            (r for r in rows if r["method"] == method and r["setting"] == "sweep"), key=lambda r: r["latency_ms"]
        )
        if not sweep:
            continue
        line = ax.plot([r["latency_ms"] for r in sweep], [100 * r["success_rate"] for r in sweep], "o-", label=method)
        for r in rows:
            if r["method"] == method and r["setting"] == "paper":
                ax.plot([r["latency_ms"]], [100 * r["success_rate"]], "*", ms=14, color=line[0].get_color())
    ax.set_xlabel("simulated inference latency (ms)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(title="stars: the paper's latency", fontsize=8)
    fig.tight_layout()
    path = out.with_suffix(".png")
    fig.savefig(path)
    plt.close(fig)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", type=Path, help="run directories or policy files")
    parser.add_argument(
        "--rtc", nargs="*", type=Path, default=[], help="teachers to evaluate with real-time chunking too"
    )
    parser.add_argument("--latencies", nargs="+", default=SWEEP, help=f"the sweep (default: {' '.join(SWEEP)})")
    parser.add_argument("--no-paper", action="store_true", help="skip each method's latency from the paper's Table I")
    parser.add_argument("--no-measured", action="store_true", help="skip each policy's own measured latency")
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--seed", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/latency-sweep.json"))
    parser.add_argument(
        "--rtc-latencies",
        nargs="+",
        help="the sweep for the --rtc runs (default: --latencies); guided inpainting makes each plan several times "
        "dearer, and fixed latencies that round to the same tick count give identical results",
    )
    parser.add_argument(
        "--lead-ticks",
        default="auto",
        help="how many ticks before its takeover each plan is requested (fodmp eval --lead-ticks; default auto)",
    )
    parser.add_argument(
        "--lead-state",
        default="current",
        help="what a plan requested ahead is made from: current or predicted (fodmp eval --lead-state)",
    )
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    try:
        args.lead = parse_lead_ticks(args.lead_ticks)  # "auto" or a tick count, as eval takes it
        args.lead_state = parse_lead_state(args.lead_state)
        for latency in [*args.latencies, *(args.rtc_latencies or [])]:
            LatencyModel.parse(latency)  # refused before any rollout
        subjects = [(run, False) for run in args.policies] + [(run, True) for run in args.rtc]
        methods = {run: read_policy_metadata(resolve_policy_path(run))["method"] for run, _ in subjects}
    except UserError as exc:
        parser.error(str(exc))
    started, rows = time.time(), []
    for run, rtc in subjects:
        settings = [] if args.no_measured or rtc else [("measured", "measured")]
        if not args.no_paper and methods[run] in PAPER_MS:
            settings.append(("paper", f"{PAPER_MS[methods[run]]:g}ms"))
        settings += [
            ("sweep", latency)
            for latency in (args.rtc_latencies or args.latencies if rtc else args.latencies)
            if not (rtc and LatencyModel.parse(latency).kind == "lockstep")
        ]
        for setting, latency in settings:
            rows.append({**one(run, latency, rtc, args), "setting": setting})
    result = {
        "rows": rows,
        "episodes": args.episodes,
        "seed": args.seed,
        "lead_ticks": args.lead,
        "lead_state": args.lead_state,
        "seconds": time.time() - started,
    }
    atomic_write_json(args.out, result)
    args.out.with_suffix(".md").write_text(markdown(rows) + "\n")
    figure = plot(rows, args.out)
    print(json.dumps(result, indent=2))
    print(markdown(rows) + (f"\n\ncurves: {figure}" if figure else ""), file=sys.stderr)


if __name__ == "__main__":
    main()
