"""``fodmp report``: tables and figures from eval reports and training logs (see :mod:`fodmp_cli.stages.report`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fodmp_cli.commands.options import JsonFlag, QuietFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.errors import UserError
from fodmp_cli.text import plural


def report_command(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            metavar="RUN_OR_EVAL...",
            help="eval reports (eval*.json), run directories (their eval*.json and metrics.jsonl) or directories "
            "holding runs (e.g. runs/ or runs/metaworld-push), searched below",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="directory to write report.md, report.html and the PNGs to", show_default=False
        ),
    ] = None,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Methods table (the paper's Table I), per-task success, success against latency, training curves and motion
    analysis (plan seams) as report.md, a self-contained report.html and PNGs."""
    # Imported when the command runs: the report draws with matplotlib, which no other command needs.
    from fodmp_cli.stages.report import write_report

    if out is None:
        raise UserError("--out/-o: required, the directory to write the report to (e.g. -o report)")
    summary = write_report(inputs, out, quiet=quiet)
    text = (
        f"wrote {summary['report_md']} and {summary['report_html']} with {plural(len(summary['figures']), 'figure')} "
        f"from {plural(summary['eval_reports'], 'eval report')} and {plural(summary['training_logs'], 'training log')}"
    )
    emit(summary, as_json, text)


def register(app: typer.Typer) -> None:
    app.command("report")(report_command)
