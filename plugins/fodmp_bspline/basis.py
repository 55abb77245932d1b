"""Clamped uniform B-spline basis functions and their derivatives (Cox-de Boor), in float64."""

from __future__ import annotations

import torch


def clamped_uniform_knots(num_ctrl: int, degree: int) -> torch.Tensor:
    """``degree`` zeros, ``linspace(0, 1, num_ctrl - degree + 1)``, ``degree`` ones: ``num_ctrl + degree + 1``
    knots, so the spline starts at its first control point and ends at its last."""
    inner = torch.linspace(0.0, 1.0, num_ctrl - degree + 1, dtype=torch.float64)
    return torch.cat([torch.zeros(degree, dtype=torch.float64), inner, torch.ones(degree, dtype=torch.float64)])


def _divide(numerator: torch.Tensor, denominator: torch.Tensor) -> torch.Tensor:
    """Cox-de Boor's convention: a term over a zero-length knot span is zero."""
    safe = torch.where(denominator > 0, denominator, torch.ones_like(denominator))
    return torch.where(denominator > 0, numerator / safe, torch.zeros_like(numerator))


def bspline_basis(s: torch.Tensor, knots: torch.Tensor, degree: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Basis ``N_{i,p}(s)`` and ``dN_{i,p}/ds`` at ``s [N]`` in ``[0, 1]`` -> two ``[N, num_ctrl]`` tensors.

    Spans are half-open except the last, which is closed, so ``s = 1`` is inside the spline (its value is
    the last control point) rather than outside every span.
    """
    num_ctrl = knots.numel() - degree - 1
    span = (torch.searchsorted(knots, s, right=True) - 1).clamp(degree, num_ctrl - 1)
    values = torch.zeros(s.numel(), knots.numel() - 1, dtype=torch.float64)
    values[torch.arange(s.numel()), span] = 1.0
    lower = values  # degree 0, for a degree-1 derivative
    for order in range(1, degree + 1):
        lower = values  # degree order - 1, kept for the derivative
        left_knots, right_knots = knots[: -order - 1], knots[order + 1 :]
        left = _divide(s[:, None] - left_knots, knots[order:-1] - left_knots) * lower[:, :-1]
        right = _divide(right_knots - s[:, None], right_knots - knots[1:-order]) * lower[:, 1:]
        values = left + right
    # dN_{i,p} = p N_{i,p-1} / (u_{i+p} - u_i) - p N_{i+1,p-1} / (u_{i+p+1} - u_{i+1})
    rise = _divide(degree * lower[:, :-1], knots[degree:-1] - knots[: -degree - 1])
    fall = _divide(degree * lower[:, 1:], knots[degree + 1 :] - knots[1:-degree])
    return values, rise - fall
