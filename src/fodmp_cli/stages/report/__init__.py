"""``fodmp report``: eval reports and training logs into ``report.md``, a self-contained ``report.html`` and PNGs.

The parts: :mod:`.inputs` finds and reads the eval reports and ``metrics.jsonl`` files (and the run behind each),
:mod:`.tables` groups the reports into policies and computes the tables, :mod:`.figures` draws the PNGs (the only
module that imports matplotlib), :mod:`.document` renders the same blocks as markdown and HTML. docs/report.md
describes what the report shows and how the numbers are computed.
"""

from __future__ import annotations

import datetime
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fodmp_cli import __version__
from fodmp_cli.artifacts import atomic_write_bytes, check_output_path, writing
from fodmp_cli.errors import UserError
from fodmp_cli.progress import ProgressBar
from fodmp_cli.stages.report import figures
from fodmp_cli.stages.report.document import Block, Heading, Image, Paragraph, TableBlock, to_html, to_markdown
from fodmp_cli.stages.report.inputs import Inputs, TrainingLog, collect_inputs
from fodmp_cli.stages.report.tables import (
    METAWORLD_GROUPS,
    Policy,
    Table,
    episode_groups_table,
    methods_table,
    policies_of,
    seams_table,
    simulated_latency_table,
    sources_table,
    tasks_table,
)
from fodmp_cli.text import plural

TITLE = "fodmp report"
#: methods side by side in one motion figure at most (more would be unreadably narrow)
MAX_MOTION_COLUMNS = 6


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "figure"


def _table(table: Table) -> TableBlock:
    return TableBlock(table.headers, table.rows)


def _log_titles(logs: Sequence[TrainingLog]) -> list[str]:
    """A readable, distinct name per training log: the recipe and the run directory's name, or its path."""
    titles = []
    for log in logs:
        run = log.run
        if run is not None and run.recipe_name:
            extra = ", ".join(
                x for x in (run.method, None if run.seed is None else f"seed {run.seed}") if x is not None
            )
            titles.append(f"{run.recipe_name} {log.path.parent.name}" + (f" ({extra})" if extra else ""))
        else:
            titles.append(str(log.path.parent))
    counts: dict[str, int] = {}
    unique = []
    for title in titles:
        counts[title] = counts.get(title, 0) + 1
        unique.append(title if titles.count(title) == 1 else f"{title} #{counts[title]}")
    return unique


def _groups_note() -> str:
    by_level: dict[str, list[str]] = {}
    for task, level in METAWORLD_GROUPS.items():
        by_level.setdefault(level, []).append(task)
    return "; ".join(f"{level} = {', '.join(tasks)}" for level, tasks in by_level.items())


def build(inputs: Inputs, bar: ProgressBar) -> tuple[list[Block], dict[str, bytes], dict[str, Any]]:
    """The report's blocks, its PNGs by file name, and the numbers behind its tables."""
    policies, notes = policies_of(inputs.reports)
    notes = [*inputs.skipped, *notes]
    images: dict[str, bytes] = {}
    blocks: list[Block] = [
        Paragraph(
            f"From {plural(len(inputs.reports), 'eval report')} ({plural(len(policies), 'policy', 'policies')}: a "
            f"method on a task under one eval setting, over its training seeds) and "
            f"{plural(len(inputs.logs), 'training log')}; written by fodmp {__version__} "
            f"on {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}. docs/report.md explains every "
            "number."
        )
    ]
    data: dict[str, Any] = {}
    if policies:
        methods, tasks, seams = methods_table(policies), tasks_table(policies), seams_table(policies)
        data.update(methods=methods.data, tasks=tasks.data, seams=seams.data)
        blocks += [
            Heading("Methods"),
            Paragraph(
                "The paper's Table I layout: success per task group, the mean over the group's tasks of each task's "
                "mean over training seeds; +- is the standard deviation over training seeds of the group's mean "
                "(over the seeds every task of the group has; none with one seed). Plan latency: p50 at batch 1 in "
                f"the eval loop, averaged over the method's tasks. MetaWorld groups: {_groups_note()}."
            ),
            _table(methods),
            Heading("Success per task"),
            Paragraph(
                "Success: mean (+- std) over training seeds; 95% CI: Wilson interval over every episode of every "
                "seed (evaluation noise only). Score: the env's episode score; calls/plan: network calls per plan."
            ),
            _table(tasks),
            Heading("Success against plan latency"),
        ]
        bar.advance(0, status="success against latency")
        images["success-vs-latency.png"] = figures.success_against_latency(policies)
        blocks.append(Image("success-vs-latency.png", "success against plan latency p50, one point per policy"))
        simulated = simulated_latency_table(policies)
        if simulated is not None:
            data["simulated_latency"] = simulated.data
            blocks += [
                Heading("Simulated latency"),
                Paragraph(
                    "Policies evaluated with `fodmp eval --latency` (docs/latency.md): plans become available after "
                    "their simulated delay; late plans were entered at a later point, held ticks had no plan."
                ),
                _table(simulated),
            ]
        episode_groups = episode_groups_table(policies)
        if episode_groups is not None:
            data["success_by_group"] = episode_groups.data
            blocks += [Heading("Success per episode group"), _table(episode_groups)]
        blocks += _motion(policies, images, notes, bar)
    blocks += _training(inputs.logs, images, bar)
    if policies:
        sources = sources_table(policies)
        blocks += [Heading("Sources"), _table(sources)]
    if notes:
        blocks += [Heading("Notes"), Paragraph("\n".join(f"- {note}" for note in notes))]
    data["notes"] = notes
    return blocks, images, data


