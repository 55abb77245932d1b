"""The trajectory denoiser: parameter network E plus decoder, preconditioned (MPD's design).

``D(x, o, y0, dy0, sigma) = c_skip x + c_out Decode(E(c_in x, o, [y0, dy0 dt], c_noise), y0, dy0)``

Everything here works in normalized units (positions in [-1, 1] per dimension, velocities scaled alike).
With the ``mpd`` preconditioning (c_skip 0, c_out 1) the denoised trajectory is a decoder output, so it
meets the boundary conditions ``pos(0) = y0, vel(0) = dy0`` at every noise level.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from fodmp_cli import registry
from fodmp_cli.api import Decoder, PluginConfig, TimeGrid
from fodmp_cli.models.diffusion import Level, Preconditioning, sample_ode
from fodmp_cli.models.nets import NetShapes, build_network


@dataclass(frozen=True)
class Guide:
    """Training-free inpainting of a sampled trajectory toward ``target[B, T, D]`` with per-step ``weights[T]`` in
    [0, 1] (normalized units): the denoised estimate ``D(x)`` of every ODE level is corrected by the pseudo-inverse
    guidance of IIGDM, ``D'(x) = D(x) + min(beta, (s^2 + s_d^2) / s_d^2) J^T W (target - D(x))``, as real-time
    chunking does (Black, Galliker, Levine 2025: weights 1 on the steps that execute during the delay, decaying
    over the overlap, 0 beyond; ``beta`` 5)."""

    target: torch.Tensor
    weights: torch.Tensor
    beta: float = 5.0

    def denoiser(
        self, denoise: Callable[[torch.Tensor, Level], torch.Tensor], sigma_data: float
    ) -> Callable[[torch.Tensor, Level], torch.Tensor]:
        weights = self.weights.view(1, -1, 1)

        def guided(xt: torch.Tensor, s: Level) -> torch.Tensor:
            with torch.enable_grad():
                x = xt.detach().requires_grad_(True)
                estimate = denoise(x, s)
                residual = (weights * (self.target.to(estimate) - estimate)).detach()
                # J^T W (target - D): the vector-Jacobian product of the denoiser at x
                (correction,) = torch.autograd.grad(estimate, x, grad_outputs=residual)
            scale = min(self.beta, (float(s) ** 2 + sigma_data**2) / sigma_data**2)
            return estimate.detach() + scale * correction

        return guided


class TrajectoryDenoiser(nn.Module):
    def __init__(self, net: nn.Module, decoder: Decoder, precond: Preconditioning, shapes: NetShapes) -> None:
        super().__init__()
        self.net = net
        self.decoder = decoder
        self.precond = precond
        self.shapes = shapes

    def state_features(self, y0: torch.Tensor, dy0: torch.Tensor) -> torch.Tensor:
        # dy0 is per second; times dt it is a per-step change, on the same scale as positions.
        return torch.cat([y0, dy0 * self.decoder.grid.dt], dim=-1)

    def param_net(
        self, x: torch.Tensor, obs: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor, sigma: Level
    ) -> torch.Tensor:
        """``E``: decoder parameters estimated from the noisy trajectory ``x[B, T, D]`` at noise ``sigma``
        (``[B]``, or one float for the whole batch)."""
        _, _, c_in, c_noise = self.precond.broadcast_coefficients(sigma, x)
        return self.net(x * c_in, obs, self.state_features(y0, dy0), c_noise)

    def decode(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.decoder.decode(params, y0, dy0)

    def forward(
        self, x: torch.Tensor, obs: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor, sigma: Level
    ) -> torch.Tensor:
        """The denoised trajectory ``D(x, sigma)`` ``[B, T, D]``."""
        pos, _ = self.decode(self.param_net(x, obs, y0, dy0, sigma), y0, dy0)
        if self.precond.kind == "mpd":
            return pos  # c_skip 0, c_out 1
        c_skip, c_out, _, _ = self.precond.broadcast_coefficients(sigma, x)
        return c_skip * x + c_out * pos

    @torch.no_grad()
    def sample(
        self,
        obs: torch.Tensor,
        y0: torch.Tensor,
        dy0: torch.Tensor,
        sigmas: torch.Tensor,
        solver: str,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        guide: Guide | None = None,
    ) -> torch.Tensor:
        """Multi-step sampling; returns decoder parameters ``[B, P]`` of the final trajectory.

        ``noise``: the unit trajectory noise ``[B, T, D]`` to start from (drawn from ``generator`` when omitted).
        ``guide``: inpaint toward a target trajectory (:class:`Guide`, real-time chunking); training-free."""
        batch = obs.shape[0]
        shape = (batch, self.shapes.pred_steps, self.shapes.dof)
        if noise is None:
            noise = torch.randn(shape, generator=generator, device=generator.device if generator else "cpu")
        x = noise.to(obs.device, obs.dtype) * float(sigmas[0])

        def denoise(xt: torch.Tensor, s: Level) -> torch.Tensor:
            return self(xt, obs, y0, dy0, s)

        # All steps but the last follow the ODE; the last one (to sigma 0) is the denoiser itself, whose
        # parameters are the plan. With c_skip = 0 those are E's output exactly; otherwise the skip term
        # is mixed in and fit() recovers parameters of the result (exact for the chunk decoder).
        # One float level per step for the whole batch: planning's fast path (see Preconditioning).
        step = denoise if guide is None else guide.denoiser(denoise, self.precond.sigma_data)
        x = sample_ode(step, x, sigmas[:-1], solver, scalar_levels=True)
        if guide is not None:  # the last level guided too, its trajectory as parameters (exact for the chunk)
            return self.decoder.fit(step(x, float(sigmas[-2])), y0, dy0)
        return self.final_params(x, obs, y0, dy0, float(sigmas[-2]))

    def final_params(
        self, x: torch.Tensor, obs: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor, last: float
    ) -> torch.Tensor:
        """The plan's parameters from the last ODE level ``last``: the denoiser's own, as parameters."""
        params = self.param_net(x, obs, y0, dy0, last)
        if self.precond.kind == "mpd":
            return params
        c_skip, c_out, _, _ = self.precond.scalar_coefficients(last)
        pos, _ = self.decode(params, y0, dy0)
        return self.decoder.fit(c_skip * x + c_out * pos, y0, dy0)


def _decoder_parts(model_meta: dict) -> tuple[type[Decoder], PluginConfig, TimeGrid]:
    decoder_cls = registry.load_decoder(model_meta["decoder"]["name"])
    config = decoder_cls.Config.model_validate(model_meta["decoder"]["config"])
    return decoder_cls, config, TimeGrid(dt=float(model_meta["grid"]["dt"]), steps=int(model_meta["grid"]["steps"]))


def network_shapes(model_meta: dict) -> NetShapes:
    """The shapes the parameter network of a ``model`` block is built for (the decoder's bases are not computed)."""
    decoder_cls, config, grid = _decoder_parts(model_meta)
    dof = int(model_meta["dof"])
    return NetShapes(
        pred_steps=grid.steps,
        dof=dof,
        obs_steps=int(model_meta["obs_steps"]),
        obs_dim=int(model_meta["obs_dim"]),
        num_params=dof * decoder_cls.params_per_dof(config, grid),
    )


def parameter_network(model_meta: dict, network: dict | None = None) -> nn.Module:
    """The parameter network E of a ``model`` block, or of another ``network`` section for the same shapes. Under
    ``torch.device("meta")`` it allocates nothing: what the memory and policy-file checks count."""
    sizes = dict(model_meta["network"] if network is None else network)
    return build_network(sizes.pop("kind"), network_shapes(model_meta), **sizes)


def build_denoiser(model_meta: dict) -> TrajectoryDenoiser:
    """Rebuild a denoiser from the ``model`` block of policy metadata (also used to create one for training)."""

    decoder_cls, config, grid = _decoder_parts(model_meta)
    decoder = decoder_cls(config, grid, int(model_meta["dof"]))
    precond = Preconditioning(kind=model_meta["precond"]["kind"], sigma_data=float(model_meta["precond"]["sigma_data"]))
    return TrajectoryDenoiser(parameter_network(model_meta), decoder, precond, network_shapes(model_meta))
