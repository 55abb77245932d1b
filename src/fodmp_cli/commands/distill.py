"""``fodmp distill``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fodmp_cli.commands.options import DeviceFlag, JsonFlag, OverlayFlag, QuietFlag, RecipeArg, ResumeFlag, SetFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.text import plural


def distill_command(
    recipe: RecipeArg,
    teacher: Annotated[
        Path | None, typer.Option("--teacher", help="teacher run directory; default: teacher.run_dir")
    ] = None,
    data: Annotated[Path | None, typer.Option("--data", help="dataset (zarr); default: the recipe's data.path")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="student run directory; default: distill.run_dir")] = None,
    steps: Annotated[
        int | None, typer.Option("--steps", min=1, help="optimizer steps (overrides distill.steps)")
    ] = None,
    resume: ResumeFlag = False,
    device: DeviceFlag = "auto",
    overrides: SetFlag = None,
    overlays: OverlayFlag = None,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Consistency-distill the teacher into a one-step student (FODMP; ManiCM-style with the chunk decoder)."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.recipe import load_recipe
    from fodmp_cli.stages.distill import distill
    from fodmp_cli.stages.student_inputs import prepare_student_inputs

    loaded = load_recipe(recipe, overrides or [], overlays or [])
    if data is None:  # the starting point trains on the recipe's data: with --data, it must exist already
        prepare_student_inputs(loaded, teacher or loaded.path(loaded.teacher.run_dir), device, quiet)
    summary = distill(
        loaded, teacher_dir=teacher, data_path=data, out=out, steps=steps, resume=resume, device=device, quiet=quiet
    )
    if summary:
        text = (
            f"{summary['method']} student ({summary['variant']}) distilled: {plural(summary['steps'], 'step')}, "
            f"final loss {summary['final_loss']:.4g} -> {summary['policy']}"
        )
        emit(summary, as_json, None if as_json else text)


def register(app: typer.Typer) -> None:
    app.command("distill")(distill_command)
