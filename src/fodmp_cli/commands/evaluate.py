"""``fodmp eval``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fodmp_cli.commands.options import JsonFlag, QuietFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.text import plural


def eval_command(
    target: Annotated[Path, typer.Argument(help="run directory or policy/model .safetensors file", show_default=False)],
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, help="default: the recipe's eval.episodes")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="first episode seed; default: eval.seed")] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="rollout processes")] = None,
    max_steps: Annotated[int | None, typer.Option("--max-steps", min=1, help="episode length cap")] = None,
    sampler_steps: Annotated[
        int | None,
        typer.Option(
            "--sampler-steps",
            min=1,
            help="sample with this many steps instead of the policy's own (teacher: ODE levels; student: 1-3 "
            "consistency steps); the report defaults to RUN_DIR/eval-steps{N}.json",
        ),
    ] = None,
    act_steps: Annotated[
        int | None,
        typer.Option(
            "--act-steps",
            min=1,
            help="execute this many steps of each plan before replanning, instead of the horizon.act the "
            "policy was trained under (1 to the plan's length); the report defaults to RUN_DIR/eval-act{A}.json",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="write the report here (default RUN_DIR/eval.json, or an override's name above)"),
    ] = None,
    record_inputs: Annotated[
        Path | None,
        typer.Option(
            "--record-inputs",
            help="also write every plan's inputs (observation history, y0, dy0) to this safetensors file, for "
            "distill.endpoint_observations; use seeds apart from the ones you evaluate on",
        ),
    ] = None,
    latency: Annotated[
        str | None,
        typer.Option(
            "--latency",
            metavar="MODEL",
            help="simulated inference latency: 0 (lockstep, the default unless the recipe's eval.latency says "
            "otherwise), measured (each plan's own compute time), measured*K (K times the median plan time) or a fixed "
            "time such as 120ms; the report defaults to RUN_DIR/eval-lat{...}.json (docs/latency.md)",
        ),
    ] = None,
    lead_ticks: Annotated[
        str | None,
        typer.Option(
            "--lead-ticks",
            metavar="N|auto",
            help="request each plan N ticks before it is to take over; auto (default): enough for a plan of the "
            "expected latency to be ready when the plan in force has run its act steps",
        ),
    ] = None,
    lead_state: Annotated[
        str | None,
        typer.Option(
            "--lead-state",
            metavar="current|predicted",
            help="what a plan requested ahead is made from: current (default: the state at the request, the plan "
            "indexed by the time since it) or predicted (the commanded state predicted for its takeover)",
        ),
    ] = None,
    rtc: Annotated[
        bool,
        typer.Option(
            "--rtc",
            help="real-time chunking (a teacher, e.g. Diffusion Policy): the steps that execute while a chunk is "
            "computed are frozen and the chunk inpainted toward the one in force; needs a --latency other than 0",
        ),
    ] = False,
    video: Annotated[
        int,
        typer.Option(
            "--video",
            min=0,
            metavar="N",
            help="record the first N episodes as GIFs (RUN_DIR/videos/<report>-seed<S>.gif) at the env's frame rate",
        ),
    ] = 0,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Closed-loop rollouts on seeds disjoint from training: success, score, latency, smoothness."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.runtime.policy_file import read_policy_metadata, resolve_policy_path
    from fodmp_cli.stages.evaluate import evaluate

    defaults = read_policy_metadata(resolve_policy_path(target)).get("eval_defaults", {})
    report = evaluate(
        target,
        episodes=episodes or int(defaults.get("episodes", 50)),
        seed=seed if seed is not None else int(defaults.get("seed", 1_000_000)),
        workers=workers or int(defaults.get("workers", 1)),
        max_steps=max_steps or defaults.get("max_steps"),
        out=out,
        quiet=quiet,
        sampler_steps=sampler_steps,
        record_inputs=record_inputs,
        act_steps=act_steps,
        latency=latency if latency is not None else str(defaults.get("latency", "0")),
        lead=lead_ticks if lead_ticks is not None else defaults.get("lead_ticks", "auto"),
        lead_state=lead_state if lead_state is not None else defaults.get("lead_state", "current"),
        rtc=rtc,
        video=video,
    )
    lat, simulated = report["latency_ms"], report["simulated_latency"]
    in_time = (
        ""
        if simulated["model"] == "0"
        else f"; simulated latency {simulated['model']}{' with real-time chunking' if simulated['rtc'] else ''}, "
        f"{simulated['late_plans']} of {plural(simulated['plans'], 'plan')} late, "
        f"{plural(simulated['held_ticks'], 'held tick')}"
    )
    text = (
        f"{report['method']} on {report['env']}: success {report['success_rate']:.1%} "
        f"(95% CI {report['success_ci95'][0]:.1%}-{report['success_ci95'][1]:.1%}) "
        f"over {plural(report['episodes'], 'episode')}, "
        f"mean score {report['mean_score']:.3f}, plan latency p50 {lat['p50']:.2f} ms / p99 {lat['p99']:.2f} ms "
        f"({plural(report['network_calls_per_plan'], 'network call')}, {lat['planner']} planner, "
        f"{plural(report['act_steps'], 'step')} of each plan executed{in_time})"
    )
    emit(report, as_json, text)


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
