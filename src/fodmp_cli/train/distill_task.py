"""Consistency distillation's objective (the paper's Algorithm 1, with the endpoint term) as a training task."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from fodmp_cli.data.windows import within_episode_spread
from fodmp_cli.models.denoiser import TrajectoryDenoiser
from fodmp_cli.models.diffusion import karras_sigmas, ode_step, sampler_sigmas
from fodmp_cli.models.student import ConsistencyStudent
from fodmp_cli.recipe import DistillSection


def projected_parameter_noise(
    noise: torch.Tensor, basis: torch.Tensor, num_params: int, generator: torch.Generator
) -> torch.Tensor:
    """``theta[B, P] ~ N(0, I_P)`` whose first ``r`` coordinates are trajectory noise ``noise[B, T, D]`` in the
    decoder-range ``basis``; coordinates beyond the rank (more parameters than positions, e.g. B-spline) get fresh
    noise, which the student's network does not read."""
    flat = noise.reshape(noise.shape[0], -1)
    theta = flat @ basis.to(flat)
    extra = num_params - basis.shape[1]
    if extra:
        theta = torch.cat([theta, torch.randn(flat.shape[0], extra, generator=generator).to(flat)], dim=1)
    return theta


def pseudo_huber(diff: torch.Tensor) -> torch.Tensor:
    """Per-sample ``sqrt(|d|^2 + c^2) - c`` with ``c = 0.00054 sqrt(dim)`` (improved consistency training)."""
    flat = diff.reshape(diff.shape[0], -1)
    c = 0.00054 * math.sqrt(flat.shape[1])
    return torch.sqrt((flat**2).sum(dim=1) + c * c) - c


def distill_emas(cfg: DistillSection) -> dict[str, float]:
    """The EMAs distillation keeps besides the evaluation one: the target network phi^- (decay ``target_ema``), which
    only the consistency term reads, so ``consistency_weight: 0`` keeps none."""
    return {"target": cfg.target_ema} if cfg.consistency_weight > 0 else {}


