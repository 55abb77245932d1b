"""``fodmp run``: collect -> train-teacher -> [train-init-teacher] -> [record-rollouts] -> distill -> eval -> report,
skipping current stages.

Each stage's cache key is a digest of the recipe sections it depends on, chained through the stages
before it (a changed ``env`` re-runs everything; a changed ``distill`` re-runs only distill and its eval; a
changed ``horizon.act`` only the evals, which execute it whatever act the policy was trained under, and the
teacher's rollouts where ``distill.endpoint_rollouts`` records them, with the distill that reads them). Where
``distill.init_teacher`` asks for it, the student's starting point is trained as a teacher of its own stage.
A stamp ``fodmp-stage.json`` beside each stage's output records the key when the stage starts and marks it
complete when it ends, so an interrupted stage with an unchanged key resumes instead of restarting, and a
stage whose key changed starts over from scratch (its old outputs are derived data and are replaced).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from fodmp_cli import registry
from fodmp_cli.artifacts import atomic_write_json
from fodmp_cli.errors import UserError
from fodmp_cli.recipe import Recipe
from fodmp_cli.stages.collect import collect
from fodmp_cli.stages.distill import distill
from fodmp_cli.stages.evaluate import evaluate
from fodmp_cli.stages.report import write_report
from fodmp_cli.stages.runner import log, run_stage
from fodmp_cli.stages.stamps import eval_digest, stage_keys
from fodmp_cli.stages.student_inputs import prepare_student_inputs
from fodmp_cli.stages.teacher import train_teacher


def run_pipeline(recipe: Recipe, device: str = "auto", quiet: bool = False) -> dict[str, Any]:

    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    if plugin.suite():
        raise UserError(
            f"fodmp run needs a single-task recipe; {recipe.env.name} names a suite: run each task's recipe"
        )
    keys = stage_keys(recipe)
    data_path = recipe.path(recipe.data.path)
    teacher_dir = recipe.path(recipe.teacher.run_dir)
    student_dir = recipe.path(recipe.distill.run_dir)
    report: dict[str, Any] = {"recipe": recipe.name, "stages": {}}

    def record(stage: str, result: dict[str, Any], how: str) -> None:
        report["stages"][stage] = {"status": how, **{k: v for k, v in result.items() if not isinstance(v, dict | list)}}

    result, how = run_stage(
        "collect",
        data_path,
        keys["collect"],
        quiet,
        lambda resume: collect(recipe, resume=resume, quiet=quiet),
        adopt_unstamped=True,
    )
    record("collect", result, how)
    result, how = run_stage(
        "train-teacher",
        teacher_dir,
        keys["train-teacher"],
        quiet,
        lambda resume: train_teacher(recipe, resume=resume, device=device, quiet=quiet),
    )
    record("train-teacher", result, how)
    for stage, result, how in prepare_student_inputs(recipe, teacher_dir, device, quiet):
        record(stage, result, how)
    keys = stage_keys(recipe)  # distill's key digests the starting point and the rollouts, which exist only now
    result, how = run_stage(
        "distill",
        student_dir,
        keys["distill"],
        quiet,
        lambda resume: distill(recipe, resume=resume, device=device, quiet=quiet),
    )
    record("distill", result, how)
    evals, reused = {}, []
    evals_digest = eval_digest(recipe)
    for label, run_dir, upstream in (("teacher", teacher_dir, "train-teacher"), ("student", student_dir, "distill")):
        eval_path = run_dir / "eval.json"
        # Each policy's eval depends on that policy and the eval section only.
        stamp_key = hashlib.sha256((keys[upstream] + evals_digest).encode()).hexdigest()
        previous = _read_json(eval_path)
        if previous is not None and previous.get("stage_key") == stamp_key:
            log(f"eval {label}: up to date ({eval_path})", quiet)
            evals[label] = previous
            reused.append(label)
            continue
        log(f"eval {label}: running -> {eval_path}", quiet)
        rep = evaluate(
            run_dir,
            episodes=recipe.eval.episodes,
            seed=recipe.eval.seed,
            workers=recipe.eval.workers,
            max_steps=recipe.eval.max_steps,
            out=eval_path,  # the stage's own report, never an override's default name (eval-act4.json is the user's)
            quiet=quiet,
            recipe_act=recipe.horizon.act,
            latency=recipe.eval.latency,
            lead=recipe.eval.lead_ticks,
            lead_state=recipe.eval.lead_state,
        )
        rep["stage_key"] = stamp_key
        atomic_write_json(eval_path, rep)
        evals[label] = rep
    report["eval"] = {
        label: {
            k: rep[k]
            for k in (
                "method",
                "episodes",
                "success_rate",
                "success_ci95",
                "mean_score",
                "network_calls_per_plan",
                "act_steps",
                "latency_ms",
                "smoothness",
            )
        }
        for label, rep in evals.items()
    }
    report["speedup_p50"] = evals["teacher"]["latency_ms"]["p50"] / max(evals["student"]["latency_ms"]["p50"], 1e-9)
    # An up-to-date eval's plan times were taken when it ran, perhaps on another day, under another load or another
    # fodmp's planner, so a ratio to a fresh one compares loosely; the summary says which were reused.
    report["eval_reused"] = reused
    # The figures people look at, from both runs' eval reports and training curves (docs/report.md).
    report_dir = teacher_dir.parent / "report"
    write_report([teacher_dir, student_dir], report_dir, quiet=True)
    report["report"] = str(report_dir / "report.md")
    return report


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
