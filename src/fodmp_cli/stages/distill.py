"""``fodmp distill``: consistency distillation of the teacher into a one-step student (the paper's Algorithm 1).

Two variants, both trained against a frozen teacher taking one ODE step over ``skip`` grid intervals:

* ``paper`` -- Algorithm 1 as written. The student reads *parameters*: ``theta_{n+k} = E(tau_{n+k})``, the
  teacher network's estimate at the noisy trajectory, and is held consistent with the target network at
  ``theta_hat_n = E(tau_hat_n)``. The paper's inference loop then feeds it ``theta_T ~ N(0, I)``, which is not
  the distribution it was trained on; ``distill.paper_inference_noise: teacher_estimate`` feeds it what it saw
  in training instead (the teacher's estimate of trajectory noise; one more network call). By default
  (``distill.paper_top_input: auto``) the top grid level trains on what inference feeds: ``theta_T ~ N(0, I)``
  for the paper's one-call inference, drawn as the coordinates of ``tau_T``'s own noise in the decoder's range
  (``noise_projection``), so the student can learn the teacher's noise-to-plan map and not only its mean plan
  (``inference_noise``: independent draws); ``paper_top_input: teacher_estimate`` is Algorithm 1 to the letter.
* ``trajectory`` -- self-consistent: the student reads the noisy trajectory ``tau_{n+k}`` itself and outputs
  parameters, with the boundary term applied to the least-squares fit of its input, so inference starts from
  trajectory noise ``N(0, sigma_max^2 I)`` exactly as in training.

Either way the student is ``f(u, s) = c_skip(s) base(u) + c_out(s) est(u, s)`` with ``c_skip(s_min) = 1`` and
``c_out(s_min) = 0``: f is the identity at ``sigma_min`` (on parameters; on trajectories up to the decoder's
projection). ``est`` is the teacher-form denoised estimate computed with the student's own network, which is
initialised from the teacher's, so with ``parametrization: teacher_init`` (``c_out = 1 - c_skip``) the student
starts out as the teacher's one-step denoiser.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch

from fodmp_cli.artifacts import atomic_write_json, check_output_path, file_sha256, manifest, writing
from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.data.plan_inputs import load_plan_inputs
from fodmp_cli.errors import UserError
from fodmp_cli.memory import require_memory
from fodmp_cli.models.denoiser import build_denoiser
from fodmp_cli.models.sizing import training_bytes
from fodmp_cli.models.student import ConsistencyStudent, build_student
from fodmp_cli.recipe import Recipe
from fodmp_cli.runtime.policy_file import load_policy_tensors, read_policy_metadata, resolve_policy_path, save_policy
from fodmp_cli.stages.metadata import policy_meta, student_model_meta
from fodmp_cli.stages.stamps import init_teacher_staleness
from fodmp_cli.train.data import load_training_data
from fodmp_cli.train.distill_task import ConsistencyDistillationTask, distill_emas
from fodmp_cli.train.loop import train, train_settings


def _endpoint_pool(
    recipe: Recipe, teacher_meta: dict[str, Any], normalizer: Normalizer
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """``distill.endpoint_observations`` read, checked against the teacher and normalized like its windows; also
    what the student's metadata records of the file (its hash, and its episode seeds, which are training seeds now)."""

    model = teacher_meta["model"]
    path = recipe.path(str(recipe.distill.endpoint_observations_file))
    rollouts = recipe.distill.endpoint_rollouts
    if rollouts is not None and not path.exists():
        raise UserError(
            f"{path}: the teacher's rollouts (distill.endpoint_rollouts) are not recorded yet: `fodmp run RECIPE` "
            "or `fodmp distill RECIPE` (without --data) records them as a stage before distill"
        )
    raw, meta = load_plan_inputs(path, int(model["obs_steps"]), int(model["obs_dim"]), int(model["dof"]))
    recorded, wanted = meta.get("env") or {}, teacher_meta["env"]
    if recorded.get("name") != wanted["name"]:
        where = recorded.get("name")
        raise UserError(f"{path}: plan inputs recorded in env {where!r}, the teacher's is {wanted['name']!r}")
    config, wanted_config = recorded.get("config") or {}, wanted.get("config") or {}
    differing = sorted(k for k in set(config) | set(wanted_config) if config.get(k) != wanted_config.get(k))
    if differing:
        shown = ", ".join(f"{k}: {config.get(k)!r} vs {wanted_config.get(k)!r}" for k in differing[:4])
        raise UserError(f"{path}: plan inputs recorded in another {wanted['name']} setup than the teacher's ({shown})")
    pool = {
        "obs": normalizer.normalize("obs", raw["obs"]),
        "y0": normalizer.normalize("traj", raw["y0"]),
        "dy0": normalizer.scale_rate("traj", raw["dy0"]),
    }
    seeds = [int(x) for x in meta.get("seeds", [])]
    return pool, {"path": str(path), "sha256": file_sha256(path), "rows": len(pool["obs"]), "seeds": seeds}


