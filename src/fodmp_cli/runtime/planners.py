"""Planners: the checked condition ``[obs, y0, dy0][B, C]`` (env units) and a noise generator in, a plan out.

A policy chooses its planner once, when it loads (:func:`choose_planner`):

- :class:`TorchPlanner`, the reference: the model's own sampler loop in torch, for every model;
- :class:`FusedPlanner`, the fast path: the same plan (to float32 rounding) as affine maps around the network's
  residual core in numpy (``fused.py``), for residual-MLP teachers and one-step students.

Both draw the same noise from the generator in the same order, so a seed gives the same plan on either.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.models.denoiser import Guide
from fodmp_cli.models.diffusion import sampler_sigmas
from fodmp_cli.runtime.fused import FusedOneStepPlan, FusedTeacherPlan, fuse_policy_model

#: ``(params[B, P], pos[B, T, D], vel[B, T, D])``: parameters as the model returns them, positions and velocities in
#: env units (float64)
PlanArrays = tuple[np.ndarray, np.ndarray, np.ndarray]


class Planner(Protocol):
    #: ``fused`` or ``general`` (the name eval reports record)
    name: str

    def plan(self, condition: np.ndarray, generator: torch.Generator) -> PlanArrays: ...


class _Shapes:
    """What both planners read off a policy: horizon, sizes and the normalizer as float32 numpy."""

    def __init__(self, normalizer: Normalizer, obs_steps: int, obs_dim: int, pred_steps: int, dof: int) -> None:
        self.obs_steps, self.obs_dim, self.pred_steps, self.dof = obs_steps, obs_dim, pred_steps, dof
        # Env-unit <-> normalized affine maps in numpy: at batch 1 a numpy op on a few numbers costs a fraction of a
        # torch kernel launch, and planning pays these on every request. float32 like the network, so a plan's
        # numbers are exactly those the plan server puts on the wire.
        f32 = lambda t: t.numpy().astype(np.float32)  # noqa: E731
        self.obs_offset, self.obs_scale = f32(normalizer.offsets["obs"]), f32(normalizer.scales["obs"])
        self.traj_offset, self.traj_scale = f32(normalizer.offsets["traj"]), f32(normalizer.scales["traj"])


class TorchPlanner:
    """The model's sampler loop in torch: a teacher's ODE levels, a student's 1-3 consistency steps."""

    name = "general"

    def __init__(
        self, model: nn.Module, kind: str, sampler: Mapping[str, Any], sigmas: torch.Tensor | None, shapes: _Shapes
    ) -> None:
        self.model, self.kind, self.sampler, self.sigmas, self.shapes = model, kind, dict(sampler), sigmas, shapes

    def plan(
        self, condition: np.ndarray, generator: torch.Generator, guide: tuple[np.ndarray, np.ndarray] | None = None
    ) -> PlanArrays:
        """``guide``: ``(target positions [B, T, D] in env units, weights [T])`` to inpaint toward (a teacher's
        real-time chunking); it needs gradients, so only an unguided plan runs in inference mode."""
        with torch.inference_mode(guide is None):
            return self._plan(condition, generator, guide)

    def _plan(
        self, condition: np.ndarray, generator: torch.Generator, guide: tuple[np.ndarray, np.ndarray] | None
    ) -> PlanArrays:
        s, batch = self.shapes, condition.shape[0]
        size = s.obs_steps * s.obs_dim
        f32 = condition.astype(np.float32)
        obs = torch.from_numpy((f32[:, :size].reshape(batch, s.obs_steps, -1) - s.obs_offset) / s.obs_scale)
        y0 = torch.from_numpy((f32[:, size : size + s.dof] - s.traj_offset) / s.traj_scale)
        dy0 = torch.from_numpy(f32[:, size + s.dof :] / s.traj_scale)
        if self.kind == "student":
            if guide is not None:
                raise ValueError("only a teacher's multi-step sampler can be guided (real-time chunking)")
            params = self.model.plan_params(obs, y0, dy0, self.sampler, generator)
        else:
            inpaint = None
            if guide is not None:
                target = (guide[0].astype(np.float32) - s.traj_offset) / s.traj_scale
                inpaint = Guide(torch.from_numpy(target), torch.from_numpy(guide[1].astype(np.float32)))
            params = self.model.sample(obs, y0, dy0, self.sigmas, self.sampler["solver"], generator, guide=inpaint)
        with torch.no_grad():
            pos_n, vel_n = self.model.decode(params, y0, dy0)
        pos = pos_n.numpy() * s.traj_scale + s.traj_offset
        vel = vel_n.numpy() * s.traj_scale
        return params.detach().numpy(), pos.astype(np.float64), vel.astype(np.float64)


class FusedPlanner:
    """A fused plan (``fused.py``) fed one float32 array ``[noise, condition]``: at batch 1 every call around the
    network is a sizeable part of a one-step plan."""

    name = "fused"

    def __init__(self, fused: FusedOneStepPlan | FusedTeacherPlan, shapes: _Shapes) -> None:
        self.fused, self.shapes = fused, shapes

    def plan(self, condition: np.ndarray, generator: torch.Generator) -> PlanArrays:
        s, batch = self.shapes, condition.shape[0]
        # The torch planner's noise draw, so a seed gives the same plan on either planner.
        noise = torch.randn((batch, *self.fused.noise_shape), generator=generator)
        z = np.concatenate([noise.numpy().reshape(batch, -1), condition], axis=1, dtype=np.float32)
        out = self.fused.plan_flat(z)
        # Views of one fresh array (params, and pos/vel of one float64 conversion): nothing the planner keeps.
        num_params, flat = out.shape[1] - 2 * s.pred_steps * s.dof, s.pred_steps * s.dof
        trajectory = out[:, num_params:].astype(np.float64)
        shape = (batch, s.pred_steps, s.dof)
        return out[:, :num_params], trajectory[:, :flat].reshape(shape), trajectory[:, flat:].reshape(shape)


def choose_planner(
    model: nn.Module,
    kind: str,
    normalizer: Normalizer,
    sampler: Mapping[str, Any],
    horizon: tuple[int, int, int, int],
    fused: bool = True,
) -> tuple[Planner, str | None]:
    """The fused planner where the model fuses (and ``fused`` allows it), else the torch one, with the reason the
    torch one plans (``None`` for the fused). ``horizon`` is ``(obs_steps, obs_dim, pred_steps, dof)``."""
    obs_steps, obs_dim, pred_steps, dof = horizon
    shapes = _Shapes(normalizer, obs_steps, obs_dim, pred_steps, dof)
    sigmas = sampler_sigmas(sampler) if kind == "teacher" else None  # a teacher's ODE levels
    refusal: str | None = "fused planning was turned off"
    if fused:
        plan, refusal = fuse_policy_model(model, kind, normalizer, sampler, sigmas, obs_steps, obs_dim)
        if plan is not None:
            return FusedPlanner(plan, shapes), None
    return TorchPlanner(model, kind, sampler, sigmas, shapes), refusal


def reference_planner(
    model: nn.Module, kind: str, normalizer: Normalizer, sampler: Mapping[str, Any], horizon: tuple[int, int, int, int]
) -> TorchPlanner:
    """The torch planner of a policy whatever plans it by default: guided plans (real-time chunking) need it."""
    sigmas = sampler_sigmas(sampler) if kind == "teacher" else None
    return TorchPlanner(model, kind, sampler, sigmas, _Shapes(normalizer, *horizon))