class ConsistencyDistillationTask:
    """Algorithm 1 as a :class:`fodmp_cli.train.loop.TrainTask` (the target network is the loop's ``target`` EMA)."""

    def __init__(
        self,
        train_windows: Any,
        val_windows: Any,
        teacher: TrajectoryDenoiser,
        cfg: DistillSection,
        teacher_sampler: dict[str, Any] | None = None,
        endpoint_pool: dict[str, torch.Tensor] | None = None,
    ) -> None:
        self.train_windows = train_windows
        self.val_windows = val_windows
        self.teacher = teacher.eval().requires_grad_(False)
        self.cfg = cfg
        self.grid = torch.flip(karras_sigmas(cfg.sigma_max, cfg.sigma_min, cfg.grid_size, cfg.rho), [0])  # ascending
        # endpoint_weight: the teacher's own sampler (levels and solver, from its policy file) makes the plans.
        self.teacher_sampler = teacher_sampler
        self.teacher_sigmas = sampler_sigmas(teacher_sampler) if teacher_sampler is not None else None
        # endpoint_observations: normalized obs/y0/dy0 the endpoint term draws from instead of the batch's.
        self.endpoint_pool = endpoint_pool
        # The endpoint term's observation jitter: one std, or a multiple of each dimension's within-episode spread.
        self.obs_jitter = (
            cfg.endpoint_obs_noise * within_episode_spread(train_windows)
            if cfg.endpoint_obs_noise_scale == "motion"
            else torch.tensor(cfg.endpoint_obs_noise)
        )
        if cfg.endpoint_weight > 0 and teacher_sampler is None:
            raise ValueError("distill.endpoint_weight needs the teacher's sampler settings")

    def sample_batch(
        self, generator: torch.Generator, batch_size: int, device: torch.device
    ) -> dict[str, torch.Tensor]:
        index = torch.randint(len(self.train_windows), (batch_size,), generator=generator)
        if next(self.teacher.parameters()).device != device:
            self.teacher.to(device)  # the frozen teacher runs where the student trains
        batch = {k: v.to(device) for k, v in self.train_windows.select(index).items()}
        if self.endpoint_pool is not None:
            rows = torch.randint(len(self.endpoint_pool["obs"]), (batch_size,), generator=generator)
            batch.update({f"endpoint_{k}": v[rows].to(device) for k, v in self.endpoint_pool.items()})
        return batch

    def _teacher_denoise(self, batch: dict[str, torch.Tensor]) -> Any:
        return lambda x, s: self.teacher(x, batch["obs"], batch["y0"], batch["dy0"], s)

    def _teacher_params(
        self, student: ConsistencyStudent, x: torch.Tensor, batch: dict[str, torch.Tensor], sigma: torch.Tensor
    ) -> torch.Tensor:
        return student._denoised_params(self.teacher.net, x, batch["obs"], batch["y0"], batch["dy0"], sigma)

    def _teacher_ode(
        self, batch: dict[str, torch.Tensor], x: torch.Tensor, t_from: torch.Tensor, t_to: torch.Tensor
    ) -> torch.Tensor:
        """The frozen teacher's ODE from ``t_from`` to ``t_to``: one step (Algorithm 1), or ``teacher_substeps``
        steps evenly spaced in log sigma."""
        denoise, substeps = self._teacher_denoise(batch), self.cfg.experimental.teacher_substeps
        ratio = t_to / t_from
        for j in range(substeps):
            start, end = t_from * ratio ** (j / substeps), t_from * ratio ** ((j + 1) / substeps)
            x = ode_step(denoise, x, start, t_to if j == substeps - 1 else end, self.cfg.teacher_solver)
        return x

    def _teacher_plan(self, batch: dict[str, torch.Tensor], noise: torch.Tensor) -> torch.Tensor:
        """The frozen teacher's plan (positions) from unit trajectory noise, with its own multi-step sampler."""
        assert self.teacher_sampler is not None and self.teacher_sigmas is not None
        solver = self.teacher_sampler["solver"]
        params = self.teacher.sample(batch["obs"], batch["y0"], batch["dy0"], self.teacher_sigmas, solver, noise=noise)
        return self.teacher.decode(params, batch["y0"], batch["dy0"])[0]

    def _top_input(
        self, student: ConsistencyStudent, noise: torch.Tensor, num_params: int, generator: torch.Generator
    ) -> torch.Tensor:
        """What the student reads at sigma_max for unit trajectory noise ``noise``: the noisy trajectory itself
        (variant trajectory) or the noise's coordinates in the decoder's range (noise_projection)."""
        if self.cfg.experimental.variant == "trajectory":
            return noise * self.cfg.sigma_max
        if student.top_noise_basis is None:
            raise ValueError("paper_top_input noise_projection needs a student built with its basis")
        return projected_parameter_noise(noise, student.top_noise_basis, num_params, generator)

    def _distance(
        self, student: ConsistencyStudent, pred: torch.Tensor, target: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor
    ) -> torch.Tensor:
        """Per-sample distance between two parameter batches, in the recipe's space."""
        if self.cfg.experimental.distance_space == "trajectory":
            return self._per_sample(student.decode(pred, y0, dy0)[0] - student.decode(target, y0, dy0)[0])
        return self._per_sample(pred - target)

    def _plan_distance(
        self, student: ConsistencyStudent, pred: torch.Tensor, plan: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor
    ) -> torch.Tensor:
        """Per-sample distance of predicted parameters to a teacher plan given as positions."""
        if self.cfg.experimental.distance_space == "trajectory":
            return self._per_sample(student.decode(pred, y0, dy0)[0] - plan)
        return self._per_sample(pred - self.teacher.decoder.fit(plan, y0, dy0))

    def _per_sample(self, diff: torch.Tensor) -> torch.Tensor:
        """The recipe's distance of each sample's difference ``diff[B, ...]`` from zero."""
        return pseudo_huber(diff) if self.cfg.distance == "pseudo_huber" else (diff.reshape(len(diff), -1) ** 2).mean(1)

    def _consistency_loss(
        self, model: nn.Module, target_net: nn.Module, batch: dict[str, torch.Tensor], generator: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]:
        cfg = self.cfg
        traj, obs, y0, dy0 = batch["traj"], batch["obs"], batch["y0"], batch["dy0"]
        batch_size, k = traj.shape[0], cfg.skip
        student = model.module if hasattr(model, "module") else model
        grid = self.grid.to(traj.device, traj.dtype)
        n = torch.randint(0, cfg.grid_size - k, (batch_size,), generator=generator).to(traj.device)
        t_n, t_nk = grid[n], grid[n + k]
        noise = torch.randn(traj.shape, generator=generator).to(traj.device)
        tau_nk = traj + t_nk.view(-1, 1, 1) * noise
        with torch.no_grad():
            tau_hat_n = self._teacher_ode(batch, tau_nk, t_nk, t_n)
            if cfg.experimental.variant == "trajectory":
                student_in, target_in = tau_nk, tau_hat_n
            else:
                student_in = self._teacher_params(student, tau_nk, batch, t_nk)
                target_in = self._teacher_params(student, tau_hat_n, batch, t_n)
                if cfg.experimental.top_input in ("inference_noise", "noise_projection"):
                    # At the top level the student reads what one-step inference feeds it, theta_T ~ N(0, I).
                    # inference_noise draws it independently of tau_T, so the student can only learn the
                    # teacher's mean endpoint for the observation. noise_projection takes the coordinates of
                    # tau_T's own noise in an orthonormal basis of the decoder's range: still exactly N(0, I),
                    # but it is the part of the noise that decides where the teacher's ODE ends, so the student
                    # learns the teacher's noise-to-plan map and keeps its modes.
                    top = (n + k == cfg.grid_size - 1).view(-1, 1)
                    if cfg.experimental.top_input == "noise_projection":
                        theta_t = self._top_input(student, noise, student_in.shape[1], generator)
                    else:
                        theta_t = torch.randn(student_in.shape, generator=generator).to(student_in)
                    student_in = torch.where(top, theta_t, student_in)
            target = target_net(target_in, obs, y0, dy0, t_n)
        weight = 1.0 / (t_nk - t_n) if cfg.experimental.weighting == "inverse_step" else torch.ones_like(t_n)
        if cfg.endpoint_weight <= 0:
            pred = model(student_in, obs, y0, dy0, t_nk)
            return (weight * self._distance(student, pred, target, y0, dy0)).mean(), {}
        # Endpoint term: the same observations with fresh noise z, the student at sigma_max against the teacher's
        # full sampler from z. One forward over both halves (DDP all-reduces once per step).
        end, end_in, plan = self._endpoint_inputs(student, batch, generator)
        top_sigma = torch.full_like(t_nk, cfg.sigma_max)
        both = model(
            torch.cat([student_in, end_in]),
            torch.cat([obs, end["obs"]]),
            torch.cat([y0, end["y0"]]),
            torch.cat([dy0, end["dy0"]]),
            torch.cat([t_nk, top_sigma]),
        )
        pred, end_pred = both[:batch_size], both[batch_size:]
        consistency = (weight * self._distance(student, pred, target, y0, dy0)).mean()
        endpoint = self._plan_distance(student, end_pred, plan, end["y0"], end["dy0"]).mean()
        metrics = {"consistency_loss": float(consistency.detach()), "endpoint_loss": float(endpoint.detach())}
        return cfg.consistency_weight * consistency + cfg.endpoint_weight * endpoint, metrics

    def _endpoint_inputs(
        self, student: ConsistencyStudent, batch: dict[str, torch.Tensor], generator: torch.Generator
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        """The endpoint term's observations (the batch's, or the pool's, jittered as the recipe says), the student's
        top-level input for fresh unit trajectory noise z, and the frozen teacher's plan (positions) from z."""
        cfg, traj = self.cfg, batch["traj"]
        end_noise = torch.randn(traj.shape, generator=generator).to(traj.device)
        end = {k: batch.get(f"endpoint_{k}", batch[k]) for k in ("obs", "y0", "dy0")}
        if cfg.endpoint_obs_noise > 0:
            jitter = torch.randn(batch["obs"].shape, generator=generator).to(batch["obs"])
            end["obs"] = end["obs"] + self.obs_jitter.to(jitter) * jitter
        with torch.no_grad():
            plan = self._teacher_plan(end, end_noise)
            end_in = self._top_input(student, end_noise, student.decoder.num_params, generator)
        return end, end_in, plan

    def _endpoint_only_loss(
        self, model: nn.Module, batch: dict[str, torch.Tensor], generator: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """``consistency_weight: 0``: the endpoint term alone, the student's one-call plan from z against the
        teacher's sampler from z. No grid level is drawn and no consistency target made: only the top level, the
        one one-step inference reads, is fitted."""
        student = model.module if hasattr(model, "module") else model
        end, end_in, plan = self._endpoint_inputs(student, batch, generator)
        top_sigma = torch.full((len(end_in),), self.cfg.sigma_max, dtype=end_in.dtype, device=end_in.device)
        end_pred = model(end_in, end["obs"], end["y0"], end["dy0"], top_sigma)
        endpoint = self._plan_distance(student, end_pred, plan, end["y0"], end["dy0"]).mean()
        # No consistency_loss entry: the term is not computed, and a 0 would read as a perfect fit.
        return self.cfg.endpoint_weight * endpoint, {"endpoint_loss": float(endpoint.detach())}

    def loss(self, model, batch, emas, generator):
        if self.cfg.consistency_weight <= 0:
            return self._endpoint_only_loss(model, batch, generator)
        if "target" not in emas:
            raise ValueError("the consistency term needs the target network phi^- (the loop's 'target' EMA)")
        return self._consistency_loss(model, emas["target"], batch, generator)

    @torch.no_grad()
    def validation_loss(self, model: nn.Module, generator: torch.Generator, device: torch.device) -> float | None:
        """One-step student error against the clean validation trajectories (normalized units, RMS)."""
        if self.val_windows is None:
            return None
        fixed = torch.Generator().manual_seed(12345)
        n = min(len(self.val_windows), 1024)
        index = torch.randperm(len(self.val_windows), generator=fixed)[:n]
        batch = {k: v.to(device) for k, v in self.val_windows.select(index).items()}
        student = model.module if hasattr(model, "module") else model
        sampler = {"steps": 1, "grid_size": self.cfg.grid_size, "noise": self.cfg.experimental.inference_noise}
        params = student.plan_params(batch["obs"], batch["y0"], batch["dy0"], sampler, fixed)
        pos, _ = student.decode(params, batch["y0"], batch["dy0"])
        return float(torch.sqrt(((pos - batch["traj"]) ** 2).mean()))
