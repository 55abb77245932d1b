"""Recipe fields of the ``bspline`` decoder (the ``decoder:`` section minus ``name``)."""

from __future__ import annotations

from pydantic import Field, model_validator

from fodmp_cli.api import PluginConfig


class BSplineConfig(PluginConfig):
    """A clamped uniform B-spline whose first two control points are fixed by ``y0`` and ``dy0``.

    The initial order is fixed at 2 (position and velocity constrained, as in BMP's ``init_order=2``)
    and the end is free (``end_order=0``): the last control point is learned like the others.
    """

    num_basis: int = Field(10, ge=1, description="Number of learned control points per DoF.")
    degree: int = Field(3, ge=1, le=7, description="Polynomial degree p of the spline.")
    tau: float | None = Field(
        None, gt=0, description="Time scale in seconds; None = the plan duration (grid.steps * grid.dt)."
    )

    @model_validator(mode="after")
    def _enough_control_points(self) -> BSplineConfig:
        if self.num_basis + 2 < self.degree + 1:
            raise ValueError(
                f"a degree-{self.degree} spline needs num_basis >= {self.degree - 1} "
                f"(num_basis + 2 control points >= degree + 1), got num_basis={self.num_basis}"
            )
        return self
