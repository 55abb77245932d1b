"""``fodmp train-teacher``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fodmp_cli.commands.options import DeviceFlag, JsonFlag, OverlayFlag, QuietFlag, RecipeArg, ResumeFlag, SetFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.text import plural


def train_teacher_command(
    recipe: RecipeArg,
    data: Annotated[Path | None, typer.Option("--data", help="dataset (zarr); default: the recipe's data.path")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="run directory; default: teacher.run_dir")] = None,
    steps: Annotated[
        int | None, typer.Option("--steps", min=1, help="optimizer steps (overrides teacher.steps)")
    ] = None,
    resume: ResumeFlag = False,
    device: DeviceFlag = "auto",
    overrides: SetFlag = None,
    overlays: OverlayFlag = None,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Train the multi-step diffusion teacher: MPD with a ProDMP/B-spline decoder, DP with the chunk decoder."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.recipe import load_recipe
    from fodmp_cli.stages.teacher import train_teacher

    loaded = load_recipe(recipe, overrides or [], overlays or [])
    summary = train_teacher(loaded, data_path=data, out=out, steps=steps, resume=resume, device=device, quiet=quiet)
    if summary:
        emit(summary, as_json, None if as_json else _text(summary))


def _text(summary: dict) -> str:
    return (
        f"{summary['method']} teacher trained: {plural(summary['steps'], 'step')}, "
        f"final loss {summary['final_loss']:.4g}, {summary['samples_per_second']:.0f} samples/s -> {summary['policy']}"
    )


def register(app: typer.Typer) -> None:
    app.command("train-teacher")(train_teacher_command)
