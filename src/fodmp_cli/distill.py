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

import copy
import functools
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fodmp_cli.api import Decoder
from fodmp_cli.artifacts import atomic_write_json, load_policy_tensors, manifest, read_policy_metadata, save_policy
from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.denoiser import TrajectoryDenoiser, build_denoiser
from fodmp_cli.diffusion import Level, Preconditioning, karras_sigmas, ode_step, sampler_sigmas
from fodmp_cli.errors import UserError
from fodmp_cli.nets import NetShapes
from fodmp_cli.pipeline import init_teacher_staleness
from fodmp_cli.recipe import DistillSection, Recipe


class ConsistencyStudent(nn.Module):
    def __init__(
        self,
        net: nn.Module,
        decoder: Decoder,
        precond: Preconditioning,
        shapes: NetShapes,
        *,
        variant: str,
        parametrization: str,
        sigma_min: float,
        sigma_max: float,
        sigma_data: float,
        teacher_net: nn.Module | None = None,
        top_noise_projection: bool = False,
    ) -> None:
        super().__init__()
        self.net = net
        self.decoder = decoder
        self.precond = precond
        self.shapes = shapes
        self.variant = variant
        self.parametrization = parametrization
        self.sigma_min = sigma_min
        self.sigma_max = sigma_max
        self.sigma_data = sigma_data
        # Only variant paper with teacher_estimate inference carries the (frozen) teacher network.
        self.teacher_net = teacher_net
        if teacher_net is not None:
            teacher_net.requires_grad_(False).eval()
        # paper_top_input noise_projection: at sigma_max the student's network reads parameter noise as the
        # trajectory noise it stands for, sigma_max Q theta[:r] (see decoder_noise_basis). Stored with the weights:
        # Q is not unique (repeated singular values), and the network learned its c_skip term for this one; a file
        # that has it is also refused, not misread, by a reader that does not know the option.
        self.top_noise_basis: torch.Tensor | None
        self.register_buffer("top_noise_basis", decoder_noise_basis(decoder) if top_noise_projection else None)

    def train(self, mode: bool = True) -> ConsistencyStudent:
        super().train(mode)
        # The carried teacher is frozen: its estimate is the deterministic network's (no dropout draw) in whatever
        # mode a training loop, DDP or a caller puts the student.
        if self.teacher_net is not None:
            self.teacher_net.eval()
        return self

    # -- pieces ---------------------------------------------------------------------------------------
    def decode(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.decoder.decode(params, y0, dy0)

    def consistency_coefficients(self, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sd2 = self.sigma_data**2
        c_skip = sd2 / ((sigma - self.sigma_min) ** 2 + sd2)
        if self.parametrization == "teacher_init":
            return c_skip, 1.0 - c_skip
        return c_skip, (sigma - self.sigma_min) * self.sigma_data / torch.sqrt(sigma**2 + sd2)

    def scalar_consistency_coefficients(self, sigma: float) -> tuple[float, float]:
        """:meth:`consistency_coefficients` at one level for the whole batch, as floats (planning)."""
        sd2 = self.sigma_data**2
        c_skip = sd2 / ((sigma - self.sigma_min) ** 2 + sd2)
        if self.parametrization == "teacher_init":
            return c_skip, 1.0 - c_skip
        return c_skip, (sigma - self.sigma_min) * self.sigma_data / math.sqrt(sigma**2 + sd2)

    def _state(self, y0: torch.Tensor, dy0: torch.Tensor) -> torch.Tensor:
        return torch.cat([y0, dy0 * self.decoder.grid.dt], dim=-1)

    def _denoised_params(
        self, net: nn.Module, x: torch.Tensor, obs: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor, sigma: Level
    ) -> torch.Tensor:
        """Parameters of the teacher-form denoiser ``D(x, sigma)`` computed with network ``net``; ``sigma`` is
        ``[B]`` or one float for the whole batch."""
        c_skip, c_out, c_in, c_noise = self.precond.broadcast_coefficients(sigma, x)
        params = net(x * c_in, obs, self._state(y0, dy0), c_noise)
        if self.precond.kind == "mpd":
            return params  # c_skip = 0: the denoised trajectory is decode(params) itself
        pos, _ = self.decode(params, y0, dy0)
        return self.decoder.fit(c_skip * x + c_out * pos, y0, dy0)

    def forward(
        self, inp: torch.Tensor, obs: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor, sigma: Level
    ) -> torch.Tensor:
        """``f(inp, sigma) -> params[B, P]``; ``inp`` is a trajectory (variant trajectory) or parameters (paper);
        ``sigma`` is ``[B]`` or one float for the whole batch."""
        if self.variant == "trajectory":
            x, base = inp, self.decoder.fit(inp, y0, dy0)
        else:
            x, base = self._paper_input_trajectory(inp, y0, dy0, sigma), inp
        est = self._denoised_params(self.net, x, obs, y0, dy0, sigma)
        if isinstance(sigma, float):
            c_skip, c_out = self.scalar_consistency_coefficients(sigma)
            return c_skip * base + c_out * est
        c_skip, c_out = self.consistency_coefficients(sigma)
        return c_skip.view(-1, 1) * base + c_out.view(-1, 1) * est

    def _paper_input_trajectory(
        self, inp: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor, sigma: Level
    ) -> torch.Tensor:
        """The trajectory the network reads for parameters ``inp``: their decoding, except top-level parameter
        noise under noise_projection, which is read as the trajectory noise it stands for."""
        basis = self.top_noise_basis
        top_level = self.sigma_max * (1 - 1e-6)  # the grid's top level, rounded to float32 or not
        if basis is None or (isinstance(sigma, float) and sigma < top_level):
            return self.decode(inp, y0, dy0)[0]
        noise = (inp[:, : basis.shape[1]] @ basis.T * self.sigma_max).view(-1, self.shapes.pred_steps, self.shapes.dof)
        if isinstance(sigma, float):
            return noise
        top = (sigma >= top_level).view(-1, 1, 1)
        return torch.where(top, noise, self.decode(inp, y0, dy0)[0])

    def teacher_params(
        self, x: torch.Tensor, obs: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor, sigma: Level
    ) -> torch.Tensor:
        if self.teacher_net is None:
            raise RuntimeError("this student carries no teacher network")
        return self._denoised_params(self.teacher_net, x, obs, y0, dy0, sigma)

    # -- inference ------------------------------------------------------------------------------------
    @functools.lru_cache(maxsize=8)  # noqa: B019 - a handful of (steps, grid) pairs per student, on the hot path
    def sampling_sigmas(self, steps: int, grid_size: int, rho: float = 7.0) -> tuple[float, ...]:
        """``steps`` levels of the training grid, from sigma_max down (rho 7 for files that do not record it)."""
        grid = karras_sigmas(self.sigma_max, self.sigma_min, grid_size, rho)
        index = torch.linspace(0, grid_size - 1, steps + 1).round().long()[:-1]
        return tuple(float(grid[i]) for i in index)

    @torch.no_grad()
    def plan_params(
        self,
        obs: torch.Tensor,
        y0: torch.Tensor,
        dy0: torch.Tensor,
        sampler: dict[str, Any],
        generator: torch.Generator,
    ) -> torch.Tensor:
        batch = obs.shape[0]
        sigmas = self.sampling_sigmas(int(sampler["steps"]), int(sampler["grid_size"]), float(sampler.get("rho", 7.0)))

        def noise(shape: tuple[int, ...]) -> torch.Tensor:
            return torch.randn(shape, generator=generator).to(obs.device, obs.dtype)

        traj_shape = (batch, self.shapes.pred_steps, self.shapes.dof)
        params: torch.Tensor | None = None
        paper_noise = self.variant == "paper" and sampler.get("noise") != "teacher_estimate"
        for i, s in enumerate(sigmas):
            if i == 0:
                # The paper's one-step student reads parameter noise only: no trajectory noise to draw.
                x = None if paper_noise else noise(traj_shape) * s
            else:
                # Multistep consistency sampling: re-noise the current clean estimate to level s.
                clean, _ = self.decode(params, y0, dy0)
                x = clean + math.sqrt(max(s**2 - self.sigma_min**2, 0.0)) * noise(traj_shape)
            if self.variant == "trajectory":
                inp = x
            elif sampler.get("noise") == "teacher_estimate":
                inp = self.teacher_params(x, obs, y0, dy0, s)
            else:
                inp = noise((batch, self.decoder.num_params))  # the paper's theta_T ~ N(0, I)
            params = self(inp, obs, y0, dy0, s)  # one float level: the fast path
        assert params is not None
        return params


def student_model_meta(teacher_model: dict[str, Any], cfg: DistillSection, sigma_data: float) -> dict[str, Any]:
    """The teacher's model block with the student's settings; ``network`` is the student's own where
    ``distill.network`` names one, and ``student.teacher_network`` the teacher's (for a carried teacher)."""
    return {
        **teacher_model,
        "network": cfg.network.model_dump() if cfg.network is not None else teacher_model["network"],
        "student": {
            "teacher_network": teacher_model["network"],
            "own_network": cfg.network is not None,
            "variant": cfg.variant,
            "parametrization": cfg.parametrization,
            "sigma_min": cfg.sigma_min,
            "sigma_max": cfg.sigma_max,
            "sigma_data": sigma_data,
            "carries_teacher": cfg.variant == "paper" and cfg.paper_inference_noise == "teacher_estimate",
            "top_noise_projection": cfg.variant == "paper" and cfg.top_input == "noise_projection",
        },
    }


def build_student(model_meta: dict[str, Any]) -> ConsistencyStudent:
    teacher_like = build_denoiser(model_meta)
    s = model_meta["student"]
    teacher_net = None
    if s.get("carries_teacher"):
        # Files from before distill.network have no teacher_network: their student's network is the teacher's.
        teacher_network = s.get("teacher_network", model_meta["network"])
        teacher_net = build_denoiser({**model_meta, "network": teacher_network}).net
    return ConsistencyStudent(
        teacher_like.net,
        teacher_like.decoder,
        teacher_like.precond,
        teacher_like.shapes,
        variant=s["variant"],
        parametrization=s["parametrization"],
        sigma_min=float(s["sigma_min"]),
        sigma_max=float(s["sigma_max"]),
        sigma_data=float(s["sigma_data"]),
        teacher_net=teacher_net,
        top_noise_projection=bool(s.get("top_noise_projection", False)),
    )


def decoder_noise_basis(decoder: Decoder) -> torch.Tensor:
    """``Q[T*D, r]``: an orthonormal basis of the positions a (linear) decoder can produce from its parameters.

    ``r`` is the rank of the parameters-to-positions map, at most ``P``. ``Q^T z`` of trajectory noise
    ``z ~ N(0, I)`` is exactly ``N(0, I_r)``, the part of ``z`` in the decoder's range (see
    :func:`projected_parameter_noise`).
    """
    params = decoder.num_params
    exact = copy.deepcopy(decoder).to(torch.float64)  # the bases are ill-conditioned; span them in float64
    zeros = torch.zeros(params, decoder.dof, dtype=torch.float64)
    columns = exact.decode(torch.eye(params, dtype=torch.float64), zeros, zeros)[0].reshape(params, -1).T
    u, singular, _ = torch.linalg.svd(columns, full_matrices=False)
    rank = int((singular > singular[0] * 1e-10).sum())
    return u[:, :rank].float()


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
    """Algorithm 1 as a :class:`fodmp_cli.train.TrainTask` (the target network is the loop's ``target`` EMA)."""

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
        denoise, substeps = self._teacher_denoise(batch), self.cfg.teacher_substeps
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
        if self.cfg.variant == "trajectory":
            return noise * self.cfg.sigma_max
        if student.top_noise_basis is None:
            raise ValueError("paper_top_input noise_projection needs a student built with its basis")
        return projected_parameter_noise(noise, student.top_noise_basis, num_params, generator)

    def _distance(
        self, student: ConsistencyStudent, pred: torch.Tensor, target: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor
    ) -> torch.Tensor:
        """Per-sample distance between two parameter batches, in the recipe's space."""
        if self.cfg.distance_space == "trajectory":
            return self._per_sample(student.decode(pred, y0, dy0)[0] - student.decode(target, y0, dy0)[0])
        return self._per_sample(pred - target)

    def _plan_distance(
        self, student: ConsistencyStudent, pred: torch.Tensor, plan: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor
    ) -> torch.Tensor:
        """Per-sample distance of predicted parameters to a teacher plan given as positions."""
        if self.cfg.distance_space == "trajectory":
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
            if cfg.variant == "trajectory":
                student_in, target_in = tau_nk, tau_hat_n
            else:
                student_in = self._teacher_params(student, tau_nk, batch, t_nk)
                target_in = self._teacher_params(student, tau_hat_n, batch, t_n)
                if cfg.top_input in ("inference_noise", "noise_projection"):
                    # At the top level the student reads what one-step inference feeds it, theta_T ~ N(0, I).
                    # inference_noise draws it independently of tau_T, so the student can only learn the
                    # teacher's mean endpoint for the observation. noise_projection takes the coordinates of
                    # tau_T's own noise in an orthonormal basis of the decoder's range: still exactly N(0, I),
                    # but it is the part of the noise that decides where the teacher's ODE ends, so the student
                    # learns the teacher's noise-to-plan map and keeps its modes.
                    top = (n + k == cfg.grid_size - 1).view(-1, 1)
                    if cfg.top_input == "noise_projection":
                        theta_t = self._top_input(student, noise, student_in.shape[1], generator)
                    else:
                        theta_t = torch.randn(student_in.shape, generator=generator).to(student_in)
                    student_in = torch.where(top, theta_t, student_in)
            target = target_net(target_in, obs, y0, dy0, t_n)
        weight = 1.0 / (t_nk - t_n) if cfg.weighting == "inverse_step" else torch.ones_like(t_n)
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
            end["obs"] = end["obs"] + cfg.endpoint_obs_noise * jitter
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
        sampler = {"steps": 1, "grid_size": self.cfg.grid_size, "noise": _noise_name(self.cfg)}
        params = student.plan_params(batch["obs"], batch["y0"], batch["dy0"], sampler, fixed)
        pos, _ = student.decode(params, batch["y0"], batch["dy0"])
        return float(torch.sqrt(((pos - batch["traj"]) ** 2).mean()))


def _endpoint_pool(
    recipe: Recipe, teacher_meta: dict[str, Any], normalizer: Normalizer
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """``distill.endpoint_observations`` read, checked against the teacher and normalized like its windows; also
    what the student's metadata records of the file (its hash, and its episode seeds, which are training seeds now)."""
    from fodmp_cli.artifacts import file_sha256
    from fodmp_cli.data.plan_inputs import load_plan_inputs

    model = teacher_meta["model"]
    path = recipe.path(str(recipe.distill.endpoint_observations_file))
    rollouts = recipe.distill.endpoint_rollouts
    if rollouts is not None and not path.exists():
        raise UserError(
            f"{path}: the teacher's rollouts (distill.endpoint_rollouts) are not recorded yet: `fodmp run RECIPE` "
            "records them as a stage before distill"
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
    from fodmp_cli.artifacts import file_sha256
    from fodmp_cli.evaluate import resolve_policy_path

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


def _noise_name(cfg: DistillSection) -> str:
    if cfg.variant == "trajectory":
        return "trajectory"
    return cfg.paper_inference_noise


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
    from fodmp_cli.evaluate import resolve_policy_path
    from fodmp_cli.teacher import load_training_data, policy_meta, train_settings
    from fodmp_cli.train import train

    cfg = recipe.distill
    if cfg.variant == "paper" and cfg.paper_inference_noise == "standard_normal" and cfg.inference_steps > 1:
        raise UserError(
            "distill.inference_steps > 1 needs variant trajectory or paper_inference_noise teacher_estimate"
        )
    # The starting point is checked before the teacher and the data are loaded: a refusal comes at once.
    if cfg.init_teacher is not None:
        init_dir = recipe.path(cfg.init_teacher.run_dir)
        if not init_dir.exists():
            raise UserError(
                f"{init_dir}: the student's starting point (distill.init_teacher) is not trained yet: `fodmp run "
                "RECIPE` trains it as a stage before distill"
            )
        stale = init_teacher_staleness(recipe)
        if stale is not None:
            raise UserError(
                f"{init_dir}: the student's starting point (distill.init_teacher) is not this recipe's: {stale}; "
                "`fodmp run RECIPE` resumes or re-trains it as a stage before distill, and removing the stamp takes "
                "the directory as it is"
            )
    started = time.time()
    teacher_path = resolve_policy_path(teacher_dir or recipe.path(recipe.teacher.run_dir))
    teacher_meta = read_policy_metadata(teacher_path)
    if teacher_meta["kind"] != "teacher":
        raise UserError(f"{teacher_path}: is a {teacher_meta['kind']} policy; distill needs a teacher")
    tensors = load_policy_tensors(teacher_path)
    teacher = build_denoiser(teacher_meta["model"])
    teacher.load_state_dict({k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")})
    normalizer = Normalizer.from_state_tensors(tensors, ["obs", "traj"])
    store = data_path or recipe.path(recipe.data.path)
    # The student lives in the teacher's normalized space: reuse its statistics, never refit them.
    data = load_training_data(recipe, store, normalizer=normalizer)
    if data.train.obs.shape[-1] != teacher_meta["model"]["obs_dim"]:
        raise UserError(
            f"{store}: observations have {data.train.obs.shape[-1]} columns, the teacher was trained on "
            f"{teacher_meta['model']['obs_dim']}"
        )
    model_meta = student_model_meta(teacher_meta["model"], cfg, float(teacher_meta["model"]["precond"]["sigma_data"]))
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
    run_dir = out or recipe.path(cfg.run_dir)
    try:
        result = train(
            student, task, settings, run_dir, resume=resume, device=device, quiet=quiet, description="distill"
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if int(os.environ.get("RANK", "0")) != 0:
        return {}
    sampler = {
        "steps": cfg.inference_steps,
        "grid_size": cfg.grid_size,
        "rho": cfg.rho,
        "sigma_min": cfg.sigma_min,
        "sigma_max": cfg.sigma_max,
        "noise": _noise_name(cfg),
        "noise_distribution": {
            "trajectory": f"trajectory N(0, {cfg.sigma_max}^2 I), as in training",
            "standard_normal": "parameters N(0, I), the paper's inference loop",
            "teacher_estimate": f"teacher estimate E(tau_T) of trajectory noise N(0, {cfg.sigma_max}^2 I)",
        }[_noise_name(cfg)],
    }
    distill_settings = cfg.model_dump(mode="json")
    if cfg.variant == "paper":
        distill_settings["top_input_resolved"] = cfg.top_input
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
    save_policy(run_dir / "policy.safetensors", out_tensors, meta)
    summary = {
        "stage": "distill",
        "method": meta["method"],
        "variant": cfg.variant,
        "run_dir": str(run_dir),
        "policy": str(run_dir / "policy.safetensors"),
        "teacher": str(teacher_path),
        "initialisation": initialisation,
        "steps": result.steps,
        "final_loss": result.final_loss,
        "samples_per_second": result.samples_per_second,
        "world_size": result.world_size,
        "resumed_from": result.resumed_from,
        "seconds": time.time() - started,
    }
    atomic_write_json(
        run_dir / "manifest.json",
        manifest(recipe.resolved(), stage="distill", summary=summary, distill=distill_settings),
    )
    return summary
