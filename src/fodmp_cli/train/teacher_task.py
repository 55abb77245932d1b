"""MPD's denoising objective (and, with the chunk decoder, Diffusion Policy's) as a training task."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from fodmp_cli.models.denoiser import TrajectoryDenoiser
from fodmp_cli.models.diffusion import sample_training_sigma
from fodmp_cli.train.data import TrainingData

if TYPE_CHECKING:
    pass


class DenoisingTask:
    """MPD's training objective, as a :class:`fodmp_cli.train.loop.TrainTask`."""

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
