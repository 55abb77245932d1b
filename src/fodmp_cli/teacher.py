"""``fodmp train-teacher``: the MPD teacher (and, with the chunk decoder, the Diffusion Policy baseline).

The objective is MPD's: noise the clean future trajectory, denoise it through the parameter network and
decoder, and regress the clean trajectory (unweighted MSE with ``mpd`` preconditioning; EDM's weighting for
the raw chunk baseline).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from fodmp_cli import registry
from fodmp_cli.api import EnvPlugin, EnvSpec
from fodmp_cli.artifacts import atomic_write_json, manifest, save_policy, tree_sha256
from fodmp_cli.data.episodes import episode_arrays, fit_normalizer, normalize_episode
from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.data.windows import Windows, build_windows, split_episodes
from fodmp_cli.denoiser import TrajectoryDenoiser, build_denoiser
from fodmp_cli.diffusion import sample_training_sigma
from fodmp_cli.errors import UserError
from fodmp_cli.recipe import DistillSection, Recipe, TeacherSection

if TYPE_CHECKING:
    from fodmp_cli.train import TrainSettings


def method_name(kind: str, decoder: str) -> str:
    """The paper's names for the four trainer x decoder combinations."""
    if kind == "teacher":
        return "dp" if decoder == "chunk" else "mpd" if decoder == "prodmp" else f"mpd-{decoder}"
    return "manicm" if decoder == "chunk" else "fodmp" if decoder == "prodmp" else f"fodmp-{decoder}"


@dataclass
class TrainingData:
    train: Windows
    val: Windows | None
    normalizer: Normalizer
    spec: EnvSpec
    plugin: EnvPlugin
    train_episodes: list[int]
    val_episodes: list[int]
    dataset_sha256: str
    dataset_seeds: list[int]


def load_training_data(recipe: Recipe, store_path: Path, normalizer: Normalizer | None = None) -> TrainingData:
    """Read the dataset, split by episode, normalize with training statistics and cut windows."""
    from fodmp_cli.data.replay_buffer import ReplayBuffer

    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    if plugin.suite():
        raise UserError(
            f"recipe {recipe.name!r} names a suite of tasks; training and distillation take one task per recipe "
            "(collect the suite at once, then train each task's own recipe)"
        )
    if not store_path.exists():
        raise UserError(f"{store_path}: dataset not found; run `fodmp collect` first or pass --data")
    try:
        buffer = ReplayBuffer.open(store_path)
    except ValueError as exc:
        raise UserError(f"{store_path}: {exc}") from None
    stored_env = (buffer.attrs or {}).get("env", {})
    stored_name = stored_env.get("name") if isinstance(stored_env, dict) else None
    if stored_name is not None and stored_name != recipe.env.name:
        raise UserError(
            f"{store_path}: dataset was collected with env {stored_name!r}, the recipe names {recipe.env.name!r}"
        )
    spec = plugin.spec()
    try:
        episodes = [episode_arrays(buffer.episode(i), plugin, spec) for i in range(buffer.n_episodes)]
    except ValueError as exc:
        raise UserError(f"{store_path}: {exc}") from None
    train_idx, val_idx = split_episodes(len(episodes), recipe.data.val_fraction, recipe.seed)
    if normalizer is None:
        normalizer = fit_normalizer([episodes[i] for i in train_idx])

    def windows(indices: list[int]) -> Windows:
        eps = [normalize_episode(episodes[i], normalizer) for i in indices]
        return build_windows(eps, recipe.horizon.obs, recipe.horizon.pred, spec.control_dt)

    return TrainingData(
        train=windows(train_idx),
        val=windows(val_idx) if val_idx else None,
        normalizer=normalizer,
        spec=spec,
        plugin=plugin,
        train_episodes=train_idx,
        val_episodes=val_idx,
        dataset_sha256=tree_sha256(store_path),
        dataset_seeds=[int(s) for s in buffer.episode_seeds] if buffer.episode_seeds is not None else [],
    )


