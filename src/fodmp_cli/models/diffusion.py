"""Noise schedules, preconditioning and deterministic ODE samplers shared by teacher and student.

Conventions (Karras et al. / EDM, variance exploding): ``x_sigma = x_0 + sigma * eps``; a denoiser
``D(x, sigma)`` estimates ``x_0``; the probability-flow ODE is ``dx/dsigma = (x - D(x, sigma)) / sigma``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import torch

Denoise = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
Level = torch.Tensor | float  # a noise level per sample ``[B]``, or one Python float for the whole batch


def geometric_sigmas(sigma_max: float, sigma_min: float, steps: int) -> torch.Tensor:
    """MPD's inference schedule: ``exp(linspace(log sigma_max, log sigma_min, steps))`` then 0."""
    sig = torch.exp(torch.linspace(math.log(sigma_max), math.log(sigma_min), steps, dtype=torch.float64))
    return torch.cat([sig, sig.new_zeros(1)])


def sampler_sigmas(sampler: Mapping[str, Any], steps: int | None = None) -> torch.Tensor:
    """A teacher's sampling levels (float32, then 0) from the sampler settings in its policy file; ``steps``
    overrides the recorded step count."""
    count = int(sampler["steps"]) if steps is None else steps
    return geometric_sigmas(float(sampler["sigma_max"]), float(sampler["sigma_min"]), count).float()


def karras_sigmas(sigma_max: float, sigma_min: float, steps: int, rho: float = 7.0) -> torch.Tensor:
    """Karras grid ``t_i``, descending from sigma_max to sigma_min (no trailing 0)."""
    ramp = torch.linspace(0, 1, steps, dtype=torch.float64)
    lo, hi = sigma_min ** (1 / rho), sigma_max ** (1 / rho)
    return (hi + ramp * (lo - hi)) ** rho


