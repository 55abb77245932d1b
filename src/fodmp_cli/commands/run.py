"""``fodmp run``."""

from __future__ import annotations

import typer

from fodmp_cli.commands.options import DeviceFlag, JsonFlag, OverlayFlag, QuietFlag, RecipeArg, SetFlag
from fodmp_cli.commands.output import emit


def run_command(
    recipe: RecipeArg,
    device: DeviceFlag = "auto",
    overrides: SetFlag = None,
    overlays: OverlayFlag = None,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Chain collect, train-teacher, distill and eval; stages whose inputs did not change are skipped."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.recipe import load_recipe
    from fodmp_cli.stages.run import run_pipeline

    report = run_pipeline(load_recipe(recipe, overrides or [], overlays or []), device=device, quiet=quiet)
    lines = [f"fodmp run {report['recipe']}:"]
    for stage, info in report["stages"].items():
        lines.append(f"  {stage:<14} {info['status']}")
    for label, ev in report["eval"].items():
        lat, (low, high) = ev["latency_ms"], ev["success_ci95"]
        calls = ev["network_calls_per_plan"]
        lines.append(
            f"  {label:<8} {ev['method']:<8} success {ev['success_rate']:.1%} (95% CI {low:.0%}-{high:.0%}) over "
            f"{ev['episodes']} episode{'s' if ev['episodes'] != 1 else ''}, score {ev['mean_score']:.3f}, plan p50 "
            f"{lat['p50']:.2f} ms p99 {lat['p99']:.2f} ms ({calls} network call{'s' if calls != 1 else ''}, "
            f"{lat.get('planner', 'general')} planner, {ev['act_steps']} steps of each plan executed)"
        )
    timing, reused = "p50", report["eval_reused"]
    if reused:
        which = (
            "both evals reused from earlier runs"
            if len(reused) == 2
            else f"the {reused[0]}'s eval reused from an earlier run"
        )
        timing += (
            f"; {which}, so the two timings may come from different times and loads:"
            " `fodmp eval` both back to back to compare them"
        )
    lines.append(f"  student plans {report['speedup_p50']:.1f}x faster than the teacher ({timing})")
    if report.get("report"):
        lines.append(f"  report: {report['report']}")
    emit(report, as_json, "\n".join(lines))


def register(app: typer.Typer) -> None:
    app.command("run")(run_command)
