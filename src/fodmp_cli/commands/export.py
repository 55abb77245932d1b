"""``fodmp export safetensors`` and ``fodmp inspect`` (see :mod:`fodmp_cli.stages.export`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fodmp_cli.commands.options import JsonFlag, TrustFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.errors import UserError

export_app = typer.Typer(
    name="export", help="Export a trained policy as one self-contained file.", no_args_is_help=True
)


@export_app.command("safetensors")
def export_safetensors_command(
    target: Annotated[Path, typer.Argument(help="run directory (or its policy.safetensors)", show_default=False)],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="model file to write, e.g. model.safetensors", show_default=False)
    ] = None,
    trust_unverified: TrustFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Weights, normalizer statistics and every bit of metadata in one file, with digests of its tensors and
    metadata."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.stages.export import export_safetensors

    if out is None:
        raise UserError("--out/-o: required, the model file to write (e.g. -o model.safetensors)")
    result = export_safetensors(target, out, trust_unverified)
    text = (
        f"exported {result['method']} {result['kind']} {result['source']} -> {result['out']} "
        f"({result['bytes']} bytes, {result['tensors']} tensors, tensors sha256 {result['tensors_sha256'][:16]}...)"
    )
    emit(result, as_json, text)


def inspect_command(
    model: Annotated[Path, typer.Argument(help="model/policy .safetensors file or run directory", show_default=False)],
    trust_unverified: TrustFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Print a model file's metadata after the checks every load applies (format, digests, metadata, tensors)."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.stages.export import inspect_model, inspect_text

    report = inspect_model(model, trust_unverified)
    emit(report, as_json, None if as_json else inspect_text(report))


def register(app: typer.Typer) -> None:
    app.add_typer(export_app, name="export")
    app.command("inspect")(inspect_command)