#: model fields a ``distill.init_from`` teacher must share with the distilled one: what its weights mean
_INIT_SHAPE_FIELDS = ("decoder", "grid", "dof", "obs_steps", "obs_dim", "precond")


def _weight_shape(network: dict[str, Any] | None) -> dict[str, Any] | None:
    """The network fields its weights depend on: not dropout, and an MLP has no attention heads or ff_mult."""
    if network is None:
        return None
    ignored = {"dropout"} | ({"heads", "ff_mult"} if network.get("kind") == "mlp" else set())
    return {k: v for k, v in network.items() if k not in ignored}


def _initialise_from(
    student: ConsistencyStudent,
    target: Path,
    model_meta: dict[str, Any],
    normalizer: Normalizer,
    field: str = "distill.init_from",
) -> dict[str, Any]:
    """Load ``distill.init_from``'s parameter network into the student's, after checking that its weights mean the
    same thing: a teacher of the student's network, decoder, horizon and normalized space. Returns what the
    student's metadata records of it."""

    try:
        path = resolve_policy_path(target)
    except UserError as exc:
        raise UserError(f"{field}: {exc}") from None
    meta = read_policy_metadata(path)
    if meta["kind"] != "teacher":
        raise UserError(f"{field}: {path} is a {meta['kind']} policy; it must be a teacher")
    model = meta["model"]
    differing = [k for k in _INIT_SHAPE_FIELDS if model.get(k) != model_meta.get(k)]
    if _weight_shape(model.get("network")) != _weight_shape(model_meta["network"]):
        differing.append("network")
    if differing:
        shown = "; ".join(f"{k}: {model.get(k)} vs the student's {model_meta.get(k)}" for k in differing[:3])
        raise UserError(f"{field}: {path} was trained for another model ({shown})")
    tensors = load_policy_tensors(path)
    prefix = "model.net."
    try:
        theirs = Normalizer.from_state_tensors(tensors, ["obs", "traj"]).state_tensors()
        if any(not torch.equal(v, theirs[k]) for k, v in normalizer.state_tensors().items()):
            raise UserError(
                f"{field}: {path} was trained with other normalization statistics than the distilled "
                "teacher (another dataset?): its weights would read other numbers"
            )
        student.net.load_state_dict({k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})
    except (ValueError, RuntimeError) as exc:  # a readable file whose tensors do not match its own metadata
        raise UserError(f"{field}: {path}: its tensors do not fit its model: {exc}") from None
    return {"path": str(path), "sha256": file_sha256(path)}


