"""``fodmp collect``: expert demonstrations into a zarr replay buffer (see :mod:`fodmp_cli.stages.collect`)."""

from __future__ import annotations

from typing import Annotated, Any

import typer

from fodmp_cli.commands.options import JsonFlag, OverlayFlag, QuietFlag, RecipeArg, SetFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.errors import UserError
from fodmp_cli.text import plural


def _summary_text(summary: dict[str, Any]) -> str:
    lines = []
    for store in summary["stores"]:
        rate = store["success_rate"]
        shown = f" ({rate:.1%})" if rate is not None else ""
        speed = store["episodes_per_minute"]
        lines.append(
            f"{store['path']}: {plural(store['episodes'], 'episode')}, {plural(store['steps'], 'step')} "
            f"({store['new_episodes']} new in {store['seconds']:.1f} s"
            + (f", {speed:.1f} episodes/min" if speed is not None and store["new_episodes"] else "")
            + f"); expert success {store['successful_episodes']}/{store['attempts']} attempts{shown}"
        )
    return "\n".join(lines)


def collect_command(
    recipe: RecipeArg,
    episodes: Annotated[
        int | None, typer.Option("--episodes", min=1, help="successful episodes to store (data.episodes)")
    ] = None,
    out: Annotated[
        str | None,
        typer.Option("--out", help="store path (data.path); {name} and {task} are filled in", show_default=False),
    ] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="collect processes (data.workers)")] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="recipe seed; episode seeds derive from it")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="complete an existing store of the same recipe")] = False,
    keep_failures: Annotated[
        bool, typer.Option("--keep-failures", help="also store failed episodes (data.keep_failures)")
    ] = False,
    overrides: SetFlag = None,
    overlays: OverlayFlag = None,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Run the env's scripted expert and store successful episodes in a zarr replay buffer."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.recipe import load_recipe
    from fodmp_cli.stages.collect import collect

    sets = list(overrides or [])
    # flags are recipe overrides applied last, so the stored and printed recipe says what ran
    if episodes is not None:
        sets.append(f"data.episodes={episodes}")
    if workers is not None:
        sets.append(f"data.workers={workers}")
    if seed is not None:
        sets.append(f"seed={seed}")
    if keep_failures:
        sets.append("data.keep_failures=true")
    if out is not None and not out.strip():
        raise UserError("--out: expected a path, got an empty string")
    loaded = load_recipe(recipe, sets, overlays or [])
    summary = collect(loaded, out=out, resume=resume, quiet=quiet)
    emit(summary, as_json, text=_summary_text(summary))


def register(app: typer.Typer) -> None:
    app.command("collect")(collect_command)
