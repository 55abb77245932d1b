"""Recipe fields of the ``prodmp`` decoder (the ``decoder:`` section minus ``name``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fodmp_cli.api import PluginConfig


class ProDMPConfig(PluginConfig):
    """ProDMP as in mp-pytorch 0.1.4; defaults are Movement Primitive Diffusion's except ``num_basis``."""

    num_basis: int = Field(10, ge=1, description="Number of RBF forcing-term weights per DoF.")
    basis_bandwidth_factor: float = Field(
        3.0, gt=0, description="RBF width factor: h_i = factor / (c_{i+1} - c_i)^2 in canonical phase."
    )
    num_basis_outside: int = Field(
        0, ge=0, description="How many of the RBF centres lie outside [0, tau] (on each side)."
    )
    alpha: float = Field(25.0, gt=0, description="Spring constant of the critically damped system.")
    alpha_phase: float = Field(2.0, gt=0, description="Decay rate of the canonical phase x = exp(-alpha_phase s).")
    tau: float | None = Field(
        None, gt=0, description="Time scale in seconds; None = the plan duration (grid.steps * grid.dt)."
    )
    relative_goal: bool = Field(True, description="The goal parameter is an offset from y0 (MPD's choice).")
    weights_scale: float = Field(1.0, gt=0, description="Factor applied to the forcing weights before decoding.")
    goal_scale: float = Field(1.0, gt=0, description="Factor applied to the goal parameter before decoding.")
    auto_scale_basis: bool = Field(
        False,
        description="Divide each basis column by its maximum over phase [0, 6] sampled at step "
        "table_dt / tau (mp-pytorch's auto_scale_basis), on top of weights_scale and goal_scale.",
    )
    integration: Literal["exact", "trapezoid_table"] = Field(
        "exact",
        description="exact: forcing integrals by Gauss-Legendre quadrature at the decode times themselves "
        "(float64, ~1e-13 relative); trapezoid_table: mp-pytorch's method (trapezoid rule on a phase "
        "table of step table_dt, linear interpolation), which reproduces mp-pytorch to rounding error.",
    )
    table_dt: float = Field(
        0.01,
        gt=0,
        description="Table step in seconds of mp-pytorch's method: the integration table of "
        "trapezoid_table, and the sampling step of the auto_scale_basis maxima in both modes.",
    )

    @model_validator(mode="after")
    def _centres_fit(self) -> ProDMPConfig:
        if self.num_basis > 1 and self.num_basis - 2 * self.num_basis_outside - 1 <= 0:
            raise ValueError(
                f"num_basis_outside={self.num_basis_outside} leaves no centre spacing for "
                f"num_basis={self.num_basis}: need num_basis - 2 * num_basis_outside - 1 > 0"
            )
        return self
