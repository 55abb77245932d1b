"""The paper's comparisons regenerated with the command line a user has: ``fodmp run`` for every task, training
seed, demonstration count and method family, then one ``fodmp report`` over all of it.

    python benchmarks/paper_suite.py --tasks metaworld-reach metaworld-dial-turn metaworld-hammer pusht catch \\
        --seeds 0 1 2 --demos 50 --families prodmp dp bspline --out runs/paper-suite
    python benchmarks/paper_suite.py --tasks pusht metaworld-dial-turn metaworld-hammer --demos 5 10 25 50 ...
    python benchmarks/paper_suite.py ... --dry-run          # the commands it would run, one per line

A task is a shipped recipe (``recipes/TASK.yaml``). A family is a pair of methods trained on the same dataset:
``prodmp`` (MPD and FODMP: the recipe as it is), ``dp`` (Diffusion Policy and its ManiCM-style student:
``recipes/overlays/dp.yaml``) and ``bspline`` (MPD and FODMP through the B-spline decoder:
``recipes/overlays/bspline.yaml``); a task's own ``recipes/TASK-FAMILY.yaml`` (``pusht-dp.yaml``) is used in place
of the overlay where it exists. Each (task, seed, demonstrations) is one run name,
``TASK-sSEED-nDEMOS``, so its families share one dataset and ``runs/NAME/`` holds all of them. ``fodmp run``
skips every stage whose inputs did not change and resumes interrupted ones, so the suite resumes where it
stopped and adding a seed or a task reruns only what is new.

Writes ``OUT/suite.json`` (every run, its exit code, and success per task, method and demonstration count, mean
and standard deviation over the training seeds), ``OUT/data-efficiency.md`` and, with several demonstration
counts, ``OUT/data-efficiency.png``; ``fodmp report`` writes ``OUT/report/`` (Table I, latency, seams, curves).
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
#: a family's overlay (None: the recipe as it is) and the run directories of its teacher and student
FAMILIES: dict[str, tuple[str | None, tuple[str, str]]] = {
    "prodmp": (None, ("teacher", "student")),
    "dp": ("recipes/overlays/dp.yaml", ("dp", "manicm")),
    "bspline": ("recipes/overlays/bspline.yaml", ("teacher-bspline", "student-bspline")),
}
#: the method a family's teacher and student stand for in the tables
METHODS = {"prodmp": ("mpd", "fodmp"), "dp": ("dp", "manicm"), "bspline": ("mpd-bspline", "fodmp-bspline")}


@dataclass(frozen=True)
class Job:
    task: str
    seed: int
    demos: int
    family: str

    @property
    def name(self) -> str:
        return f"{self.task}-s{self.seed}-n{self.demos}"

    def recipe_command(self, fodmp: str) -> list[str]:
        """``fodmp run`` of the family's recipe for the task, as shipped (no run name, seed or demonstration count)."""
        overlay, _ = FAMILIES[self.family]
        own = REPO / "recipes" / f"{self.task}-{self.family}.yaml"
        if own.is_file():  # a task's own recipe for the family (pusht-dp.yaml: DP without MPD's dropout)
            return [fodmp, "run", str(own)]
        argv = [fodmp, "run", str(REPO / "recipes" / f"{self.task}.yaml")]
        return argv + (["--overlay", str(REPO / overlay)] if overlay is not None else [])

    def command(self, fodmp: str) -> list[str]:
        argv = self.recipe_command(fodmp)
        sets = {"name": self.name, "seed": self.seed, "data.episodes": self.demos}
        argv += [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
        return argv

    def run_dirs(self, runs: Path) -> tuple[Path, Path]:
        teacher, student = FAMILIES[self.family][1]
        return runs / self.name / teacher, runs / self.name / student


def jobs(args: argparse.Namespace) -> list[Job]:
    return [
        Job(task, seed, demos, family)
        for task in args.tasks
        for demos in args.demos
        for seed in args.seeds
        for family in args.families
    ]


def success_of(run_dir: Path) -> float | None:
    """The lockstep eval's success of a run (``eval.json``, written by ``fodmp run``), or None without one."""
    try:
        return float(json.loads((run_dir / "eval.json").read_text())["success_rate"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def summarize(done: list[Job], runs: Path) -> list[dict[str, Any]]:
    """Success per (task, method, demonstrations): mean and standard deviation over the training seeds."""
    cells: dict[tuple[str, str, int], list[float]] = {}
    for job in done:
        for run_dir, method in zip(job.run_dirs(runs), METHODS[job.family], strict=True):
            value = success_of(run_dir)
            if value is not None:
                cells.setdefault((job.task, method, job.demos), []).append(value)
    return [
        {
            "task": task,
            "method": method,
            "demos": demos,
            "seeds": len(values),
            "success_mean": statistics.fmean(values),
            "success_std": statistics.stdev(values) if len(values) > 1 else None,
        }
        for (task, method, demos), values in sorted(cells.items())
    ]


def markdown(rows: list[dict[str, Any]]) -> str:
    demos = sorted({r["demos"] for r in rows})
    lines = [
        "Success (mean +- std over training seeds, lockstep eval) by number of demonstrations",
        "",
        "| task | method | " + " | ".join(f"{d} demos" for d in demos) + " |",
        "|---|---|" + "---|" * len(demos),
    ]
    for task, method in sorted({(r["task"], r["method"]) for r in rows}):
        cells = []
        for d in demos:
            row = next((r for r in rows if (r["task"], r["method"], r["demos"]) == (task, method, d)), None)
            if row is None:
                cells.append("")
            else:
                std = "" if row["success_std"] is None else f" +- {100 * row['success_std']:.0f}"
                cells.append(f"{100 * row['success_mean']:.0f}%{std} ({row['seeds']})")
        lines.append(f"| {task} | {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4 * len(tasks), 3.2), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for method in sorted({r["method"] for r in rows if r["task"] == task}):
            mine = sorted((r for r in rows if (r["task"], r["method"]) == (task, method)), key=lambda r: r["demos"])
            ax.errorbar(
                [r["demos"] for r in mine],
                [r["success_mean"] for r in mine],
                yerr=[r["success_std"] or 0.0 for r in mine],
                marker="o",
                capsize=3,
                label=method,
            )
        ax.set(title=task, xlabel="demonstrations", ylabel="success", ylim=(-0.05, 1.05), xscale="log")
        counts = sorted({r["demos"] for r in rows if r["task"] == task})
        ax.set_xticks(counts, [str(c) for c in counts])  # the counts run, not powers of ten
        ax.minorticks_off()
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of a script that runs shipped recipes: --tasks, --runs, --fodmp and --dry-run."""
    parser.add_argument("--tasks", nargs="+", required=True, help="recipe names under recipes/")
    parser.add_argument("--runs", type=Path, default=Path("runs"), help="where the recipes' runs/{name} lie")
    parser.add_argument("--fodmp", default=str(Path(sys.executable).with_name("fodmp")), help="the fodmp command")
    parser.add_argument("--dry-run", action="store_true", help="print the commands and stop")


def check_tasks(parser: argparse.ArgumentParser, tasks: list[str]) -> None:
    """Exit 2, naming them, for tasks without a shipped recipe, before anything runs."""
    missing = [t for t in tasks if not (REPO / "recipes" / f"{t}.yaml").is_file()]
    if missing:
        parser.error(f"no recipe recipes/<task>.yaml for: {', '.join(missing)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_arguments(parser)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--demos", nargs="+", type=int, default=[50])
    parser.add_argument("--families", nargs="+", choices=sorted(FAMILIES), default=["prodmp", "dp"])
    parser.add_argument("--out", type=Path, default=Path("runs/paper-suite"))
    args = parser.parse_args()
    check_tasks(parser, args.tasks)

    todo = jobs(args)
    if args.dry_run:
        for job in todo:
            print(shlex.join(job.command(args.fodmp)))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    outcomes: list[dict[str, Any]] = []
    for index, job in enumerate(todo, 1):
        command = job.command(args.fodmp)
        print(f"[{index}/{len(todo)}] {shlex.join(command)}", file=sys.stderr, flush=True)
        started = time.monotonic()
        code = subprocess.run(command, check=False).returncode
        outcomes.append({**job.__dict__, "name": job.name, "exit_code": code, "seconds": time.monotonic() - started})
        if code in (130, 143):  # interrupted: what ran is kept, a rerun resumes
            sys.exit(code)

    done = [job for job, outcome in zip(todo, outcomes, strict=True) if outcome["exit_code"] == 0]
    rows = summarize(done, args.runs)
    (args.out / "data-efficiency.md").write_text(markdown(rows), encoding="utf-8")
    if len(args.demos) > 1 and rows:
        plot(rows, args.out / "data-efficiency.png")
    run_dirs = sorted({str(d) for job in done for d in job.run_dirs(args.runs) if (d / "eval.json").is_file()})
    report_code = None
    if run_dirs:
        report_code = subprocess.run([args.fodmp, "report", *run_dirs, "-o", str(args.out / "report")]).returncode
    summary = {"benchmark": "paper_suite", "runs": outcomes, "success": rows, "report_exit_code": report_code}
    (args.out / "suite.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    print(markdown(rows))
    failed = [o["name"] + "/" + o["family"] for o in outcomes if o["exit_code"] != 0]
    if failed:
        print(f"paper_suite: {len(failed)} runs failed: {', '.join(failed)}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