class DenoisingTask:
    """MPD's training objective, as a :class:`fodmp_cli.train.TrainTask`."""

    def __init__(self, data: TrainingData, sigma_mean: float, sigma_std: float, obs_noise: float = 0.0) -> None:
        self.data = data
        self.sigma_mean = sigma_mean
        self.sigma_std = sigma_std
        self.obs_noise = obs_noise

    def sample_batch(
        self, generator: torch.Generator, batch_size: int, device: torch.device
    ) -> dict[str, torch.Tensor]:
        index = torch.randint(len(self.data.train), (batch_size,), generator=generator)
        batch = self.data.train.select(index)
        if self.obs_noise > 0:
            # Drawn from the loop's generator, so a resumed run sees the same jitter it would have seen.
            batch["obs"] = batch["obs"] + self.obs_noise * torch.randn(batch["obs"].shape, generator=generator)
        return {k: v.to(device) for k, v in batch.items()}

    def _loss(self, model: torch.nn.Module, batch: dict[str, torch.Tensor], generator: torch.Generator) -> torch.Tensor:
        traj = batch["traj"]
        sigma = sample_training_sigma(generator, traj.shape[0], self.sigma_mean, self.sigma_std, traj.device)
        noise = torch.randn(traj.shape, generator=generator).to(traj.device)
        noisy = traj + sigma.view(-1, 1, 1) * noise
        denoised = model(noisy, batch["obs"], batch["y0"], batch["dy0"], sigma)
        weight = _unwrap(model).precond.loss_weight(sigma).view(-1, 1, 1)
        return (weight * (denoised - traj) ** 2).mean()

    def loss(self, model, batch, emas, generator):
        loss = self._loss(model, batch, generator)
        return loss, {}

    @torch.no_grad()
    def validation_loss(self, model: torch.nn.Module, generator: torch.Generator, device: torch.device) -> float | None:
        if self.data.val is None:
            return None
        # A fixed generator makes validation losses comparable across evaluations.
        fixed = torch.Generator().manual_seed(12345)
        n = min(len(self.data.val), 2048)
        index = torch.randperm(len(self.data.val), generator=fixed)[:n]
        batch = {k: v.to(device) for k, v in self.data.val.select(index).items()}
        return float(self._loss(model, batch, fixed))


def _unwrap(model: torch.nn.Module) -> TrajectoryDenoiser:
    return model.module if hasattr(model, "module") else model  # DDP wraps the model


def teacher_model_meta(recipe: Recipe, spec: EnvSpec, obs_dim: int) -> dict[str, Any]:
    net = recipe.teacher.network.model_dump()
    return {
        "decoder": {"name": recipe.decoder.name, "config": recipe.decoder_config.model_dump(mode="json")},
        "grid": {"dt": spec.control_dt, "steps": recipe.horizon.pred},
        "dof": spec.action_mapping.trajectory_dim,
        "obs_steps": recipe.horizon.obs,
        "obs_dim": obs_dim,
        "network": net,
        "precond": {
            "kind": "edm" if recipe.decoder.name == "chunk" else "mpd",
            "sigma_data": recipe.teacher.sigma_data,
        },
    }


def policy_meta(
    recipe: Recipe, spec: EnvSpec, kind: str, model_meta: dict[str, Any], sampler: dict[str, Any], extra: dict[str, Any]
) -> dict[str, Any]:
    """Metadata that lets a policy file plan with no recipe and no run directory."""
    mapping = spec.action_mapping
    return {
        "kind": kind,
        "method": method_name(kind, recipe.decoder.name),
        "recipe_name": recipe.name,
        "env": {"name": recipe.env.name, "config": recipe.env_config.model_dump(mode="json"), "gym_id": spec.gym_id},
        "control_dt": spec.control_dt,
        "obs_key": spec.obs_key,
        "action_mapping": {
            "trajectory": mapping.trajectory,
            "trajectory_dim": mapping.trajectory_dim,
            "command": mapping.command,
            "initial_state": mapping.initial_state,
        },
        "horizon": recipe.horizon.model_dump(),
        "model": model_meta,
        "sampler": sampler,
        **extra,
    }


def train_settings(
    cfg: TeacherSection | DistillSection, steps: int | None, seed: int, extra_emas: dict[str, float] | None = None
) -> TrainSettings:
    """The training loop's settings from a teacher or distill recipe section (``steps`` overrides)."""
    from fodmp_cli.train import TrainSettings

    return TrainSettings(
        steps=steps or cfg.steps,
        batch_size=cfg.batch_size,
        lr=cfg.optim.lr,
        betas=tuple(cfg.optim.betas),
        weight_decay=cfg.optim.weight_decay,
        warmup_steps=cfg.optim.warmup_steps,
        grad_clip=cfg.optim.grad_clip,
        ema_decay=cfg.ema_decay,
        checkpoint_every=cfg.checkpoint_every,
        val_every=cfg.checkpoint_every,
        seed=seed,
        extra_emas=extra_emas or {},
    )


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
    from fodmp_cli.train import train

    cfg = recipe.teacher
    store = data_path or recipe.path(recipe.data.path)
    run_dir = out or recipe.path(cfg.run_dir)
    started = time.time()
    data = load_training_data(recipe, store)
    obs_dim = data.train.obs.shape[-1]
    model_meta = teacher_model_meta(recipe, data.spec, obs_dim)
    torch.manual_seed(recipe.seed)  # network initialisation is part of the recipe's reproducibility
    model = build_denoiser(model_meta)
    settings = train_settings(cfg, steps, recipe.seed)
    task = DenoisingTask(data, cfg.train_sigma_mean, cfg.train_sigma_std, cfg.obs_noise)
    try:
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
    atomic_write_json(
        run_dir / "manifest.json",
        manifest(
            recipe.resolved(),
            stage=stage,
            dataset=str(store),
            dataset_sha256=data.dataset_sha256,
            summary=summary,
        ),
    )
    return summary


def _is_rank_zero() -> bool:
    # torchrun sets RANK; the process group may already be torn down when the stage writes its outputs.
    return int(os.environ.get("RANK", "0")) == 0
