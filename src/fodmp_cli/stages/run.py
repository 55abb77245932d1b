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
import shutil
import sys
from collections.abc import Callable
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
from fodmp_cli.stages.stamps import (
    _init_teacher_key,
    _key_view,
    _write_stamp,
    eval_digest,
    read_stamp,
    stage_keys,
)
from fodmp_cli.stages.teacher import train_teacher


def _log(message: str, quiet: bool) -> None:
    if not quiet:
        print(f"fodmp run: {message}", file=sys.stderr, flush=True)


def run_stage(
    name: str,
    output: Path,
    key: str,
    quiet: bool,
    body: Callable[[bool], dict[str, Any]],
    adopt_unstamped: bool = False,
    required: Path | None = None,
) -> tuple[dict[str, Any], str]:
    """Run ``body(resume)`` unless ``output`` is complete for ``key``; returns (result, what happened).

    ``adopt_unstamped``: an existing output that ``fodmp run`` did not make is resumed rather than refused; only
    for stages whose resume itself verifies compatibility (collect refuses a store of another env or config).
    ``required``: a file the output holds that later stages read; where it went missing, a complete stage is
    resumed (which writes it again) instead of counting as up to date.
    """
    stamp = read_stamp(output)
    if stamp is None and output.exists() and adopt_unstamped:
        _log(f"{name}: adopting existing {output} (resume checks it matches the recipe)", quiet)
        _write_stamp(output, key, complete=False)
        stamp = read_stamp(output)
    if stamp and stamp.get("complete") and required is not None and not required.exists():
        stamp = {**stamp, "complete": False}
    if stamp and stamp.get("key") == key and stamp.get("complete") and output.exists():
        _log(f"{name}: up to date ({output})", quiet)
        return stamp.get("result") or {}, "skipped"
    resume = bool(stamp and stamp.get("key") == key and output.exists())
    if output.exists() and not resume:
        if stamp is None:
            # Not written by `fodmp run` (or its stamp was removed): never delete what we did not make.
            raise UserError(
                f"{output} exists but was not made by `fodmp run` for this recipe; move it away, or point the "
                f"recipe at another path"
            )
        _log(f"{name}: inputs changed, replacing {output}", quiet)
        shutil.rmtree(output) if output.is_dir() else output.unlink()
    _log(f"{name}: {'resuming' if resume else 'running'} -> {output}", quiet)
    _write_stamp(output, key, complete=False)
    result = body(resume)
    _write_stamp(output, key, complete=True, result=result)
    return result, "resumed" if resume else "ran"


def record_rollouts_stage(
    recipe: Recipe, teacher_dir: Path, teacher_key: str, quiet: bool
) -> tuple[dict[str, Any], str]:
    """The ``distill.endpoint_rollouts`` stage: the teacher's closed loop at the recipe's act and episode length, on
    the rollouts' seeds, recording every plan's inputs for the endpoint term (``fodmp run``, ``methods.py``)."""

    rollouts = recipe.distill.endpoint_rollouts
    assert rollouts is not None
    rollouts_dir = recipe.path(rollouts.run_dir)

    def body(resume: bool) -> dict[str, Any]:
        rollouts_dir.mkdir(parents=True, exist_ok=True)
        rep = evaluate(
            teacher_dir,
            episodes=rollouts.episodes,
            seed=rollouts.seed,
            workers=rollouts.workers,
            max_steps=recipe.eval.max_steps,
            out=rollouts_dir / "eval.json",
            quiet=quiet,
            record_inputs=recipe.path(rollouts.plan_inputs()),
            recipe_act=recipe.horizon.act,
        )
        plans = rep["latency_ms"]["plans"]
        return {"episodes": rep["episodes"], "success_rate": rep["success_rate"], "plans": plans}

    digest = recipe.section_digest(
        ["distill.endpoint_rollouts", "horizon.act", "eval.max_steps"], _key_view(recipe.resolved())
    )
    key = hashlib.sha256((teacher_key + digest).encode()).hexdigest()
    return run_stage("record-rollouts", rollouts_dir, key, quiet, body, required=recipe.path(rollouts.plan_inputs()))


def train_init_teacher_stage(recipe: Recipe, device: str, quiet: bool) -> tuple[dict[str, Any], str]:
    """The ``distill.init_teacher`` stage: the student's starting point, trained as the recipe's teacher would be
    with :meth:`Recipe.init_teacher_recipe`'s section, keyed as that recipe's train-teacher (``fodmp run``,
    ``methods.py``)."""

    init_recipe = recipe.init_teacher_recipe()
    run_dir = init_recipe.path(init_recipe.teacher.run_dir)
    return run_stage(
        "train-init-teacher",
        run_dir,
        _init_teacher_key(init_recipe),
        quiet,
        lambda resume: train_teacher(
            init_recipe, resume=resume, device=device, quiet=quiet, stage="train-init-teacher"
        ),
        required=run_dir / "policy.safetensors",  # resuming a complete run rewrites it from the last checkpoint
    )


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
    if recipe.distill.init_teacher is not None:
        result, how = train_init_teacher_stage(recipe, device, quiet)
        record("train-init-teacher", result, how)
        keys = stage_keys(recipe)  # distill's key digests the starting point's policy, which exists only now
    if recipe.distill.endpoint_rollouts is not None:
        result, how = record_rollouts_stage(recipe, teacher_dir, keys["train-teacher"], quiet)
        record("record-rollouts", result, how)
        keys = stage_keys(recipe)  # distill's key digests the recorded file, which exists only now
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
            _log(f"eval {label}: up to date ({eval_path})", quiet)
            evals[label] = previous
            reused.append(label)
            continue
        _log(f"eval {label}: running -> {eval_path}", quiet)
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
