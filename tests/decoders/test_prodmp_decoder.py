"""The prodmp decoder against mp-pytorch 0.1.4 (the oracle), and the properties its maths promise."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from fodmp_cli.api import TimeGrid
from fodmp_prodmp import ProDMPConfig, ProDMPDecoder
from fodmp_prodmp import basis as prodmp_basis

mp_pytorch_mp = pytest.importorskip("mp_pytorch.mp")  # a test extra: mp-pytorch==0.1.4

F64 = torch.float64


def oracle(config: ProDMPConfig, grid: TimeGrid, dof: int, params, y0, dy0, table_dt: float | None = None):
    """mp-pytorch's ProDMP at the grid times from init_time 0, in float64 (one update_inputs call)."""
    tau = config.tau if config.tau is not None else grid.duration
    mp = mp_pytorch_mp.MPFactory.init_mp(
        mp_type="prodmp",
        num_dof=dof,
        tau=tau,
        delay=0.0,
        learn_tau=False,
        learn_delay=False,
        dtype=F64,
        device="cpu",
        mp_args=dict(
            num_basis=config.num_basis,
            basis_bandwidth_factor=config.basis_bandwidth_factor,
            num_basis_outside=config.num_basis_outside,
            alpha=config.alpha,
            alpha_phase=config.alpha_phase,
            dt=table_dt if table_dt is not None else config.table_dt,
            weights_scale=config.weights_scale,
            goal_scale=config.goal_scale,
            relative_goal=config.relative_goal,
            auto_scale_basis=config.auto_scale_basis,
            disable_goal=False,
        ),
    )
    batch = params.shape[0]
    mp.update_inputs(
        times=grid.times(F64).expand(batch, -1),
        params=params,
        init_time=torch.zeros(batch, dtype=F64),
        init_pos=y0,
        init_vel=dy0,
    )
    return mp.get_traj_pos(), mp.get_traj_vel()


def random_case(seed: int):
    """A random config, grid, DoF count and inputs; tau / table_dt is kept an integer (oracle pitfall)."""
    rng = np.random.default_rng(seed)
    num_basis = seed + 1 if seed < 2 else int(rng.integers(3, 16))  # 1 and 2 are special cases in mp-pytorch
    outside = int(rng.integers(0, 3)) if num_basis >= 7 else 0
    table_dt = float(rng.choice([0.01, 0.01, 0.005]))
    steps = int(rng.integers(4, 41))
    tau = None
    if rng.random() < 0.5:  # an explicit tau between half and twice the plan duration, off the table step
        dt = float(rng.choice([0.01, 0.02, 0.05, 0.1, 0.015, 0.033]))
        tau = max(1, round(dt * steps * rng.uniform(0.5, 2.0) / table_dt)) * table_dt
    else:  # the derived tau must divide into table steps
        dt = table_dt * int(rng.integers(1, 11))
    # keep the oracle's table (6 tau / table_dt rows, built in O(rows^2)) small
    steps = min(steps, max(4, int(1.5 / dt)))
    grid = TimeGrid(dt=dt, steps=steps)
    if tau is not None and tau > 3.0:
        tau = 3.0
    auto_scale = bool(rng.random() < 0.3)
    config = ProDMPConfig(
        num_basis=num_basis,
        basis_bandwidth_factor=float(rng.uniform(1.0, 6.0)),
        num_basis_outside=outside,
        alpha=float(rng.uniform(10.0, 60.0)),
        alpha_phase=float(rng.uniform(1.0, 5.0)),
        tau=tau,
        relative_goal=bool(rng.random() < 0.5),
        weights_scale=float(rng.uniform(0.5, 3.0)),
        goal_scale=float(rng.uniform(0.5, 3.0)),
        auto_scale_basis=auto_scale,
        integration="trapezoid_table",
        table_dt=table_dt,
    )
    dof, batch = int(rng.integers(1, 8)), int(rng.integers(1, 6))
    gen = torch.Generator().manual_seed(seed)
    weight_std = 1.0 if auto_scale else 50.0  # auto-scaled weights are O(1), raw ones O(basis^-1)
    params = torch.randn(batch, dof * (num_basis + 1), generator=gen, dtype=F64) * weight_std
    y0 = torch.randn(batch, dof, generator=gen, dtype=F64)
    dy0 = (
        torch.zeros(batch, dof, dtype=F64) if rng.random() < 0.4 else torch.randn(batch, dof, generator=gen, dtype=F64)
    )
    return config, grid, dof, params, y0, dy0


