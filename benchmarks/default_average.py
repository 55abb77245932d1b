"""The task averages of one distillation default whose tasks were measured by several runs of
``benchmarks/distill_default.py``: each task's pairings are taken from the file that measured it, then averaged
over tasks per seed set, against MPD and against each baseline on the tasks that have one.

    python benchmarks/default_average.py benchmarks/results/default-d3.json:metaworld-reach,metaworld-dial-turn \\
        benchmarks/results/default-d4.json:pusht --out benchmarks/results/default-average.json

``FILE`` alone takes every task in it; ``FILE:TASK,TASK`` only those. A task may come from one file only (two
measurements of one task would weigh it twice). Prints the per-task table and the averages; ``--out`` writes the
JSON in distill_default's layout, with the file each task came from.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from distill_default import markdown, task_averages, write_result


class SourceError(ValueError):
    """A source argument that cannot be read or combined."""


def parse_source(text: str) -> tuple[Path, list[str] | None]:
    path, _, tasks = text.partition(":")
    return Path(path), ([t for t in tasks.split(",") if t] or None) if tasks else None


def read_source(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SourceError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise SourceError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("tasks"), dict):
        raise SourceError(f"{path}: not an output of benchmarks/distill_default.py (no 'tasks' table)")
    return data


def combine(sources: list[tuple[Path, list[str] | None]]) -> dict[str, Any]:
    tasks: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for path, wanted in sources:
        data = read_source(path)
        names = wanted if wanted is not None else list(data["tasks"])
        for task in names:
            if task not in data["tasks"]:
                raise SourceError(f"{path}: has no task {task!r} (it has {', '.join(data['tasks'])})")
            if task in tasks:
                raise SourceError(f"{task}: given by both {origin[task]} and {path}; take it from one")
            tasks[task] = data["tasks"][task]
            origin[task] = f"{path} ({data.get('label', '?')})"
    if not tasks:
        raise SourceError("no task to average")
    return {"sources": origin, "tasks": tasks, "averages": task_averages(tasks)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sources", nargs="+", help="distill_default.py outputs, each FILE or FILE:TASK,TASK")
    parser.add_argument("--out", type=Path, help="write the tasks, their sources and the averages here as JSON")
    args = parser.parse_args()
    try:
        result = combine([parse_source(s) for s in args.sources])
    except SourceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    baselines = [o for o in next(iter(result["averages"].values())) if o != "mpd"]
    print(markdown(result, baselines))
    for seed_set, by_other in result["averages"].items():
        for other, avg in by_other.items():
            print(f"{seed_set} vs {other}: {', '.join(avg['task_names'])}")
    write_result(args.out, result)


if __name__ == "__main__":
    main()
