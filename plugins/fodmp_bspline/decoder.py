"""The ``bspline`` decoder: a clamped uniform B-spline movement primitive (BMP, Liao et al. 2024).

With ``n = num_basis + 2`` control points per DoF, degree ``p`` and phase ``s = clip(t / tau, 0, 1)``,

    y(t) = y0 + sum_i N_{i,p}(s) c_i,   c_0 = 0,   c_1 = tau dy0 / (p (n - p)),   c_{2..n-1} = params

so the learned points are offsets from ``y0`` (the basis sums to one), ``y(0) = y0`` because a clamped
spline starts at its first control point, and ``dy/dt(0) = dy0`` because its initial slope is
``p (c_1 - c_0) / u_{p+1}`` with ``u_{p+1} = 1 / (n - p)`` for uniform knots. After ``tau`` the spline holds
its last point (the phase is clipped), so velocities there are zero.
"""

from __future__ import annotations

import torch

from fodmp_cli.api import LinearBasisDecoder, LinearTrajectoryBasis, PluginConfig, TimeGrid

from .basis import bspline_basis, clamped_uniform_knots
from .config import BSplineConfig

#: control points fixed by the boundary conditions: position and velocity (BMP's init_order 2)
INIT_ORDER = 2


class BSplineDecoder(LinearBasisDecoder):
    Config = BSplineConfig
    config: BSplineConfig

    def __init__(self, config: BSplineConfig, grid: TimeGrid, dof: int) -> None:
        if not isinstance(config, BSplineConfig):
            raise ValueError(f"BSplineDecoder needs a BSplineConfig, got {type(config).__name__}")
        super().__init__(config, grid, dof)

    @classmethod
    def params_per_dof(cls, config: PluginConfig, grid: TimeGrid) -> int:
        if not isinstance(config, BSplineConfig):
            raise ValueError(f"{cls.__name__} needs a BSplineConfig, got {type(config).__name__}")
        return config.num_basis

    @property
    def tau(self) -> float:
        """Time scale in seconds: the config's, else the plan duration."""
        return self.config.tau if self.config.tau is not None else self.grid.duration

    @property
    def num_ctrl(self) -> int:
        return self.config.num_basis + INIT_ORDER

    def knots(self) -> torch.Tensor:
        return clamped_uniform_knots(self.num_ctrl, self.config.degree)

    def basis_at(self, times: torch.Tensor) -> LinearTrajectoryBasis:
        degree, tau, n = self.config.degree, self.tau, self.num_ctrl
        raw_phase = times / tau
        values, slopes = bspline_basis(raw_phase.clamp(0.0, 1.0), self.knots(), degree)
        slopes = torch.where(raw_phase[:, None] > 1.0, torch.zeros_like(slopes), slopes)  # held after tau
        velocity_point = tau / (degree * (n - degree))  # c_1 per unit dy0
        zeros = torch.zeros_like(raw_phase)
        return LinearTrajectoryBasis(
            pos_w=values[:, INIT_ORDER:],
            pos_y0=torch.ones_like(raw_phase),  # y0 + offsets
            pos_dy0=values[:, 1] * velocity_point,
            vel_w=slopes[:, INIT_ORDER:] / tau,
            vel_y0=zeros,
            vel_dy0=slopes[:, 1] * velocity_point / tau,
        )