@pytest.mark.parametrize("seed", range(20))
def test_trapezoid_table_mode_matches_mp_pytorch(seed: int) -> None:
    config, grid, dof, params, y0, dy0 = random_case(seed)
    pos, vel = ProDMPDecoder(config, grid, dof).double().decode(params, y0, dy0)
    want_pos, want_vel = oracle(config, grid, dof, params, y0, dy0)
    assert pos.shape == want_pos.shape == (params.shape[0], grid.steps, dof)
    pos_err, vel_err = (pos - want_pos).abs().max().item(), (vel - want_vel).abs().max().item()
    assert pos_err <= 1e-5 and vel_err <= 1e-4  # the acceptance criterion
    # and in fact agreement to rounding error, relative to the trajectory's size
    assert pos_err <= 1e-11 * max(1.0, want_pos.abs().max().item())
    assert vel_err <= 1e-11 * max(1.0, want_vel.abs().max().item())


@pytest.mark.parametrize(
    "overrides",
    [dict(), dict(num_basis=6, alpha=40.0, relative_goal=False), dict(num_basis=8, auto_scale_basis=True)],
)
def test_exact_mode_is_the_limit_of_mp_pytorch_as_its_table_step_shrinks(overrides: dict) -> None:
    """mp-pytorch's trapezoid table is second order: its distance to the exact decoder must fall ~4x per
    halving of its table step (at grid times on table points, so interpolation adds nothing). The
    exact decoder takes the same table_dt, which only sets where auto_scale_basis samples the maxima."""
    grid, dof = TimeGrid(dt=0.04, steps=20), 3
    gen = torch.Generator().manual_seed(7)
    num_basis = overrides.get("num_basis", 10)
    params = torch.randn(2, dof * (num_basis + 1), generator=gen, dtype=F64)
    y0, dy0 = torch.randn(2, dof, generator=gen, dtype=F64), torch.randn(2, dof, generator=gen, dtype=F64)
    errors = []
    for table_dt in (0.004, 0.002):
        config = ProDMPConfig(table_dt=table_dt, **overrides)
        pos, vel = ProDMPDecoder(config, grid, dof).double().decode(params, y0, dy0)
        want_pos, want_vel = oracle(config, grid, dof, params, y0, dy0)
        errors.append(((pos - want_pos).abs().max().item(), (vel - want_vel).abs().max().item()))
    (pos_coarse, vel_coarse), (pos_fine, vel_fine) = errors
    assert 3.5 < pos_coarse / pos_fine < 4.5
    assert 3.5 < vel_coarse / vel_fine < 4.5
    scale = max(1.0, pos.abs().max().item())
    assert pos_fine < 1e-3 * scale


def test_exact_quadrature_is_converged_and_velocity_is_the_derivative() -> None:
    config = ProDMPConfig(num_basis=25, basis_bandwidth_factor=6.0, alpha=70.0, alpha_phase=4.0)
    phases = torch.linspace(0, 3, 301, dtype=F64)
    base = prodmp_basis.exact_phase_basis(phases, config)
    density = prodmp_basis._panel_density
    try:
        prodmp_basis._panel_density = lambda cfg: 8 * density(cfg)
        fine = prodmp_basis.exact_phase_basis(phases, config)
    finally:
        prodmp_basis._panel_density = density
    assert (base.pos - fine.pos).abs().max() < 1e-14
    assert (base.vel - fine.vel).abs().max() < 1e-13
    step = 1e-6
    ahead = prodmp_basis.exact_phase_basis(phases[1:-1] + step, config).pos
    behind = prodmp_basis.exact_phase_basis(phases[1:-1] - step, config).pos
    torch.testing.assert_close((ahead - behind) / (2 * step), base.vel[1:-1], atol=1e-8, rtol=0)


def test_exact_velocity_is_the_time_derivative_of_position() -> None:
    decoder = ProDMPDecoder(ProDMPConfig(), TimeGrid(dt=0.1, steps=16), dof=2).double()
    gen = torch.Generator().manual_seed(3)
    params = torch.randn(1, decoder.num_params, generator=gen, dtype=F64) * 30
    y0, dy0 = torch.randn(1, 2, generator=gen, dtype=F64), torch.randn(1, 2, generator=gen, dtype=F64)
    times, step = torch.tensor([0.05, 0.4, 1.1, 1.6, 2.5], dtype=F64), 1e-6
    _, vel = decoder.decode_at(params, y0, dy0, times)
    ahead, _ = decoder.decode_at(params, y0, dy0, times + step)
    behind, _ = decoder.decode_at(params, y0, dy0, times - step)
    torch.testing.assert_close((ahead - behind) / (2 * step), vel, atol=1e-6 * vel.abs().max().item(), rtol=0)