def _motion(policies: Sequence[Policy], images: dict[str, bytes], notes: list[str], bar: ProgressBar) -> list[Block]:
    blocks: list[Block] = [
        Heading("Motion analysis"),
        Heading("Seam metrics", 3),
        Paragraph(
            "Seam metrics, averaged over each policy's episodes and training seeds: the commanded velocity's change "
            "from one control step to the next (v-jump, trajectory units per second) and the commanded acceleration "
            "(per second squared) where a new plan took over (seam) against every other step (elsewhere), and the "
            "mean squared jerk. A plan that starts at the robot's current position and velocity (ProDMP) joins "
            "without a jump; a chunk need not. Reports from before the jumps were recorded show n/a there (the "
            "ratio then compares accelerations, which scale alike)."
        ),
        _table(seams_table(policies)),
    ]
    tasks = list(dict.fromkeys(p.task for p in policies))
    for task in tasks:
        mine = [p for p in policies if p.task == task]
        traced = [(p, found[1]) for p in mine if (found := p.trace()) is not None]
        missing = [p.label for p in mine if p.trace() is None]
        if missing:
            notes.append(
                f"{task}: no recorded episode (trace) in the eval reports of {', '.join(missing)}: reports from "
                "before fodmp eval recorded one; re-run fodmp eval to get the profile"
            )
        if not traced:
            continue
        if len(traced) > MAX_MOTION_COLUMNS:
            notes.append(f"{task}: motion profiles of the first {MAX_MOTION_COLUMNS} of {len(traced)} policies")
            traced = traced[:MAX_MOTION_COLUMNS]
        bar.advance(0, status=f"motion {task}")
        name = f"motion-{_slug(task)}.png"
        images[name] = figures.motion_profiles(task, traced)
        blocks += [
            Heading(f"Profiles: {task}", 3),
            Image(name, f"{task}: commanded position and velocity of the first eval episode per method"),
        ]
    return blocks


def _training(logs: Sequence[TrainingLog], images: dict[str, bytes], bar: ProgressBar) -> list[Block]:
    blocks: list[Block] = [Heading("Training curves")]
    if not logs:
        return [*blocks, Paragraph("No training log (metrics.jsonl) among the inputs: give run directories.")]
    for log, title in zip(logs, _log_titles(logs), strict=True):
        bar.advance(0, status=f"curves {title}")
        png = figures.training_curves(log, title)
        if png is None:
            blocks.append(Paragraph(f"{log.path}: no loss logged yet."))
            continue
        name = f"training-{_slug(title)}.png"
        images[name] = png
        blocks.append(Image(name, f"{title}: loss, validation loss and learning rate ({log.path})"))
    return blocks


def write_report(paths: Sequence[Path], out: Path, quiet: bool = False) -> dict[str, Any]:
    """Read ``paths`` (eval reports, run directories, directories of runs), write ``out/report.md``,
    ``out/report.html`` and the PNGs; returns what was written and the numbers behind the tables."""
    if not paths:
        raise UserError("fodmp report: give at least one eval report or run directory")
    check_output_path(out, "--out/-o", "directory")
    inputs = collect_inputs(paths)
    with ProgressBar("report", total=None, quiet=quiet, unit="files") as bar:
        blocks, images, data = build(inputs, bar)
        markdown = to_markdown(TITLE, blocks)
        page = to_html(TITLE, blocks, images)
        files = []
        for name, content in [*images.items(), ("report.md", markdown.encode()), ("report.html", page.encode())]:
            path = out / name
            with writing(path, "the report"):
                atomic_write_bytes(path, content)
            files.append(str(path))
            bar.advance(1, status=f"wrote {name}")
    return {
        "out": str(out),
        "report_md": str(out / "report.md"),
        "report_html": str(out / "report.html"),
        "figures": [str(out / name) for name in images],
        "files": files,
        "eval_reports": len(inputs.reports),
        "training_logs": len(inputs.logs),
        **data,
    }
