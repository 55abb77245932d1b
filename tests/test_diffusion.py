"""Noise schedules, preconditioning identities and ODE samplers on a known distribution."""

from __future__ import annotations

import math

import pytest
import torch

from fodmp_cli.models.diffusion import (
    Preconditioning,
    geometric_sigmas,
    karras_sigmas,
    network_calls,
    ode_step,
    sample_ode,
    sample_training_sigma,
)

SIGMAS = torch.tensor([0.01, 0.05, 0.5, 1.0, 5.0, 80.0], dtype=torch.float64)


def test_edm_preconditioning_gives_unit_variance_input_and_target() -> None:
    p = Preconditioning("edm", sigma_data=0.5)
    c_skip, c_out, c_in, _ = p.coefficients(SIGMAS)
    sd2 = 0.25
    assert torch.allclose(c_in**2 * (SIGMAS**2 + sd2), torch.ones_like(SIGMAS))
    # Var of the effective target (x0 - c_skip x) / c_out, x0 ~ (0, sd^2), x = x0 + sigma n.
    target_var = (sd2 * (1 - c_skip) ** 2 + c_skip**2 * SIGMAS**2) / c_out**2
    assert torch.allclose(target_var, torch.ones_like(SIGMAS))
    assert torch.allclose(p.loss_weight(SIGMAS), 1 / c_out**2)


def test_mpd_preconditioning_outputs_the_network_directly() -> None:
    p = Preconditioning("mpd", sigma_data=0.5)
    c_skip, c_out, c_in, c_noise = p.coefficients(SIGMAS)
    assert torch.all(c_skip == 0) and torch.all(c_out == 1)
    assert torch.allclose(c_in, 1 / torch.sqrt(SIGMAS**2 + 0.25))
    assert torch.allclose(c_noise, torch.log(SIGMAS) / 4)
    assert torch.all(p.loss_weight(SIGMAS) == 1)


def test_schedules() -> None:
    g = geometric_sigmas(10.0, 0.05, 5)
    assert len(g) == 6 and g[-1] == 0
    assert math.isclose(g[0], 10.0) and math.isclose(g[-2], 0.05)
    ratios = g[1:-1] / g[:-2]
    assert torch.allclose(ratios, ratios[0].expand_as(ratios))
    k = karras_sigmas(80.0, 0.002, 18)
    assert math.isclose(k[0], 80.0, rel_tol=1e-12) and math.isclose(k[-1], 0.002, rel_tol=1e-9)
    assert torch.all(k[1:] < k[:-1])
    assert network_calls(10, "euler") == 10 and network_calls(10, "heun") == 19


def test_training_sigma_is_log_normal() -> None:
    gen = torch.Generator().manual_seed(0)
    s = sample_training_sigma(gen, 20000, -1.2, 1.2)
    logs = torch.log(s)
    assert abs(float(logs.mean()) + 1.2) < 0.05 and abs(float(logs.std()) - 1.2) < 0.05


# A 1-D Gaussian mixture whose exact denoiser E[x0 | x_sigma] is known in closed form.
MEANS = torch.tensor([-1.0, 0.5, 2.0], dtype=torch.float64)
STDS = torch.tensor([0.1, 0.2, 0.15], dtype=torch.float64)
WEIGHTS = torch.tensor([0.2, 0.5, 0.3], dtype=torch.float64)


def mixture_denoiser(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    s = sigma.view(-1, 1)
    var = STDS**2 + s**2  # [B, K]
    logp = torch.log(WEIGHTS) - 0.5 * torch.log(var) - 0.5 * (x.view(-1, 1) - MEANS) ** 2 / var
    resp = torch.softmax(logp, dim=1)
    post_mean = MEANS + STDS**2 / var * (x.view(-1, 1) - MEANS)
    return (resp * post_mean).sum(dim=1).view_as(x)


@pytest.mark.parametrize(("solver", "steps"), [("euler", 200), ("heun", 40)])
def test_ode_sampler_recovers_gaussian_mixture(solver: str, steps: int) -> None:
    gen = torch.Generator().manual_seed(1)
    n = 20000
    sigmas = torch.cat([karras_sigmas(40.0, 0.002, steps), torch.zeros(1, dtype=torch.float64)])
    x = torch.randn(n, 1, generator=gen, dtype=torch.float64) * sigmas[0]
    samples = sample_ode(mixture_denoiser, x, sigmas, solver).view(-1)
    # Assign each sample to its nearest component: the mixture weights must come back.
    nearest = torch.argmin((samples.view(-1, 1) - MEANS).abs(), dim=1)
    fractions = torch.bincount(nearest, minlength=3).double() / n
    assert torch.allclose(fractions, WEIGHTS, atol=0.02), fractions
    for k in range(3):
        members = samples[nearest == k]
        assert abs(float(members.mean()) - float(MEANS[k])) < 0.03
        assert abs(float(members.std()) - float(STDS[k])) < 0.04


def test_too_few_steps_do_not_recover_the_mixture() -> None:
    """The sampler test can fail: one Euler step from pure noise collapses onto the mean."""
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(5000, 1, generator=gen, dtype=torch.float64) * 40.0
    sigmas = torch.tensor([40.0, 0.0], dtype=torch.float64)
    samples = sample_ode(mixture_denoiser, x, sigmas, "euler").view(-1)
    assert float(samples.std()) < 0.2


def test_heun_step_is_second_order() -> None:
    # dx/dsigma = (x - D)/sigma with D = 0 has the exact solution x(s) = x0 * s / s0.
    x = torch.ones(1, 1, dtype=torch.float64)
    out_euler = ode_step(lambda v, s: torch.zeros_like(v), x, 2.0, 1.0, "euler")
    out_heun = ode_step(lambda v, s: torch.zeros_like(v), x, 2.0, 1.0, "heun")
    assert torch.allclose(out_euler, torch.full_like(x, 0.5))
    assert torch.allclose(out_heun, torch.full_like(x, 0.5))
    # D = x/2: exact solution x(s) = x0 * sqrt(s / s0); Heun is closer than Euler.
    exact = math.sqrt(0.5)
    e = float(ode_step(lambda v, s: v / 2, x, 2.0, 1.0, "euler"))
    h = float(ode_step(lambda v, s: v / 2, x, 2.0, 1.0, "heun"))
    assert abs(h - exact) < abs(e - exact) / 2
