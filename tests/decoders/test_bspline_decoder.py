"""The bspline decoder against scipy's B-splines, and its boundary conditions."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from scipy.interpolate import BSpline

from fodmp_bspline import BSplineConfig, BSplineDecoder
from fodmp_bspline.basis import bspline_basis, clamped_uniform_knots
from fodmp_cli.api import TimeGrid

F64 = torch.float64
SHAPES = [(12, 3), (5, 1), (6, 5), (4, 3), (8, 2), (9, 4)]  # (control points, degree)


def phases() -> torch.Tensor:
    gen = torch.Generator().manual_seed(0)
    return torch.cat([torch.rand(60, generator=gen, dtype=F64), torch.tensor([0.0, 0.5, 1.0], dtype=F64)])


@pytest.mark.parametrize(("num_ctrl", "degree"), SHAPES)
def test_basis_matches_scipy_design_matrix_and_derivatives(num_ctrl: int, degree: int) -> None:
    knots, s = clamped_uniform_knots(num_ctrl, degree), phases()
    assert knots.numel() == num_ctrl + degree + 1
    values, slopes = bspline_basis(s, knots, degree)
    want = BSpline.design_matrix(s.numpy(), knots.numpy(), degree).toarray()
    np.testing.assert_allclose(values.numpy(), want, atol=1e-14, rtol=0)
    eye = np.eye(num_ctrl)
    want_slopes = np.stack(
        [BSpline(knots.numpy(), eye[i], degree).derivative()(s.numpy()) for i in range(num_ctrl)], axis=1
    )
    np.testing.assert_allclose(slopes.numpy(), want_slopes, atol=1e-12, rtol=0)


@pytest.mark.parametrize(("num_ctrl", "degree"), SHAPES)
def test_basis_is_a_partition_of_unity(num_ctrl: int, degree: int) -> None:
    values, slopes = bspline_basis(phases(), clamped_uniform_knots(num_ctrl, degree), degree)
    assert (values >= 0).all()
    assert (values.sum(dim=1) - 1).abs().max() < 1e-15
    assert slopes.sum(dim=1).abs().max() < 1e-12


def random_inputs(decoder: BSplineDecoder, batch: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    params = torch.randn(batch, decoder.num_params, generator=gen, dtype=F64)
    y0 = torch.randn(batch, decoder.dof, generator=gen, dtype=F64)
    dy0 = torch.randn(batch, decoder.dof, generator=gen, dtype=F64)
    return params, y0, dy0


@pytest.mark.parametrize(("num_basis", "degree", "tau"), [(10, 3, None), (4, 2, 0.9), (6, 5, None), (2, 3, 2.0)])
def test_decode_is_scipy_spline_through_boundary_control_points(num_basis: int, degree: int, tau) -> None:
    grid = TimeGrid(dt=0.1, steps=16)
    decoder = BSplineDecoder(BSplineConfig(num_basis=num_basis, degree=degree, tau=tau), grid, dof=3).double()
    params, y0, dy0 = random_inputs(decoder, batch=2, seed=1)
    pos, vel = decoder.decode(params, y0, dy0)
    tau_s, n = decoder.tau, num_basis + 2
    knots = clamped_uniform_knots(n, degree).numpy()
    raw = grid.times(F64).numpy() / tau_s
    s = np.clip(raw, 0, 1)
    for b in range(2):
        for d in range(3):
            offsets = np.concatenate(
                [[0.0, tau_s * dy0[b, d].item() / (degree * (n - degree))], params[b].reshape(3, -1)[d].numpy()]
            )
            spline = BSpline(knots, y0[b, d].item() + offsets, degree)
            np.testing.assert_allclose(pos[b, :, d].numpy(), spline(s), atol=1e-12, rtol=0)
            want_vel = np.where(raw > 1, 0.0, spline.derivative()(s) / tau_s)
            np.testing.assert_allclose(vel[b, :, d].numpy(), want_vel, atol=1e-11, rtol=0)


def test_velocity_matches_the_reference_formula() -> None:
    """REFERENCE: dy/dt = (1/tau) sum_i N_{i,p-1}(s) p (c_{i+1} - c_i) / (u_{i+p+1} - u_{i+1})."""
    config, grid = BSplineConfig(num_basis=7, degree=3), TimeGrid(dt=0.05, steps=20)
    decoder = BSplineDecoder(config, grid, dof=1).double()
    params, y0, dy0 = random_inputs(decoder, batch=1, seed=2)
    _, vel = decoder.decode(params, y0, dy0)
    p, n, tau = config.degree, config.num_basis + 2, decoder.tau
    u = clamped_uniform_knots(n, p).numpy()
    ctrl = np.concatenate([[0.0, tau * dy0.item() / (p * (n - p))], params[0].numpy()])
    s = grid.times(F64).numpy() / tau
    lower = BSpline.design_matrix(s, u[1:-1], p - 1).toarray()  # N_{i+1, p-1} on the full knots
    coef = p * (ctrl[1:] - ctrl[:-1]) / (u[p + 1 : n + p] - u[1:n])
    np.testing.assert_allclose(vel[0, :, 0].numpy(), lower @ coef / tau, atol=1e-11, rtol=0)


@pytest.mark.parametrize(("num_basis", "degree"), [(10, 3), (3, 1), (5, 4)])
def test_boundary_conditions_hold_at_t0(num_basis: int, degree: int) -> None:
    decoder = BSplineDecoder(BSplineConfig(num_basis=num_basis, degree=degree), TimeGrid(0.1, 12), 4).double()
    params, y0, dy0 = random_inputs(decoder, batch=5, seed=3)
    pos, vel = decoder.decode_at(params, y0, dy0, [0.0])
    assert (pos[:, 0] - y0).abs().max() < 1e-9
    assert (vel[:, 0] - dy0).abs().max() < 1e-9


def test_plan_holds_its_last_point_after_tau() -> None:
    decoder = BSplineDecoder(BSplineConfig(tau=0.5), TimeGrid(dt=0.1, steps=10), dof=2).double()
    params, y0, dy0 = random_inputs(decoder, batch=1, seed=4)
    pos, vel = decoder.decode(params, y0, dy0)
    last = y0 + params.reshape(1, 2, -1)[..., -1]  # a clamped spline ends at its last control point
    torch.testing.assert_close(pos[:, 4:], last[:, None, :].expand(-1, 6, -1), atol=1e-12, rtol=0)
    assert vel[:, 5:].abs().max() == 0


def test_config_validation() -> None:
    assert BSplineConfig().model_dump() == {"num_basis": 10, "degree": 3, "tau": None}
    with pytest.raises(ValidationError, match="end_order"):
        BSplineConfig(end_order=1)
    with pytest.raises(ValidationError, match="num_basis >= 4"):
        BSplineConfig(num_basis=3, degree=5)
    with pytest.raises(ValidationError):
        BSplineConfig(degree=0)