@dataclass(frozen=True)
class Preconditioning:
    """``D(x, s) = c_skip(s) x + c_out(s) F(c_in(s) x, c_noise(s))``.

    * ``mpd`` (trajectory Karras, MPD): c_skip 0, c_out 1 -- the decoded network output *is* the denoised
      trajectory, so every denoiser output satisfies the decoder's boundary conditions.
    * ``edm`` (Karras et al.): the standard skip connection, used for the raw action-chunk baseline (DP).
    """

    kind: Literal["mpd", "edm"]
    sigma_data: float = 0.5

    def coefficients(self, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``c_skip, c_out, c_in, c_noise`` per sample for ``sigma[B]``."""
        sd2 = self.sigma_data**2
        c_in = 1.0 / torch.sqrt(sigma**2 + sd2)
        c_noise = torch.log(sigma) / 4.0
        if self.kind == "mpd":
            return torch.zeros_like(sigma), torch.ones_like(sigma), c_in, c_noise
        c_skip = sd2 / (sigma**2 + sd2)
        c_out = sigma * self.sigma_data / torch.sqrt(sigma**2 + sd2)
        return c_skip, c_out, c_in, c_noise

    def scalar_coefficients(self, sigma: float) -> tuple[float, float, float, float]:
        """:meth:`coefficients` for one level shared by the whole batch, as Python floats: planning uses a
        handful of fixed levels, and float arithmetic on a tensor is one kernel where a tensor of
        coefficients costs several (at batch 1 the kernels, not the flops, are the latency)."""
        sd2 = self.sigma_data**2
        c_in = 1.0 / math.sqrt(sigma**2 + sd2)
        c_noise = math.log(sigma) / 4.0
        if self.kind == "mpd":
            return 0.0, 1.0, c_in, c_noise
        return sd2 / (sigma**2 + sd2), sigma * self.sigma_data / math.sqrt(sigma**2 + sd2), c_in, c_noise

    def broadcast_coefficients(self, sigma: Level, like: torch.Tensor) -> tuple[Level, Level, Level, torch.Tensor]:
        """``c_skip, c_out, c_in`` ready to multiply ``like[B, ...]`` (floats for one shared level, ``[B, 1, ..]``
        views per sample) and ``c_noise`` as the ``[B]`` tensor a network takes."""
        if isinstance(sigma, float):
            c_skip, c_out, c_in, c_noise = self.scalar_coefficients(sigma)
            return c_skip, c_out, c_in, torch.full((like.shape[0],), c_noise, dtype=like.dtype, device=like.device)
        c_skip, c_out, c_in, c_noise = self.coefficients(sigma)
        view = (-1,) + (1,) * (like.ndim - 1)
        return c_skip.view(view), c_out.view(view), c_in.view(view), c_noise

    def loss_weight(self, sigma: torch.Tensor) -> torch.Tensor:
        """MPD trains with unweighted MSE; EDM weights by 1 / c_out^2 so every level has unit target scale."""
        if self.kind == "mpd":
            return torch.ones_like(sigma)
        return (sigma**2 + self.sigma_data**2) / (sigma * self.sigma_data) ** 2


def sample_training_sigma(
    generator: torch.Generator, n: int, mean: float, std: float, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """Log-normal training noise levels ``exp(mean + std * N(0, 1))``."""
    normal = torch.randn(n, generator=generator, device=generator.device).to(device)
    return torch.exp(mean + std * normal)


def ode_step(
    denoise: Denoise,
    x: torch.Tensor,
    sigma: float | torch.Tensor,
    sigma_next: float | torch.Tensor,
    solver: Literal["euler", "heun"],
    scalar_levels: bool = False,
) -> torch.Tensor:
    """One probability-flow ODE step from ``sigma`` to ``sigma_next`` (scalars or per-sample ``[B]``).

    ``scalar_levels``: both levels are Python floats and ``denoise`` takes a float level too (planning's
    fast path: no per-step tensors of levels); otherwise ``denoise`` gets per-sample ``[B]`` levels.
    """
    if scalar_levels:
        s, s_next = float(sigma), float(sigma_next)
        d = (x - denoise(x, s)) / s
        x_next = x + (s_next - s) * d
        if solver == "euler" or s_next <= 0:
            return x_next
        d_next = (x_next - denoise(x_next, s_next)) / s_next
        return x + (s_next - s) * (d + d_next) / 2
    batch = x.shape[0]

    def level(s: float | torch.Tensor) -> torch.Tensor:
        s = torch.as_tensor(s, dtype=x.dtype, device=x.device)
        return s.expand(batch) if s.ndim == 0 else s

    s, s_next = level(sigma), level(sigma_next)
    view = (batch,) + (1,) * (x.ndim - 1)
    d = (x - denoise(x, s)) / s.view(view)
    x_next = x + (s_next - s).view(view) * d
    # Heun's correction is undefined at sigma_next = 0: EDM's final step stays Euler.
    if solver == "euler" or bool((s_next <= 0).any()):
        return x_next
    d_next = (x_next - denoise(x_next, s_next)) / s_next.view(view)
    return x + (s_next - s).view(view) * (d + d_next) / 2


def sample_ode(
    denoise: Denoise,
    x: torch.Tensor,
    sigmas: torch.Tensor,
    solver: Literal["euler", "heun"] = "euler",
    scalar_levels: bool = False,
) -> torch.Tensor:
    """Integrate the ODE from ``x`` at ``sigmas[0]`` through each of the descending ``sigmas``."""
    for s, s_next in zip(sigmas[:-1].tolist(), sigmas[1:].tolist(), strict=True):
        x = ode_step(denoise, x, s, s_next, solver, scalar_levels)
    return x


def network_calls(steps: int, solver: Literal["euler", "heun"]) -> int:
    """Denoiser evaluations of :func:`sample_ode` over ``steps`` levels (then 0)."""
    return steps if solver == "euler" else 2 * steps - 1
