"""The ``prodmp`` decoder: Probabilistic Dynamic Movement Primitives (mean trajectory) as in mp-pytorch.

Parameters per DoF are ``[w_1 .. w_B, g]`` (DoF-major, as mp-pytorch lays them out). With
``theta = params * scales`` and the boundary state at t0 = 0,

    pos(t) = xi1(s) A + xi2(s) Bv + Phi(s) theta,   A = y0 - Phi(0) theta,  Bv = tau dy0 - dPhi(0) theta
    vel(t) = [dxi1(s) A + dxi2(s) Bv + dPhi(s) theta] / tau,          s = t / tau,

so ``pos(0) = y0`` and ``vel(0) = dy0`` hold by construction; ``relative_goal`` adds ``y0`` to the goal.
All of it folds into the per-DoF linear map of :mod:`fodmp_cli.api.linear`, precomputed once.
"""

from __future__ import annotations

from functools import cached_property

import torch

from fodmp_cli.api import LinearBasisDecoder, LinearTrajectoryBasis, PluginConfig, TimeGrid

from .basis import auto_scale_factors, exact_phase_basis, table_phase_basis
from .config import ProDMPConfig


class ProDMPDecoder(LinearBasisDecoder):
    Config = ProDMPConfig
    config: ProDMPConfig

    def __init__(self, config: ProDMPConfig, grid: TimeGrid, dof: int) -> None:
        if not isinstance(config, ProDMPConfig):
            raise ValueError(f"ProDMPDecoder needs a ProDMPConfig, got {type(config).__name__}")
        super().__init__(config, grid, dof)

    @classmethod
    def params_per_dof(cls, config: PluginConfig, grid: TimeGrid) -> int:
        if not isinstance(config, ProDMPConfig):
            raise ValueError(f"{cls.__name__} needs a ProDMPConfig, got {type(config).__name__}")
        return config.num_basis + 1

    @property
    def tau(self) -> float:
        """Time scale in seconds: the config's, else the plan duration."""
        return self.config.tau if self.config.tau is not None else self.grid.duration

    @cached_property
    def param_scales(self) -> torch.Tensor:
        """Float64 factors ``[num_basis + 1]`` turning parameters into ``theta`` (weights, then goal)."""
        cfg = self.config
        scales = torch.full((cfg.num_basis + 1,), cfg.weights_scale, dtype=torch.float64)
        scales[-1] = cfg.goal_scale
        if cfg.auto_scale_basis:
            scales = scales * auto_scale_factors(cfg, self.tau)
        return scales

    def basis_at(self, times: torch.Tensor) -> LinearTrajectoryBasis:
        cfg, tau = self.config, self.tau
        phases = torch.cat([torch.zeros(1, dtype=torch.float64), times / tau])  # row 0: t0 = 0
        exact = cfg.integration == "exact"
        values = exact_phase_basis(phases, cfg) if exact else table_phase_basis(phases, cfg, tau)
        start, at = values.rows(torch.tensor([0])), values.rows(torch.arange(1, phases.numel()))

        # Coefficients of the boundary conditions (mp-pytorch's xi_1, xi_2 and their d/ds).
        det = start.y1 * start.dy2 - start.y2 * start.dy1
        xi1 = (start.dy2 * at.y1 - start.dy1 * at.y2) / det
        xi2 = (start.y1 * at.y2 - start.y2 * at.y1) / det
        dxi1 = (start.dy2 * at.dy1 - start.dy1 * at.dy2) / det
        dxi2 = (start.y1 * at.dy2 - start.y2 * at.dy1) / det

        # theta's basis once the boundary terms have absorbed Phi(0) theta and dPhi(0) theta
        pos_theta = at.pos - xi1[:, None] * start.pos - xi2[:, None] * start.vel
        vel_theta = at.vel - dxi1[:, None] * start.pos - dxi2[:, None] * start.vel
        pos_y0, vel_y0 = xi1, dxi1
        if cfg.relative_goal:  # the effective goal is g * goal_scale + y0
            pos_y0, vel_y0 = pos_y0 + pos_theta[:, -1], vel_y0 + vel_theta[:, -1]
        scales = self.param_scales
        return LinearTrajectoryBasis(
            pos_w=pos_theta * scales,
            pos_y0=pos_y0,
            pos_dy0=xi2 * tau,
            vel_w=vel_theta * scales / tau,
            vel_y0=vel_y0 / tau,
            vel_dy0=dxi2,  # (tau dy0) d/ds / tau
        )
