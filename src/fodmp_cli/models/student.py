"""The one-step consistency student: a parameter network around the teacher's decoder, identity at sigma_min."""

from __future__ import annotations

import copy
import functools
import math
from typing import Any

import torch
from torch import nn

from fodmp_cli.api import Decoder
from fodmp_cli.models.denoiser import build_denoiser
from fodmp_cli.models.diffusion import Level, Preconditioning, karras_sigmas
from fodmp_cli.models.nets import NetShapes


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
