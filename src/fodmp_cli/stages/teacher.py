"""``fodmp train-teacher``: the MPD teacher (and, with the chunk decoder, the Diffusion Policy baseline).

The objective is MPD's: noise the clean future trajectory, denoise it through the parameter network and
decoder, and regress the clean trajectory (unweighted MSE with ``mpd`` preconditioning; EDM's weighting for
the raw chunk baseline).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from fodmp_cli.artifacts import atomic_write_json, check_output_path, manifest, writing
from fodmp_cli.errors import UserError
from fodmp_cli.memory import require_memory
from fodmp_cli.models.denoiser import build_denoiser
from fodmp_cli.models.sizing import training_bytes
from fodmp_cli.recipe import Recipe
from fodmp_cli.runtime.policy_file import save_policy
from fodmp_cli.stages.metadata import policy_meta, teacher_model_meta
from fodmp_cli.train.data import load_training_data
from fodmp_cli.train.loop import train, train_settings
from fodmp_cli.train.teacher_task import DenoisingTask

if TYPE_CHECKING:
    pass


def train_teacher(
    recipe: Recipe,
    data_path: Path | None = None,
    out: Path | None = None,
    steps: int | None = None,
    resume: bool = False,
    device: str = "auto",
    quiet: bool = False,
    stage: str = "train-teacher",
) -> dict[str, Any]:
    """Train ``recipe.teacher``; ``stage`` names it in the manifest (``train-init-teacher`` for a student's
    starting point, :meth:`Recipe.init_teacher_recipe`)."""

    cfg = recipe.teacher
    store = data_path or recipe.path(recipe.data.path)
    run_dir = out or recipe.path(cfg.run_dir)
    check_output_path(run_dir, "--out" if out is not None else "teacher.run_dir", "directory")
    started = time.time()
    data = load_training_data(recipe, store)
    obs_dim = data.train.obs.shape[-1]
    model_meta = teacher_model_meta(recipe, data.spec, obs_dim)
    network = cfg.network
    require_memory(
        training_bytes(model_meta, cfg.batch_size),
        f"training teacher.network ({network.kind}, width {network.width}, depth {network.depth}) at "
        f"teacher.batch_size {cfg.batch_size}",
    )
    torch.manual_seed(recipe.seed)  # network initialisation is part of the recipe's reproducibility
    model = build_denoiser(model_meta)
    settings = train_settings(cfg, steps, recipe.seed)
    task = DenoisingTask(data, cfg.train_sigma_mean, cfg.train_sigma_std, cfg.obs_noise)
    try:
        with writing(run_dir, "the teacher run"):
            result = train(
                model, task, settings, run_dir, resume=resume, device=device, quiet=quiet, description="train-teacher"
            )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if not _is_rank_zero():
        return {}
    sampler = {
        "solver": cfg.sampler,
        "steps": cfg.sampler_steps,
        "sigma_min": cfg.sigma_min,
        "sigma_max": cfg.sigma_max,
        "schedule": "geometric",
    }
    meta = policy_meta(
        recipe,
        data.spec,
        "teacher",
        model_meta,
        sampler,
        {
            "dataset_sha256": data.dataset_sha256,
            "train_steps": result.steps,
            "dataset_seeds": data.dataset_seeds,
            "eval_defaults": recipe.eval.model_dump(),
            "success_definition": data.spec.metadata.get("success_definition"),
        },
    )
    tensors = {f"model.{k}": v for k, v in result.ema.state_dict().items()}
    tensors.update(data.normalizer.state_tensors())
    with writing(run_dir, "the teacher's policy file"):
        save_policy(run_dir / "policy.safetensors", tensors, meta)
    summary = {
        "stage": "train-teacher",
        "method": meta["method"],
        "run_dir": str(run_dir),
        "policy": str(run_dir / "policy.safetensors"),
        "dataset": str(store),
        "train_episodes": len(data.train_episodes),
        "val_episodes": len(data.val_episodes),
        "train_windows": len(data.train),
        "steps": result.steps,
        "final_loss": result.final_loss,
        "samples_per_second": result.samples_per_second,
        "world_size": result.world_size,
        "resumed_from": result.resumed_from,
        "seconds": time.time() - started,
    }
    # The dataset as an absolute path: `fodmp distill --teacher RUN` finds it from any directory.
    with writing(run_dir, "the teacher's manifest"):
        atomic_write_json(
            run_dir / "manifest.json",
            manifest(
                recipe.resolved(),
                stage=stage,
                dataset=str(Path(store).resolve()),
                dataset_sha256=data.dataset_sha256,
                summary=summary,
            ),
        )
    return summary


def _is_rank_zero() -> bool:
    # torchrun sets RANK; the process group may already be torn down when the stage writes its outputs.
    return int(os.environ.get("RANK", "0")) == 0