@pytest.mark.parametrize("integration", ["exact", "trapezoid_table"])
@pytest.mark.parametrize("relative_goal", [True, False])
def test_boundary_conditions_hold_at_t0(integration: str, relative_goal: bool) -> None:
    config = ProDMPConfig(integration=integration, relative_goal=relative_goal, auto_scale_basis=True)
    decoder = ProDMPDecoder(config, TimeGrid(dt=0.1, steps=12), dof=4).double()
    gen = torch.Generator().manual_seed(11)
    params = torch.randn(5, decoder.num_params, generator=gen, dtype=F64) * 10
    y0, dy0 = torch.randn(5, 4, generator=gen, dtype=F64), torch.randn(5, 4, generator=gen, dtype=F64) * 3
    pos, vel = decoder.decode_at(params, y0, dy0, [0.0])
    assert (pos[:, 0] - y0).abs().max() < 1e-9
    assert (vel[:, 0] - dy0).abs().max() < 1e-9
    # decode_at on the grid is decode
    grid_pos, grid_vel = decoder.decode(params, y0, dy0)
    at_pos, at_vel = decoder.decode_at(params, y0, dy0, decoder.grid.times())
    torch.testing.assert_close(at_pos, grid_pos, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(at_vel, grid_vel, atol=1e-12, rtol=1e-12)


@pytest.mark.parametrize("relative_goal", [True, False])
def test_relative_goal_makes_the_plan_translation_invariant(relative_goal: bool) -> None:
    decoder = ProDMPDecoder(ProDMPConfig(relative_goal=relative_goal), TimeGrid(dt=0.1, steps=16), 3).double()
    gen = torch.Generator().manual_seed(5)
    params = torch.randn(2, decoder.num_params, generator=gen, dtype=F64)
    y0, dy0 = torch.randn(2, 3, generator=gen, dtype=F64), torch.randn(2, 3, generator=gen, dtype=F64)
    shift = torch.tensor([[1.5, -2.0, 0.25]], dtype=F64)
    pos, vel = decoder.decode(params, y0, dy0)
    moved_pos, moved_vel = decoder.decode(params, y0 + shift, dy0)
    invariant = torch.allclose(moved_pos, pos + shift[:, None, :], atol=1e-12)
    assert invariant == relative_goal
    if relative_goal:
        torch.testing.assert_close(moved_vel, vel, atol=1e-12, rtol=0)


def test_goal_is_reached_when_the_forcing_weights_are_zero() -> None:
    config = ProDMPConfig(relative_goal=False, tau=0.5)  # 4 tau later the spring has settled
    decoder = ProDMPDecoder(config, TimeGrid(dt=0.1, steps=20), dof=2).double()
    goal = torch.tensor([[0.7, -1.2]], dtype=F64)
    params = torch.zeros(1, 2, config.num_basis + 1, dtype=F64)
    params[..., -1] = goal
    pos, vel = decoder.decode(params.reshape(1, -1), torch.zeros(1, 2, dtype=F64), torch.zeros(1, 2, dtype=F64))
    torch.testing.assert_close(pos[:, -1], goal, atol=1e-6, rtol=0)
    assert vel[:, -1].abs().max() < 1e-4


def test_trapezoid_table_refuses_what_mp_pytorch_gets_wrong() -> None:
    with pytest.raises(ValueError, match="whole number of steps"):
        ProDMPDecoder(ProDMPConfig(integration="trapezoid_table", tau=0.555), TimeGrid(0.1, 5), 1)
    decoder = ProDMPDecoder(ProDMPConfig(integration="trapezoid_table"), TimeGrid(0.1, 5), 1)
    zeros = torch.zeros(1, 1)
    with pytest.raises(ValueError, match="covers times up to"):
        decoder.decode_at(torch.zeros(1, decoder.num_params), zeros, zeros, [3.5])


def test_config_validation() -> None:
    assert ProDMPConfig().model_dump()["relative_goal"] is True
    with pytest.raises(ValidationError, match="num_bases"):
        ProDMPConfig(num_bases=10)
    with pytest.raises(ValidationError, match="num_basis_outside"):
        ProDMPConfig(num_basis=4, num_basis_outside=2)
    with pytest.raises(ValidationError):
        ProDMPConfig(integration="simpson")
    with pytest.raises(ValidationError):
        ProDMPConfig(alpha=0)
    config = ProDMPConfig()
    with pytest.raises(ValidationError):
        config.tau = -1.0  # validate_assignment
