"""A candidate distillation default measured the way issue 32 asks: on every task, paired with MPD (and DP) on
the same held-out and fresh seeds, and averaged over the tasks.

    python benchmarks/distill_default.py --candidate benchmarks/candidates/distill-d3.yaml --label d3 \\
        --tasks metaworld-reach metaworld-dial-turn pusht --baselines dp --out benchmarks/results/default-d3.json
    python benchmarks/distill_default.py ... --dry-run        # the commands it would run, one per line

For each task (a shipped recipe, ``recipes/TASK.yaml``) it runs, each step skipped when its output is up to date:

1. ``fodmp run recipes/TASK.yaml --overlay CANDIDATE --set distill.run_dir=runs/{name}/student-LABEL``: the data,
   the recipe's MPD teacher and the candidate's student (and whatever stages the candidate adds: a starting point,
   the teacher's rollouts); the recipe's own student is not trained;
2. with ``--baselines dp``, DP as ``benchmarks/paper_suite.py``'s dp family trains it, on the same data;
3. ``fodmp eval RUN --episodes N --seed S`` for the candidate's student, MPD and each baseline on the held-out seeds
   (``--held-out-seed``) and on fresh ones (``--fresh-seed``): 200 episodes per task, 300 on Push-T (``--episodes``
   sets one count for all);
4. every pairing of the student with MPD and each baseline (``benchmarks/paired.py``) and the task averages
   (``benchmarks/task_average.py``), per seed set.

Writes ``--out`` (JSON: every report, pairing and average, and each policy's plan p50 in its eval loop) and prints
a markdown table. Interrupted, it resumes: finished stages and reports are kept.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paired import compare, describe, load_report
from paper_suite import FAMILIES, REPO, Job, add_run_arguments, check_tasks
from task_average import average_of

#: episodes per seed set where a task needs more than the default to separate 5 points (issue 32's counts)
EPISODES = {"pusht": 300}
DEFAULT_EPISODES = 200


def recipe_name(fodmp: str, task: str) -> str:
    """The run name a task's recipe resolves to (its runs/{name})."""
    out = subprocess.run(
        [fodmp, "validate", str(REPO / "recipes" / f"{task}.yaml"), "--json"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return json.loads(out)["name"]


def candidate_command(fodmp: str, task: str, candidate: Path, label: str) -> list[str]:
    return [
        fodmp, "run", str(REPO / "recipes" / f"{task}.yaml"), "--overlay", str(candidate),
        "--set", f"distill.run_dir=runs/{{name}}/student-{label}",
    ]  # fmt: skip


def baseline_command(fodmp: str, task: str, family: str) -> list[str]:
    """paper_suite's command for the family, without its run name, seed and demonstration count: the recipe's own,
    so the baseline trains on the data the candidate's run collected."""
    return Job(task=task, seed=0, demos=0, family=family).recipe_command(fodmp)


def eval_report(run: Path, episodes: int, seed: int) -> Path:
    return run / f"eval-{episodes}-s{seed}.json"


def eval_command(fodmp: str, run: Path, episodes: int, seed: int) -> list[str]:
    return [fodmp, "eval", str(run), "--episodes", str(episodes), "--seed", str(seed),
            "--out", str(eval_report(run, episodes, seed))]  # fmt: skip


def up_to_date(report: Path, run: Path) -> bool:
    """A report newer than the policy it evaluated (a retrained policy is evaluated again)."""
    policy = run / "policy.safetensors"
    return report.is_file() and policy.is_file() and report.stat().st_mtime >= policy.stat().st_mtime


def plan_p50(report: dict[str, Any]) -> float | None:
    return (report.get("latency_ms") or {}).get("p50")


def execute(command: list[str], dry_run: bool) -> None:
    print(shlex.join(command), file=sys.stdout if dry_run else sys.stderr, flush=True)
    if dry_run:
        return
    code = subprocess.run(command, check=False).returncode
    if code != 0:
        raise SystemExit(f"exit {code}: {shlex.join(command)}")


def summarize(rows: dict[str, dict[str, dict[str, Path]]], baselines: list[str]) -> dict[str, Any]:
    """Pairings per task and seed set, and the task averages of the student against MPD and each baseline."""
    result: dict[str, Any] = {"tasks": {}, "averages": {}}
    for task, by_set in rows.items():
        result["tasks"][task] = {}
        for seed_set, paths in by_set.items():
            reports = {method: load_report(path) for method, path in paths.items()}
            student = reports["fodmp"]
            entry: dict[str, Any] = {
                "reports": {method: str(path) for method, path in paths.items()},
                "success": {method: r["success_rate"] for method, r in reports.items()},
                "plan_p50_ms": {method: plan_p50(r) for method, r in reports.items()},
                "paired": {},
            }
            for other in ["mpd", *baselines]:
                entry["paired"][other] = {
                    "a": describe(student, paths["fodmp"]),
                    "b": describe(reports[other], paths[other]),
                    **compare(student, reports[other]),
                }
            result["tasks"][task][seed_set] = entry
    result["averages"] = task_averages(result["tasks"])
    return result


def task_averages(tasks: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per seed set, the student's average against MPD and each baseline over the tasks paired with it (a task
    combined from another run, ``default_average.py``, may lack a baseline). From the pairings, by the script's task
    names: a report need not name its task (catch's do not)."""
    seed_sets = sorted({s for by_set in tasks.values() for s in by_set})
    others = sorted({o for by_set in tasks.values() for e in by_set.values() for o in e["paired"]},
                    key=lambda name: (name != "mpd", name))  # fmt: skip
    averages: dict[str, dict[str, Any]] = {}
    for seed_set in seed_sets:
        averages[seed_set] = {}
        for other in others:
            having = [t for t in tasks if other in tasks[t].get(seed_set, {}).get("paired", {})]
            if having:
                pairs = [{"task": t, **tasks[t][seed_set]["paired"][other]} for t in having]
                averages[seed_set][other] = {**average_of(pairs), "task_names": having}
    return averages


def markdown(result: dict[str, Any], baselines: list[str]) -> str:
    others = ["mpd", *baselines]
    lines = [
        "| task | seeds | FODMP | " + " | ".join(o.upper() for o in others) + " | "
        + " | ".join(f"FODMP - {o.upper()} (p)" for o in others) + " | plan p50 FODMP / MPD ms |",
        "|---|---|---|" + "---|" * (2 * len(others) + 1),
    ]  # fmt: skip
    for task, by_set in result["tasks"].items():
        for seed_set, entry in by_set.items():
            s, p, lat = entry["success"], entry["paired"], entry["plan_p50_ms"]
            # A task combined from another run (benchmarks/default_average.py) may lack a baseline: blank cells.
            gaps = [f"{100 * p[o]['success_difference']:+.1f} ({p[o]['mcnemar_exact_p']:.2g})" if o in p else ""
                    for o in others]  # fmt: skip
            speed = f"{lat['fodmp']:.2f} / {lat['mpd']:.2f}" if lat["fodmp"] and lat["mpd"] else ""
            lines.append(
                f"| {task} | {seed_set} | {100 * s['fodmp']:.1f}% | "
                + " | ".join(f"{100 * s[o]:.1f}%" if o in s else "" for o in others) + " | " + " | ".join(gaps)
                + f" | {speed} |"
            )  # fmt: skip
    for seed_set, averages in result["averages"].items():
        for other, avg in averages.items():
            ci = avg["average_difference_ci95"]
            ci_text = f" ({100 * ci[0]:+.2f} to {100 * ci[1]:+.2f})" if ci else ""
            lines.append(
                f"\n{avg['tasks']}-task average, {seed_set} seeds: FODMP {100 * avg['average_a']:.2f}% against "
                f"{other.upper()} {100 * avg['average_b']:.2f}%, {100 * avg['average_difference']:+.2f} points{ci_text}"
            )
    return "\n".join(lines) + "\n"


def write_result(out: Path | None, result: dict[str, Any]) -> None:
    """``result`` as JSON at ``out`` (its folder made), where one is given."""
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {out}", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--candidate", type=Path, required=True, help="overlay holding the candidate's distill")
    parser.add_argument("--label", required=True, help="names the student's run directory: runs/NAME/student-LABEL")
    add_run_arguments(parser)
    parser.add_argument("--baselines", nargs="*", default=[], choices=["dp"], help="paper_suite families to pair with")
    parser.add_argument("--episodes", type=int, help=f"per seed set (default {DEFAULT_EPISODES}, Push-T 300)")
    parser.add_argument("--held-out-seed", type=int, default=1_000_000, help="first held-out seed (the evals')")
    parser.add_argument("--fresh-seed", type=int, default=1_100_000, help="first fresh seed (none: --fresh-seed -1)")
    parser.add_argument("--out", type=Path, help="write every report, pairing and average here as JSON")
    args = parser.parse_args()
    check_tasks(parser, args.tasks)
    if not args.candidate.is_file():
        parser.error(f"--candidate {args.candidate}: no such overlay file")
    if not args.label.replace("-", "").isalnum():
        parser.error(f"--label {args.label!r}: letters, digits and dashes only (it names a directory)")
    seed_sets = {"held-out": args.held_out_seed, **({"fresh": args.fresh_seed} if args.fresh_seed >= 0 else {})}

    rows: dict[str, dict[str, dict[str, Path]]] = {}
    for task in args.tasks:
        run = args.runs / recipe_name(args.fodmp, task)
        execute(candidate_command(args.fodmp, task, args.candidate, args.label), args.dry_run)
        dirs = {"fodmp": run / f"student-{args.label}", "mpd": run / "teacher"}
        for family in args.baselines:
            execute(baseline_command(args.fodmp, task, family), args.dry_run)
            dirs[family] = run / FAMILIES[family][1][0]  # the family's teacher
        episodes = args.episodes or EPISODES.get(task, DEFAULT_EPISODES)
        for seed_set, seed in seed_sets.items():
            for run_dir in dirs.values():
                if not up_to_date(eval_report(run_dir, episodes, seed), run_dir):
                    execute(eval_command(args.fodmp, run_dir, episodes, seed), args.dry_run)
            rows.setdefault(task, {})[seed_set] = {m: eval_report(d, episodes, seed) for m, d in dirs.items()}
    if args.dry_run:
        return
    result = {"candidate": str(args.candidate), "label": args.label, "seed_sets": seed_sets,
              **summarize(rows, args.baselines)}  # fmt: skip
    print(markdown(result, args.baselines))
    write_result(args.out, result)


if __name__ == "__main__":
    main()