def distill(
    recipe: Recipe,
    teacher_dir: Path | None = None,
    data_path: Path | None = None,
    out: Path | None = None,
    steps: int | None = None,
    resume: bool = False,
    device: str = "auto",
    quiet: bool = False,
) -> dict[str, Any]:

    cfg = recipe.distill
    # The starting point is checked before the teacher and the data are loaded: a refusal comes at once.
    if cfg.init_teacher is not None:
        init_dir = recipe.path(cfg.init_teacher.run_dir)
        if not init_dir.exists():
            raise UserError(
                f"{init_dir}: the student's starting point (distill.init_teacher) is not trained yet: `fodmp run "
                "RECIPE` or `fodmp distill RECIPE` (without --data) trains it as a stage before distill"
            )
        stale = init_teacher_staleness(recipe)
        if stale is not None:
            raise UserError(
                f"{init_dir}: the student's starting point (distill.init_teacher) is not this recipe's: {stale}; "
                "`fodmp run RECIPE` resumes or re-trains it as a stage before distill, and removing the stamp takes "
                "the directory as it is"
            )
    run_dir = out or recipe.path(cfg.run_dir)
    check_output_path(run_dir, "--out" if out is not None else "distill.run_dir", "directory")
    started = time.time()
    teacher_path = resolve_policy_path(teacher_dir or recipe.path(recipe.teacher.run_dir))
    teacher_meta = read_policy_metadata(teacher_path)
    if teacher_meta["kind"] != "teacher":
        raise UserError(f"{teacher_path}: is a {teacher_meta['kind']} policy; distill needs a teacher")
    tensors = load_policy_tensors(teacher_path)
    teacher = build_denoiser(teacher_meta["model"])
    teacher.load_state_dict({k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")})
    normalizer = Normalizer.from_state_tensors(tensors, ["obs", "traj"])
    store = data_path or (teachers_dataset(teacher_path) if teacher_dir is not None else None)
    store = store or recipe.path(recipe.data.path)
    # The student lives in the teacher's normalized space: reuse its statistics, never refit them.
    data = load_training_data(recipe, store, normalizer=normalizer)
    if data.train.obs.shape[-1] != teacher_meta["model"]["obs_dim"]:
        raise UserError(
            f"{store}: observations have {data.train.obs.shape[-1]} columns, the teacher was trained on "
            f"{teacher_meta['model']['obs_dim']}"
        )
    model_meta = student_model_meta(teacher_meta["model"], cfg, float(teacher_meta["model"]["precond"]["sigma_data"]))
    network = model_meta["network"]
    require_memory(
        training_bytes(model_meta, cfg.batch_size, frozen=[teacher_meta["model"]["network"]]),
        f"distilling a student of {'distill.network' if cfg.network else 'the teacher network'} ({network['kind']}, "
        f"width {network['width']}, depth {network['depth']}) at distill.batch_size {cfg.batch_size}",
    )
    # The student starts from the teacher's weights, also where its own network differs only in what the weights do
    # not depend on (dropout: a teacher trained with it may be distilled into a student without); a network of
    # another shape starts from distill.init_from's weights, or from a seeded fresh initialisation.
    torch.manual_seed(recipe.seed)
    student = build_student(model_meta)
    init_info = None
    student_shape = _weight_shape(model_meta["network"]) or {}
    if cfg.init_path:
        field = "distill.init_teacher" if cfg.init_teacher is not None else "distill.init_from"
        init_info = _initialise_from(student, recipe.path(cfg.init_path), model_meta, normalizer, field)
        initialisation = "init_teacher" if cfg.init_teacher is not None else "init_from"
    elif student_shape == _weight_shape(teacher_meta["model"]["network"]):
        student.net.load_state_dict(teacher.net.state_dict())
        initialisation = "teacher"
    else:
        initialisation = "fresh"
        if not quiet:  # a silent fresh start would hide a network meant to be the teacher's with one field changed
            shown = ", ".join(f"{k} {v}" for k, v in student_shape.items())
            print(
                f"distill: the student's network ({shown}) differs from the teacher's in shape, so it starts from a "
                "fresh initialisation; distill.init_teacher (or init_from) gives it a head start",
                file=sys.stderr,
            )
    if student.teacher_net is not None:
        student.teacher_net.load_state_dict(teacher.net.state_dict())
    settings = train_settings(cfg, steps, recipe.seed, extra_emas=distill_emas(cfg))
    pool, pool_info = (
        _endpoint_pool(recipe, teacher_meta, normalizer) if cfg.endpoint_observations_file else (None, None)
    )
    task = ConsistencyDistillationTask(data.train, data.val, teacher, cfg, teacher_meta["sampler"], pool)
    try:
        with writing(run_dir, "the student run"):
            result = train(
                student, task, settings, run_dir, resume=resume, device=device, quiet=quiet, description="distill"
            )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if int(os.environ.get("RANK", "0")) != 0:
        return {}
    sampler = {
        "steps": cfg.experimental.inference_steps,
        "grid_size": cfg.grid_size,
        "rho": cfg.rho,
        "sigma_min": cfg.sigma_min,
        "sigma_max": cfg.sigma_max,
        "noise": cfg.experimental.inference_noise,
        "noise_distribution": {
            "trajectory": f"trajectory N(0, {cfg.sigma_max}^2 I), as in training",
            "standard_normal": "parameters N(0, I), the paper's inference loop",
            "teacher_estimate": f"teacher estimate E(tau_T) of trajectory noise N(0, {cfg.sigma_max}^2 I)",
        }[cfg.experimental.inference_noise],
    }
    distill_settings = cfg.model_dump(mode="json")
    if cfg.experimental.variant == "paper":
        distill_settings["experimental"]["top_input_resolved"] = cfg.experimental.top_input
    meta = policy_meta(
        recipe,
        data.spec,
        "student",
        model_meta,
        sampler,
        {
            "dataset_sha256": data.dataset_sha256,
            # Recorded plan inputs are training data too: their episodes' seeds join the ones eval refuses.
            "dataset_seeds": data.dataset_seeds + (pool_info["seeds"] if pool_info else []),
            "endpoint_observations": pool_info,
            "init_from": init_info,
            "initialisation": initialisation,
            "eval_defaults": recipe.eval.model_dump(),
            "train_steps": result.steps,
            "distill": distill_settings,
            "teacher": {
                "path": str(teacher_path),
                "method": teacher_meta["method"],
                "sampler": teacher_meta["sampler"],
            },
            "success_definition": data.spec.metadata.get("success_definition"),
        },
    )
    out_tensors = {f"model.{k}": v for k, v in result.ema.state_dict().items()}
    out_tensors.update(normalizer.state_tensors())
    with writing(run_dir, "the student's policy file"):
        save_policy(run_dir / "policy.safetensors", out_tensors, meta)
    summary = {
        "stage": "distill",
        "method": meta["method"],
        "variant": cfg.experimental.variant,
        "run_dir": str(run_dir),
        "policy": str(run_dir / "policy.safetensors"),
        "teacher": str(teacher_path),
        "dataset": str(store),
        "initialisation": initialisation,
        "steps": result.steps,
        "final_loss": result.final_loss,
        "samples_per_second": result.samples_per_second,
        "world_size": result.world_size,
        "resumed_from": result.resumed_from,
        "seconds": time.time() - started,
    }
    with writing(run_dir, "the student's manifest"):
        atomic_write_json(
            run_dir / "manifest.json",
            manifest(recipe.resolved(), stage="distill", summary=summary, distill=distill_settings, dataset=str(store)),
        )
    return summary


def teachers_dataset(teacher_path: Path) -> Path | None:
    """The dataset a teacher run's manifest says it was trained on (None for a file without its run directory, or a
    run that does not say); UserError when it names a dataset that is gone."""
    manifest_file = teacher_path.parent / "manifest.json"
    try:
        recorded = json.loads(manifest_file.read_text()).get("dataset")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None
    if not isinstance(recorded, str):
        return None
    if not Path(recorded).exists():
        raise UserError(
            f"{manifest_file}: the teacher was trained on {recorded}, which is not there any more; pass --data"
        )
    return Path(recorded)
