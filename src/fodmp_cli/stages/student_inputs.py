"""What a student needs besides its teacher and data, each a stage of its own: the starting point
(``distill.init_teacher``) and the teacher's closed-loop rollouts the endpoint term draws its states from
(``distill.endpoint_rollouts``). ``fodmp run`` runs them before distill, and ``fodmp distill`` runs the ones a recipe
asks for when they are missing or stale, so a recipe distils with either command."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from fodmp_cli.artifacts import file_sha256
from fodmp_cli.recipe import Recipe
from fodmp_cli.runtime.policy_file import resolve_policy_path
from fodmp_cli.stages.evaluate import evaluate
from fodmp_cli.stages.runner import run_stage
from fodmp_cli.stages.stamps import _init_teacher_key, _key_view, read_stamp
from fodmp_cli.stages.teacher import train_teacher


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


def teacher_key(teacher_dir: Path) -> str:
    """What the rollouts stage keys its teacher by: the stage key ``fodmp run`` stamped it with (so its rollouts stay
    current across both commands), or, for a teacher trained outside ``fodmp run``, its policy file's digest."""
    stamp = read_stamp(teacher_dir)
    if stamp is not None and stamp.get("complete") and isinstance(stamp.get("key"), str):
        return stamp["key"]
    return file_sha256(resolve_policy_path(teacher_dir))


def prepare_student_inputs(
    recipe: Recipe, teacher_dir: Path, device: str, quiet: bool
) -> list[tuple[str, dict[str, Any], str]]:
    """Run the stages the recipe's student needs before distill (skipped where current): its starting point, then
    the teacher's rollouts. Returns (stage, result, what happened) for each one run or checked."""
    resolve_policy_path(teacher_dir)  # a missing teacher is named now, not after its student's starting point trains
    done = []
    if recipe.distill.init_teacher is not None:
        done.append(("train-init-teacher", *train_init_teacher_stage(recipe, device, quiet)))
    if recipe.distill.endpoint_rollouts is not None:
        done.append(("record-rollouts", *record_rollouts_stage(recipe, teacher_dir, teacher_key(teacher_dir), quiet)))
    return done
