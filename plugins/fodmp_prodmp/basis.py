"""ProDMP bases in phase ``s = t / tau``, in float64: exactly, or by mp-pytorch's table method.

The ProDMP position of one DoF is ``pos(s) = xi1(s) A + xi2(s) B + Phi(s) @ theta`` where ``y1 = exp(-a s/2)``
and ``y2 = s y1`` solve the critically damped system (``a`` = alpha) and ``Phi = p2 y2 - p1 y1`` with
``p1 = int_0^s r e^{a r/2} f(r) dr``, ``p2 = int_0^s e^{a r/2} f(r) dr`` and ``f = x(r) phi(x(r))`` the
phase-scaled normalized RBFs. Written as one integral, ``Phi(s) = int_0^s (s-r) e^{-a(s-r)/2} f(r) dr``
and ``dPhi/ds = int_0^s (1 - a(s-r)/2) e^{-a(s-r)/2} f(r) dr``: every factor is bounded, so the exact
method integrates these forms (no ``e^{a s/2}`` growth to cancel), with the goal column in closed form,
``Phi_g = 1 - (1 + a s/2) e^{-a s/2}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .config import ProDMPConfig

#: mp-pytorch precomputes its table over phase [0, 6] (``pre_compute_length_factor``)
TABLE_PHASE_LENGTH = 6
#: Gauss-Legendre nodes per quadrature panel
_GAUSS_NODES = 8
_GAUSS_U, _GAUSS_W = (torch.from_numpy(a) for a in np.polynomial.legendre.leggauss(_GAUSS_NODES))
_GAUSS_U, _GAUSS_W = (_GAUSS_U + 1) / 2, _GAUSS_W / 2  # mapped to [0, 1]


@dataclass(frozen=True)
class PhaseBasis:
    """ProDMP values at ``N`` phases: homogeneous solutions and their ``d/ds`` ``[N]``; the position
    basis ``pos`` and its ``d/ds`` ``vel``, ``[N, num_basis + 1]`` (weights, then the goal column)."""

    y1: torch.Tensor
    y2: torch.Tensor
    dy1: torch.Tensor
    dy2: torch.Tensor
    pos: torch.Tensor
    vel: torch.Tensor

    def rows(self, index: torch.Tensor) -> PhaseBasis:
        return PhaseBasis(*(getattr(self, f)[index] for f in self.__dataclass_fields__))


def rbf_centres_and_widths(config: ProDMPConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """RBF centres in canonical phase ``x`` and their widths ``h_i``, placed as mp-pytorch places them."""
    n, outside, alpha_phase = config.num_basis, config.num_basis_outside, config.alpha_phase
    if n == 1:
        centres_s = torch.tensor([0.5], dtype=torch.float64)
        spacing = torch.ones(1, dtype=torch.float64)
        return torch.exp(-alpha_phase * centres_s), config.basis_bandwidth_factor / spacing**2
    step = 1.0 / (n - 2 * outside - 1)
    centres_s = torch.linspace(-outside * step, 1.0 + outside * step, n, dtype=torch.float64)
    # one extra centre beyond the last gives the last RBF its width
    centres_s = torch.cat([centres_s, centres_s[-1:] + (centres_s[1] - centres_s[0])])
    centres_x = torch.exp(-alpha_phase * centres_s)
    spacing = centres_x[1:] - centres_x[:-1]
    if n == 2:
        spacing[-1] = spacing[-1] * 2  # mp-pytorch widens the last of two exp-decay RBFs
    return centres_x[:-1], config.basis_bandwidth_factor / spacing**2


def forcing_basis(s: torch.Tensor, config: ProDMPConfig) -> torch.Tensor:
    """``x(s) * phi_i(x(s))`` for phases ``s [N]`` -> ``[N, num_basis]`` (normalized RBFs times phase)."""
    centres, widths = rbf_centres_and_widths(config)
    x = torch.exp(-config.alpha_phase * s.clamp(min=0))
    logits = -0.5 * widths * (x[:, None] - centres) ** 2
    # softmax normalizes without the 0/0 of exp-then-divide far from every centre
    rbf = torch.exp(logits) if config.num_basis == 1 else torch.softmax(logits, dim=-1)
    return x[:, None] * rbf


def _panel_density(config: ProDMPConfig) -> float:
    """Quadrature panels per unit phase: each panel at most half the shortest length scale of the
    integrand (spring decay 2/alpha, phase decay 1/alpha_phase, RBF width in phase)."""
    if config.num_basis == 1:
        centre_spacing = 1.0 / config.alpha_phase
    else:
        centre_spacing = 1.0 / (config.num_basis - 2 * config.num_basis_outside - 1)
    rbf_scale = centre_spacing / math.sqrt(config.basis_bandwidth_factor)
    shortest = min(2.0 / config.alpha, 1.0 / config.alpha_phase, rbf_scale)
    return max(50.0, 2.0 / shortest)


def _exact_forcing_integrals(s: torch.Tensor, config: ProDMPConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """``Phi_w(s)`` and ``dPhi_w/ds`` at sorted unique phases ``s [N]`` with ``s[0] == 0``.

    The points are refined so that no panel is longer than the quadrature allows; each panel's
    integrals come from Gauss-Legendre, and the running integrals from the exact recurrence
    ``I1(s') = e^{-a h/2} I1(s) + J1``, ``I2(s') = e^{-a h/2} (I2(s) + h I1(s)) + J2`` (``h = s' - s``)
    for ``I1 = int e^{-a(s-r)/2} f``, ``I2 = int (s-r) e^{-a(s-r)/2} f``: decaying factors only.
    """
    alpha = config.alpha
    gaps = s[1:] - s[:-1]
    pieces = torch.ceil(gaps * _panel_density(config)).clamp(min=1).long()
    owner = torch.repeat_interleave(torch.arange(gaps.numel()), pieces)
    first = torch.cumsum(pieces, 0) - pieces
    local = (torch.arange(owner.numel()) - first[owner] + 1).to(torch.float64) / pieces[owner]
    refined = torch.cat([s[:1], s[:-1][owner] + gaps[owner] * local])
    requested = torch.cat([torch.zeros(1, dtype=torch.long), torch.cumsum(pieces, 0)])
    refined[requested] = s  # the requested phases exactly, not a rounded sum

    starts, ends = refined[:-1], refined[1:]
    widths = ends - starts
    nodes = starts[:, None] + widths[:, None] * _GAUSS_U  # [M, Q]
    f = forcing_basis(nodes.reshape(-1), config).reshape(*nodes.shape, config.num_basis)  # [M, Q, B]
    lag = ends[:, None] - nodes
    kernel = widths[:, None] * _GAUSS_W * torch.exp(-0.5 * alpha * lag)
    panel_i1 = torch.einsum("mq,mqb->mb", kernel, f).numpy()
    panel_i2 = torch.einsum("mq,mqb->mb", kernel * lag, f).numpy()

    decay, h = torch.exp(-0.5 * alpha * widths).numpy(), widths.numpy()
    i1 = np.zeros((refined.numel(), panel_i1.shape[1]))
    i2 = np.zeros_like(i1)
    for m in range(h.size):  # a short scan over panels; vectorizing it would need e^{a s/2} factors
        i2[m + 1] = decay[m] * (i2[m] + h[m] * i1[m]) + panel_i2[m]
        i1[m + 1] = decay[m] * i1[m] + panel_i1[m]
    i1_t, i2_t = torch.from_numpy(i1[requested.numpy()]), torch.from_numpy(i2[requested.numpy()])
    return i2_t, i1_t - 0.5 * alpha * i2_t


def _homogeneous(s: torch.Tensor, alpha: float) -> tuple[torch.Tensor, ...]:
    y1 = torch.exp(-0.5 * alpha * s)
    y2 = s * y1
    return y1, y2, -0.5 * alpha * y1, -0.5 * alpha * y2 + y1


def exact_phase_basis(s: torch.Tensor, config: ProDMPConfig) -> PhaseBasis:
    """Exact (quadrature to ~1e-13 relative) ProDMP basis at phases ``s [N] >= 0``, any order."""
    unique, inverse = torch.unique(torch.cat([torch.zeros(1, dtype=torch.float64), s]), return_inverse=True)
    pos_w, vel_w = _exact_forcing_integrals(unique, config)
    alpha = config.alpha
    decay = torch.exp(-0.5 * alpha * unique)
    pos_g = 1.0 - (1.0 + 0.5 * alpha * unique) * decay
    vel_g = 0.25 * alpha**2 * unique * decay
    basis = PhaseBasis(
        *_homogeneous(unique, alpha),
        pos=torch.cat([pos_w, pos_g[:, None]], dim=1),
        vel=torch.cat([vel_w, vel_g[:, None]], dim=1),
    )
    return basis.rows(inverse[1:])


def table_size(config: ProDMPConfig, tau: float) -> int:
    """Table steps per unit phase, ``tau / table_dt``, which must be an integer for mp-pytorch's lookups."""
    ratio = tau / config.table_dt
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
        raise ValueError(
            f"prodmp table_dt={config.table_dt} must divide tau={tau} into a whole number of steps "
            f"(tau / table_dt = {ratio}); mp-pytorch's table lookups assume it"
        )
    return steps


def table_phases(config: ProDMPConfig, tau: float) -> torch.Tensor:
    """The phases of mp-pytorch's precomputed table: ``[0, 6]`` at step ``1 / table_size``."""
    count = TABLE_PHASE_LENGTH * table_size(config, tau) + 1
    return torch.linspace(0, TABLE_PHASE_LENGTH, count, dtype=torch.float64)


def trapezoid_table(config: ProDMPConfig, tau: float) -> tuple[torch.Tensor, PhaseBasis]:
    """mp-pytorch's precomputed table: cumulative trapezoid rule over :func:`table_phases`."""
    phases = table_phases(config, tau)
    alpha = config.alpha
    y1, y2, dy1, dy2 = _homogeneous(phases, alpha)
    growth = torch.exp(0.5 * alpha * phases)
    integrand_2 = growth[:, None] * forcing_basis(phases, config)
    integrand_1 = phases[:, None] * integrand_2
    zero = torch.zeros(1, config.num_basis, dtype=torch.float64)
    p1 = torch.cat([zero, torch.cumulative_trapezoid(integrand_1, phases, dim=0)])
    p2 = torch.cat([zero, torch.cumulative_trapezoid(integrand_2, phases, dim=0)])
    q1 = (0.5 * alpha * phases - 1) * growth + 1
    q2 = 0.5 * alpha * (growth - 1)
    pos = torch.cat([p2 * y2[:, None] - p1 * y1[:, None], (q2 * y2 - q1 * y1)[:, None]], dim=1)
    vel = torch.cat([p2 * dy2[:, None] - p1 * dy1[:, None], (q2 * dy2 - q1 * dy1)[:, None]], dim=1)
    return phases, PhaseBasis(y1, y2, dy1, dy2, pos, vel)


def table_phase_basis(s: torch.Tensor, config: ProDMPConfig, tau: float) -> PhaseBasis:
    """The basis at phases ``s`` by linear interpolation in :func:`trapezoid_table`, as mp-pytorch does
    (including interpolating ``y1, y2`` and their derivatives)."""
    if s.numel() and s.max() > TABLE_PHASE_LENGTH:
        raise ValueError(
            f"prodmp trapezoid_table covers times up to {TABLE_PHASE_LENGTH} * tau = "
            f"{TABLE_PHASE_LENGTH * tau} s, got {float(s.max()) * tau} s"
        )
    phases, table = trapezoid_table(config, tau)
    index = s / (config.table_dt / tau)
    lower = index.floor().long().clamp(0, phases.numel() - 2)
    weight = index - lower

    def interpolate(values: torch.Tensor) -> torch.Tensor:
        w = weight if values.ndim == 1 else weight[:, None]
        return torch.lerp(values[lower], values[lower + 1], w)

    return PhaseBasis(*(interpolate(getattr(table, f)) for f in table.__dataclass_fields__))


def auto_scale_factors(config: ProDMPConfig, tau: float) -> torch.Tensor:
    """mp-pytorch's ``auto_scale_basis``: ``1 / max`` of each position-basis column over its table
    phases; the exact mode takes the maxima of the exact basis at the same phases."""
    if config.integration == "trapezoid_table":
        pos = trapezoid_table(config, tau)[1].pos
    else:
        pos = exact_phase_basis(table_phases(config, tau), config).pos
    return 1.0 / pos.max(dim=0).values
