"""``fodmp robot RECIPE --zenoh``: a simulated robot in real time against ``fodmp serve`` (see
:mod:`fodmp_cli.serve.robot`)."""

from __future__ import annotations

import signal
from typing import Annotated, Any

import typer

from fodmp_cli.commands.options import JsonFlag, OverlayFlag, QuietFlag, RecipeArg, SetFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.commands.serve import (
    ConnectFlag,
    KeyFlag,
    ModeFlag,
    TlsCertFlag,
    TlsKeyFlag,
    TlsMutualFlag,
    TlsRootCaFlag,
    ZenohConfigFlag,
    ZenohFlag,
    require_zenoh,
)
from fodmp_cli.text import plural


def _text(report: dict[str, Any]) -> str:
    lat = report["latency_ms"]
    ticks, plans = report["ticks"], report["plans"]

    def ms(block: dict[str, Any], key: str) -> str:
        return "n/a" if block[key] is None else f"{block[key]:.2f} ms"

    return "\n".join(
        [
            f"robot ({report['mode']}, realtime factor {report['realtime_factor']:g}) on {report['env']} against "
            f"{report['method']} {report['kind']}: success {report['success_rate']:.1%} "
            f"(95% CI {report['success_ci95'][0]:.1%}-{report['success_ci95'][1]:.1%}) "
            f"over {plural(report['episodes'], 'episode')}, "
            f"{plural(report['act_steps'], 'step')} of each plan executed",
            f"  request-to-reply p50 {ms(lat['request_to_reply'], 'p50')} p99 {ms(lat['request_to_reply'], 'p99')}, "
            f"server compute p50 {ms(lat['server_compute'], 'p50')}, plan age at use p50 "
            f"{ms(lat['plan_age_at_use'], 'p50')} p99 {ms(lat['plan_age_at_use'], 'p99')}",
            f"  ticks {ticks['total']}: missed {ticks['missed']}, held {ticks['held']}; plans requested "
            f"{plans['requested']}, used {plans['used']}, discarded {sum(plans['discarded'].values())}, refused "
            f"{sum(plans['refused'].values())}, unanswered {plans['no_reply']}; "
            f"server outages {report['server_outages']}",
        ]
    )


def _interrupt(signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def robot_command(
    recipe: RecipeArg,
    zenoh_flag: ZenohFlag = False,
    connect: ConnectFlag = None,
    key: KeyFlag = None,
    mode: ModeFlag = None,
    zenoh_config: ZenohConfigFlag = None,
    tls_root_ca: TlsRootCaFlag = None,
    tls_cert: TlsCertFlag = None,
    tls_key: TlsKeyFlag = None,
    tls_mutual: TlsMutualFlag = False,
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, help="default: the recipe's eval.episodes")
    ] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="first episode seed; default: eval.seed")] = None,
    max_steps: Annotated[int | None, typer.Option("--max-steps", min=1, help="episode length cap")] = None,
    realtime_factor: Annotated[
        float, typer.Option("--realtime-factor", min=0.01, help="sim seconds per wall second (a tick every dt/F s)")
    ] = 1.0,
    lockstep: Annotated[
        bool, typer.Option("--lockstep", help="wait for every plan before stepping (not real time; like fodmp eval)")
    ] = False,
    lead_ticks: Annotated[
        str,
        typer.Option(
            "--lead-ticks",
            metavar="N|auto",
            help="request each plan N ticks before it is to take over; auto (default): enough for a reply of the "
            "measured round trip to be there when the plan in force has run its act steps, the rule of fodmp eval "
            "--latency",
        ),
    ] = "auto",
    lead_state: Annotated[
        str,
        typer.Option(
            "--lead-state",
            metavar="current|predicted",
            help="what a plan requested ahead is made from: current (default: the state when sent, the plan indexed "
            "by the time since) or predicted (the commanded state predicted for its takeover), as in fodmp eval",
        ),
    ] = "current",
    act_steps: Annotated[
        int | None,
        typer.Option(
            "--act-steps",
            min=1,
            help="execute this many steps of each plan before the next takes over; default: the recipe's "
            "horizon.act, whatever act the served policy was trained under",
        ),
    ] = None,
    request_timeout: Annotated[
        float | None, typer.Option("--request-timeout", min=0.001, help="seconds; default: one plan horizon")
    ] = None,
    start_timeout: Annotated[
        float, typer.Option("--start-timeout", min=0.1, help="seconds to wait for the server at start")
    ] = 10.0,
    overrides: SetFlag = None,
    overlays: OverlayFlag = None,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Step the recipe's env in real time, planning remotely: success rate plus latency, plan age, missed ticks.

    Endpoint, key and TLS default to the recipe's serve section (connect, else its listen endpoints).
    """
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli import registry
    from fodmp_cli.latency import parse_lead_state, parse_lead_ticks
    from fodmp_cli.recipe import load_recipe
    from fodmp_cli.runtime.policy import resolve_act_steps
    from fodmp_cli.serve.robot import Robot, RobotSettings
    from fodmp_cli.serve.zenoh_config import ZenohSettings, build_config, tls_from_flags

    require_zenoh(zenoh_flag)
    loaded = load_recipe(recipe, overrides or [], overlays or [])
    if act_steps is not None:  # the served policy's horizon decides in the end; the recipe's catches typos now
        resolve_act_steps(loaded.horizon.model_dump(), act_steps)
    serve = loaded.serve
    tls = tls_from_flags(tls_root_ca, tls_cert, tls_key, tls_mutual, serve.tls)
    endpoints = tuple(connect or ()) or (() if zenoh_config is not None else tuple(serve.connect or serve.listen))
    zenoh_settings = ZenohSettings(mode, (), endpoints, tls, zenoh_config)
    build_config(zenoh_settings, "client")  # flag problems surface before the env is built
    plugin_cls = registry.load_env(loaded.env.name)
    plugin = plugin_cls(loaded.env_config)
    settings = RobotSettings(
        key=key or serve.key,
        episodes=episodes or loaded.eval.episodes,
        seed=seed if seed is not None else loaded.eval.seed,
        max_steps=max_steps or loaded.eval.max_steps,
        realtime_factor=realtime_factor,
        lockstep=lockstep,
        lead_ticks=parse_lead_ticks(lead_ticks),
        lead_state=parse_lead_state(lead_state),
        act_steps=act_steps,
        recipe_act_steps=loaded.horizon.act,
        request_timeout_s=request_timeout,
        start_timeout_s=start_timeout,
        quiet=quiet,
    )
    robot = Robot(plugin, loaded.env.name, loaded.env_config.model_dump(mode="json"), zenoh_settings, settings)
    # SIGTERM ends the run like Ctrl-C: the robot's finally blocks close the env and the zenoh session.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        report = robot.run()
    finally:
        signal.signal(signal.SIGTERM, previous)
    emit(report, as_json, None if as_json else _text(report))


def register(app: typer.Typer) -> None:
    app.command("robot")(robot_command)
