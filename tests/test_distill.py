"""Consistency distillation: the boundary condition, and one-step samples matching the teacher's."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import torch

from fodmp_cli.data.windows import Windows, within_episode_spread
from fodmp_cli.models.denoiser import build_denoiser
from fodmp_cli.models.diffusion import geometric_sigmas, ode_step, sample_ode
from fodmp_cli.models.student import build_student, decoder_noise_basis
from fodmp_cli.recipe import DistillSection, NetworkSection
from fodmp_cli.stages.distill import _weight_shape
from fodmp_cli.stages.metadata import student_model_meta
from fodmp_cli.train.distill_task import (
    ConsistencyDistillationTask,
    distill_emas,
    projected_parameter_noise,
    pseudo_huber,
)
from fodmp_cli.train.loop import TrainSettings, train

STEPS = 8


def model_meta(variant: str = "trajectory", parametrization: str = "teacher_init", decoder: str = "prodmp") -> dict:
    config = {"num_basis": 4} if decoder == "prodmp" else {}
    return {
        "decoder": {"name": decoder, "config": config},
        "grid": {"dt": 0.1, "steps": STEPS},
        "dof": 1,
        "obs_steps": 1,
        "obs_dim": 1,
        "network": {
            "kind": "mlp",
            "width": 64,
            "depth": 2,
            "heads": 1,
            "ff_mult": 1,
            "dropout": 0.0,
            "sigma_embedding": 16,
        },
        "precond": {"kind": "edm" if decoder == "chunk" else "mpd", "sigma_data": 0.5},
        "student": {
            "variant": variant,
            "parametrization": parametrization,
            "sigma_min": 0.05,
            "sigma_max": 5.0,
            "sigma_data": 0.5,
            "carries_teacher": False,
        },
    }


class Recording(torch.nn.Module):
    """Wraps a student the way DDP does (``.module``) and keeps each call's ``(inp, obs, y0, dy0, sigma)``."""

    def __init__(self, student: torch.nn.Module, calls: list) -> None:
        super().__init__()
        self.module, self.calls = student, calls

    def forward(self, inp, obs, y0, dy0, sigma):
        self.calls.append(tuple(t.detach().clone() for t in (inp, obs, y0, dy0, sigma)))
        return self.module(inp, obs, y0, dy0, sigma)


@pytest.mark.parametrize("parametrization", ["teacher_init", "song"])
@pytest.mark.parametrize("decoder", ["prodmp", "chunk"])
def test_student_is_the_identity_at_sigma_min(parametrization: str, decoder: str) -> None:
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    obs, y0, dy0 = (
        torch.randn(5, 1, 1, dtype=torch.float64),
        torch.randn(5, 1, dtype=torch.float64),
        torch.randn(5, 1, dtype=torch.float64),
    )
    sigma_min = torch.full((5,), 0.05, dtype=torch.float64)
    paper = build_student(model_meta("paper", parametrization, decoder)).double()
    theta = torch.randn(5, paper.decoder.num_params, generator=gen, dtype=torch.float64)
    assert torch.equal(paper(theta, obs, y0, dy0, sigma_min), theta)
    assert torch.equal(paper(theta, obs, y0, dy0, 0.05), theta)  # planning's one-float-level path
    traj_student = build_student(model_meta("trajectory", parametrization, decoder)).double()
    x, _ = traj_student.decode(theta, y0, dy0)
    out = traj_student(x, obs, y0, dy0, sigma_min)
    assert torch.allclose(traj_student.decode(out, y0, dy0)[0], x, atol=1e-9)
    # ... and not the identity above sigma_min
    assert not torch.allclose(paper(theta, obs, y0, dy0, sigma_min * 10), theta)


@pytest.mark.parametrize("variant", ["trajectory", "paper"])
@pytest.mark.parametrize("decoder", ["prodmp", "chunk"])
def test_one_float_level_matches_per_sample_levels(variant: str, decoder: str) -> None:
    """Planning passes one Python float per noise level; training passes ``[B]`` tensors: same function."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    meta = model_meta(variant, "song", decoder)
    student, teacher = build_student(meta).double().eval(), build_denoiser(meta).double().eval()
    with torch.no_grad():
        for p in [*student.parameters(), *teacher.parameters()]:
            p.add_(0.1 * torch.randn_like(p))
    obs, y0, dy0 = (torch.randn(3, *shape, generator=gen, dtype=torch.float64) for shape in ((1, 1), (1,), (1,)))
    x = torch.randn(3, STEPS, 1, generator=gen, dtype=torch.float64)
    inp = (
        x if variant == "trajectory" else torch.randn(3, student.decoder.num_params, generator=gen, dtype=torch.float64)
    )
    for sigma in (0.05, 0.7, 5.0):
        per_sample = torch.full((3,), sigma, dtype=torch.float64)
        with torch.inference_mode():
            torch.testing.assert_close(student(inp, obs, y0, dy0, sigma), student(inp, obs, y0, dy0, per_sample))
            torch.testing.assert_close(teacher(x, obs, y0, dy0, sigma), teacher(x, obs, y0, dy0, per_sample))
    sigmas = geometric_sigmas(5.0, 0.05, 4)
    with torch.inference_mode():
        fast = teacher.sample(obs, y0, dy0, sigmas, "heun", torch.Generator().manual_seed(3))
        noise = torch.randn(3, STEPS, 1, generator=torch.Generator().manual_seed(3)).double() * float(sigmas[0])
        end = sample_ode(lambda v, s: teacher(v, obs, y0, dy0, s), noise, sigmas[:-1], "heun")
        last = torch.full((3,), float(sigmas[-2]), dtype=torch.float64)
        params = teacher.param_net(end, obs, y0, dy0, last)
        if teacher.precond.kind == "edm":
            c_skip, c_out, _, _ = teacher.precond.coefficients(last)
            pos, _ = teacher.decode(params, y0, dy0)
            params = teacher.decoder.fit(c_skip.view(-1, 1, 1) * end + c_out.view(-1, 1, 1) * pos, y0, dy0)
    torch.testing.assert_close(fast, params)


def test_pseudo_huber_is_quadratic_near_zero_and_linear_far_away() -> None:
    small = torch.full((1, 4), 1e-5)
    big = torch.full((1, 4), 10.0)
    c = 0.00054 * 2
    assert abs(float(pseudo_huber(small)) - 4e-10 / (2 * c)) < 1e-9  # |d|^2 / 2c near zero
    assert abs(float(pseudo_huber(big)) - 20.0) < 1e-2


@pytest.mark.parametrize("decoder", ["prodmp", "bspline", "chunk"])
def test_noise_basis_is_an_orthonormal_basis_of_the_decoders_range(decoder: str) -> None:
    meta = model_meta("paper", decoder=decoder)
    meta["dof"] = 2
    dec = build_denoiser(meta).decoder
    q = decoder_noise_basis(dec).double()
    rank = min(STEPS * 2, dec.num_params)  # B-spline: more control points than positions
    assert q.shape == (STEPS * 2, rank)
    torch.testing.assert_close(q.T @ q, torch.eye(rank, dtype=torch.float64), atol=1e-6, rtol=0)
    # Every position the decoder can produce (from zero initial state) lies in span(Q): projecting leaves it alone.
    params = torch.randn(7, dec.num_params)
    zeros = torch.zeros(7, 2)
    pos = dec.decode(params, zeros, zeros)[0].reshape(7, -1).double()
    torch.testing.assert_close((pos @ q) @ q.T, pos, atol=1e-4 * float(pos.abs().max()), rtol=0)


@pytest.mark.parametrize("top_input", ["teacher_estimate", "inference_noise", "noise_projection"])
def test_paper_student_reads_the_teacher_estimate_or_inference_noise_at_the_top_level(top_input: str) -> None:
    torch.manual_seed(0)
    meta = model_meta("paper")
    meta["student"]["top_noise_projection"] = top_input == "noise_projection"
    teacher, student = build_denoiser(meta).eval(), build_student(meta)
    cfg = DistillSection(grid_size=4, experimental={"variant": "paper", "paper_top_input": top_input})
    windows = bimodal_windows(64, torch.Generator().manual_seed(0))
    task = ConsistencyDistillationTask(windows, None, teacher, cfg)
    seen: list[tuple[torch.Tensor, ...]] = []
    batch = task.sample_batch(torch.Generator().manual_seed(1), 256, torch.device("cpu"))
    task._consistency_loss(Recording(student, seen), student, batch, torch.Generator().manual_seed(2))
    inp, top = seen[0][0], seen[0][4] == cfg.sigma_max
    assert 0 < int(top.sum()) < 256
    # The teacher's estimate of one noisy trajectory is the same function everywhere below the top level ...
    estimate_std = float(inp[~top].std())
    if top_input == "teacher_estimate":
        assert float(inp[top].std()) < 3 * estimate_std
        return
    # ... while N(0, I) parameter noise at the top level has unit spread.
    assert abs(float(inp[top].std()) - 1.0) < 0.15 and estimate_std < 0.7
    # noise_projection: it is the very noise tau_T was made with, in the decoder-range basis (the loss draws the
    # levels, then the noise, from its generator).
    replay = torch.Generator().manual_seed(2)
    torch.randint(0, cfg.grid_size - cfg.skip, (256,), generator=replay)
    noise = torch.randn(batch["traj"].shape, generator=replay).reshape(256, -1)
    projected = projected_parameter_noise(noise, decoder_noise_basis(student.decoder), inp.shape[1], replay)
    matches = torch.isclose(inp[top], projected[top], atol=1e-5).all()
    assert bool(matches) == (top_input == "noise_projection")


def test_top_level_input_follows_the_inference_noise_unless_set() -> None:
    assert DistillSection().experimental.top_input == "noise_projection"
    assert (
        DistillSection(experimental={"paper_inference_noise": "teacher_estimate"}).experimental.top_input
        == "teacher_estimate"
    )
    assert (
        DistillSection(experimental={"paper_top_input": "teacher_estimate"}).experimental.top_input
        == "teacher_estimate"
    )  # Algorithm 1 literally
    for top in ("inference_noise", "noise_projection"):
        with pytest.raises(ValueError, match=f"paper_top_input: {top}"):
            DistillSection(experimental={"paper_top_input": top, "paper_inference_noise": "teacher_estimate"})


def bimodal_windows(n: int, generator: torch.Generator) -> Windows:
    """1-DoF plans from 0 that rise to +0.8 or fall to -0.8 (equal odds) along a smooth profile."""
    sign = torch.where(torch.rand(n, generator=generator) < 0.5, -1.0, 1.0)
    t = torch.linspace(1 / STEPS, 1, STEPS)
    profile = 0.8 * (3 * t**2 - 2 * t**3)
    traj = (sign.view(-1, 1) * profile.view(1, -1)).unsqueeze(-1)
    zeros = torch.zeros(n, 1)
    return Windows(obs=torch.zeros(n, 1, 1), traj=traj, y0=zeros, dy0=zeros.clone(), episode=torch.zeros(n))


class _Task:
    def __init__(self, windows: Windows) -> None:
        self.windows = windows

    def sample_batch(self, generator, batch_size, device):
        index = torch.randint(len(self.windows), (batch_size,), generator=generator)
        return self.windows.select(index)

    def loss(self, model, batch, emas, generator):
        sigma = torch.exp(-1.2 + 1.2 * torch.randn(batch["traj"].shape[0], generator=generator))
        noisy = batch["traj"] + sigma.view(-1, 1, 1) * torch.randn(batch["traj"].shape, generator=generator)
        out = model(noisy, batch["obs"], batch["y0"], batch["dy0"], sigma)
        return ((out - batch["traj"]) ** 2).mean(), {}

    def validation_loss(self, model, generator, device):
        return None


def settings(steps: int, lr: float, extra: dict[str, float] | None = None) -> TrainSettings:
    return TrainSettings(
        steps=steps,
        batch_size=128,
        lr=lr,
        betas=(0.9, 0.999),
        weight_decay=0.0,
        warmup_steps=20,
        grad_clip=1.0,
        ema_decay=0.99,
        checkpoint_every=10_000,
        log_every=100,
        seed=0,
        extra_emas=extra or {},
    )


def end_statistics(end: torch.Tensor) -> tuple[float, float]:
    """(fraction of plans ending above 0, mean distance of the end point to the nearest mode)."""
    return float((end > 0).double().mean()), float((end.abs() - 0.8).abs().mean())


@pytest.mark.parametrize(
    ("variant", "top_input", "endpoint_weight", "own_width"),
    [
        ("trajectory", None, 0.0, None),
        ("paper", "teacher_estimate", 0.0, None),
        ("paper", "inference_noise", 0.0, None),
        ("paper", "noise_projection", 0.0, None),
        ("paper", "noise_projection", 1.0, None),
        # distill.network: a half-width student of its own, from a fresh initialisation instead of the teacher's.
        ("paper", "noise_projection", 1.0, 32),
    ],
)
def test_one_step_student_matches_teacher_distribution(
    tmp_path: Path, variant: str, top_input: str | None, endpoint_weight: float, own_width: int | None
) -> None:
    gen = torch.Generator().manual_seed(0)
    windows = bimodal_windows(512, gen)
    torch.manual_seed(0)
    teacher = build_denoiser(model_meta())
    teacher = train(teacher, _Task(windows), settings(400, 3e-3), tmp_path / "teacher", quiet=True).ema.eval()

    obs, zeros = torch.zeros(2000, 1, 1), torch.zeros(2000, 1)
    sample_gen = torch.Generator().manual_seed(1)
    params = teacher.sample(obs, zeros, zeros, geometric_sigmas(5.0, 0.05, 10).float(), "euler", sample_gen)
    teacher_end = teacher.decode(params, zeros, zeros)[0][:, -1, 0]
    frac, err = end_statistics(teacher_end)
    assert 0.35 < frac < 0.65 and err < 0.25, (frac, err)  # the teacher itself has learned both modes

    cfg = DistillSection(
        steps=400,
        grid_size=10,
        sigma_min=0.05,
        sigma_max=5.0,
        teacher_solver="heun",
        target_ema=0.95,
        endpoint_weight=endpoint_weight,
        experimental={"variant": variant, **({"paper_top_input": top_input} if top_input else {})},
    )
    meta = model_meta(variant)
    meta["student"]["top_noise_projection"] = top_input == "noise_projection"
    if own_width is None:
        student = build_student(meta)
        student.net.load_state_dict(teacher.net.state_dict())
    else:
        meta["network"] = {**meta["network"], "width": own_width}
        student = build_student(meta)
        assert student.net.inp.weight.shape[0] == own_width
    # variant paper starts from the paper's theta_T ~ N(0, I); variant trajectory from N(0, sigma_max^2 I) trajectories
    sampler = {"steps": 1, "grid_size": 10, "noise": "trajectory" if variant == "trajectory" else "standard_normal"}

    def student_end(model) -> torch.Tensor:
        p = model.plan_params(obs, zeros, zeros, sampler, torch.Generator().manual_seed(2))
        return model.decode(p, zeros, zeros)[0][:, -1, 0]

    # Untrained student: one step from sigma_max collapses towards the mean (teacher-initialised), or near 0 (fresh).
    frac0, err0 = end_statistics(student_end(student.eval()))
    assert err0 > 0.4, (frac0, err0)

    teacher_sampler = {"solver": "euler", "steps": 10, "sigma_min": 0.05, "sigma_max": 5.0}
    task = ConsistencyDistillationTask(windows, None, teacher, cfg, teacher_sampler)
    # A fresh network learns the teacher's map from scratch: twice the steps, at a higher rate.
    student_steps, student_lr = (400, 1e-3) if own_width is None else (800, 3e-3)
    trained = train(
        student.train(), task, settings(student_steps, student_lr, {"target": 0.95}), tmp_path / "student", quiet=True
    ).ema.eval()
    frac1, err1 = end_statistics(student_end(trained))
    if top_input == "noise_projection":
        # Which mode the student picks for the parameter noise that stands for trajectory noise z, against the
        # mode the teacher's 10 steps reach from z itself.
        z = torch.randn(2000, STEPS, 1, generator=torch.Generator().manual_seed(4))
        with torch.no_grad():
            theta = projected_parameter_noise(z, trained.top_noise_basis, trained.decoder.num_params, torch.Generator())
            mine = trained.decode(trained(theta, obs, zeros, zeros, 5.0), zeros, zeros)[0][:, -1, 0]
        teacher_from_z = teacher.sample(obs, zeros, zeros, geometric_sigmas(5.0, 0.05, 10).float(), "euler", noise=z)
        theirs = teacher.decode(teacher_from_z, zeros, zeros)[0][:, -1, 0]
        same_mode = float(((mine > 0) == (theirs > 0)).double().mean())
        # The student has learned the teacher's noise-to-plan map, not only its two modes (0.5 by chance).
        assert same_mode > 0.9, same_mode
    if top_input == "inference_noise":
        # The documented trade-off: trained on N(0, I) at the top level, whose draws say nothing about the mode,
        # the student returns the teacher's mean plan for the observation; here, between the two modes.
        assert err1 > 0.5, (frac1, err1)
        return
    # One network call now reproduces the teacher's 10-step distribution: both modes, as sharp.
    assert 0.3 < frac1 < 0.7 and err1 < 0.25 and abs(err1 - err) < 0.1, (frac1, err1, err)


def test_noise_projection_student_stores_its_basis_and_round_trips() -> None:
    """Q is not unique (repeated singular values), so the basis the student trained with travels in its file."""
    torch.manual_seed(0)
    cfg = DistillSection(experimental={"paper_top_input": "noise_projection"})
    meta = student_model_meta(model_meta("paper"), cfg, 0.5)
    assert meta["student"]["top_noise_projection"] is True
    first, second = build_student(meta).eval(), build_student(meta).eval()
    assert first.top_noise_basis is not None and "top_noise_basis" in first.state_dict()
    second.top_noise_basis.mul_(-1)  # another valid basis: loading must restore the stored one
    second.load_state_dict(first.state_dict(), strict=True)
    obs, zeros = torch.randn(6, 1, 1), torch.zeros(6, 1)
    sampler = {"steps": 1, "grid_size": 10, "noise": "standard_normal"}
    plans = [m.plan_params(obs, zeros, zeros, sampler, torch.Generator().manual_seed(3)) for m in (first, second)]
    torch.testing.assert_close(plans[0], plans[1])
    # Students of the other readings carry no basis and keep the tensors they always had.
    plain = build_student(
        student_model_meta(
            model_meta("paper"), DistillSection(experimental={"paper_top_input": "inference_noise"}), 0.5
        )
    )
    assert plain.top_noise_basis is None and "top_noise_basis" not in plain.state_dict()


def test_a_student_network_of_its_own_is_recorded_beside_the_teachers() -> None:
    """distill.network: the student's file records its own network, and a carried teacher keeps the teacher's."""
    teacher_model = {k: v for k, v in model_meta("paper").items() if k != "student"}
    own = NetworkSection(width=32, depth=1, sigma_embedding=16)
    cfg = DistillSection(network=own, experimental={"paper_inference_noise": "teacher_estimate"})
    meta = student_model_meta(teacher_model, cfg, 0.5)
    assert meta["network"] == own.model_dump() and meta["student"]["teacher_network"] == teacher_model["network"]
    assert meta["student"]["own_network"] is True
    student = build_student(meta)
    assert student.net.inp.weight.shape[0] == 32 and len(student.net.blocks) == 1
    assert student.teacher_net is not None and student.teacher_net.inp.weight.shape[0] == 64
    # Without distill.network the student is the teacher's network; files from before it have no teacher_network.
    same = student_model_meta(
        teacher_model, DistillSection(experimental={"paper_inference_noise": "teacher_estimate"}), 0.5
    )
    assert same["network"] == teacher_model["network"] and same["student"]["own_network"] is False
    del same["student"]["teacher_network"]
    assert build_student(same).teacher_net.inp.weight.shape[0] == 64


def test_a_carried_teacher_stays_in_eval_mode_while_the_student_trains() -> None:
    """A dropout teacher's estimate (teacher_estimate) must not become a dropout draw when the loop calls train()."""
    meta = student_model_meta(
        {k: v for k, v in model_meta("paper").items() if k != "student"},
        DistillSection(experimental={"paper_inference_noise": "teacher_estimate"}),
        0.5,
    )
    meta["student"]["teacher_network"] = {**meta["network"], "dropout": 0.5}
    assert not build_student(meta).teacher_net.training  # frozen from the start, before any train()/eval()
    student = build_student(meta).train()
    assert student.training and student.net.training and not student.teacher_net.training
    x, obs, zeros = torch.randn(4, STEPS, 1), torch.randn(4, 1, 1), torch.zeros(4, 1)
    first, second = (student.teacher_params(x, obs, zeros, zeros, 1.0) for _ in range(2))
    torch.testing.assert_close(first, second)
    student.eval().train()
    assert student.net.training and not student.teacher_net.training


def test_an_initialising_teacher_must_share_the_fields_its_weights_depend_on() -> None:
    mlp = NetworkSection(width=32, depth=1).model_dump()
    assert _weight_shape(mlp) == _weight_shape({**mlp, "dropout": 0.1, "heads": 1, "ff_mult": 2})
    assert _weight_shape(mlp) != _weight_shape({**mlp, "width": 64})
    transformer = NetworkSection(kind="transformer", width=32, depth=1).model_dump()
    assert _weight_shape(transformer) != _weight_shape({**transformer, "ff_mult": 2})
    # A transformer's heads split the same weights another way: they would load, and mean something else.
    assert _weight_shape(transformer) != _weight_shape({**transformer, "heads": 8})


@pytest.mark.parametrize("decoder", ["prodmp", "bspline", "chunk"])
def test_top_level_parameter_noise_is_read_as_the_in_range_trajectory_noise(decoder: str) -> None:
    meta = model_meta("paper", decoder=decoder)
    meta["dof"], meta["student"]["top_noise_projection"] = 2, True
    student = build_student(meta).eval()
    z = torch.randn(5, STEPS, 2)
    zeros = torch.zeros(5, 2)
    theta = projected_parameter_noise(z, student.top_noise_basis, student.decoder.num_params, torch.Generator())
    read = student._paper_input_trajectory(theta, zeros, zeros, student.sigma_max)
    # Q Q^T z is z's least-squares projection on what the decoder can produce: decode(fit(z)) from rest.
    in_range = student.decode(student.decoder.fit(z, zeros, zeros), zeros, zeros)[0]
    torch.testing.assert_close(read, student.sigma_max * in_range, atol=1e-4, rtol=1e-4)
    below = student._paper_input_trajectory(theta, zeros, zeros, 1.0)
    torch.testing.assert_close(below, student.decode(theta, zeros, zeros)[0])
    levels = torch.tensor([student.sigma_max, 1.0, student.sigma_max, 0.05, 2.0])
    mixed = student._paper_input_trajectory(theta, zeros, zeros, levels)
    top = levels == student.sigma_max
    torch.testing.assert_close(mixed[top], read[top])
    torch.testing.assert_close(mixed[~top], below[~top])


def test_teacher_substeps_follow_the_ode_across_the_skip_interval() -> None:
    torch.manual_seed(0)
    teacher = build_denoiser(model_meta("paper")).eval()
    windows = bimodal_windows(16, torch.Generator().manual_seed(0))
    batch = ConsistencyDistillationTask(windows, None, teacher, DistillSection()).sample_batch(
        torch.Generator().manual_seed(1), 16, torch.device("cpu")
    )
    x = torch.randn(batch["traj"].shape) * 3.0
    t_from, t_to = torch.full((16,), 3.0), torch.full((16,), 0.3)

    def denoise(xt, s):
        return teacher(xt, batch["obs"], batch["y0"], batch["dy0"], s)

    def ode(substeps: int) -> torch.Tensor:
        task = ConsistencyDistillationTask(
            windows, None, teacher, DistillSection(experimental={"teacher_substeps": substeps})
        )
        with torch.no_grad():
            return task._teacher_ode(batch, x, t_from, t_to)

    with torch.no_grad():
        one = ode_step(denoise, x, t_from, t_to, "heun")  # Algorithm 1's single step
        levels = [3.0, 3.0 * 0.1 ** (1 / 3), 3.0 * 0.1 ** (2 / 3), 0.3]
        three = x
        for a, b in itertools.pairwise(levels):
            three = ode_step(denoise, three, torch.full((16,), a), torch.full((16,), b), "heun")
    torch.testing.assert_close(ode(1), one)
    torch.testing.assert_close(ode(3), three)
    assert float((ode(3) - one).abs().max()) > 1e-4  # the sub-steps are a different (finer) solve


def test_endpoint_weight_needs_noise_the_student_shares_with_the_teacher() -> None:
    assert DistillSection(endpoint_weight=1.0).experimental.top_input == "noise_projection"
    DistillSection(endpoint_weight=1.0, experimental={"variant": "trajectory"})
    for top in ("inference_noise", "teacher_estimate"):
        with pytest.raises(ValueError, match=f"top input is {top}"):
            DistillSection(endpoint_weight=1.0, experimental={"paper_top_input": top})
    teacher, windows = build_denoiser(model_meta("paper")).eval(), bimodal_windows(8, torch.Generator())
    with pytest.raises(ValueError, match="teacher's sampler"):
        ConsistencyDistillationTask(windows, None, teacher, DistillSection(endpoint_weight=1.0))


@pytest.mark.parametrize(("variant", "obs_noise"), [("paper", 0.0), ("trajectory", 0.0), ("paper", 0.1)])
def test_endpoint_term_is_the_distance_to_the_teachers_plan_from_the_same_noise(variant: str, obs_noise: float) -> None:
    torch.manual_seed(0)
    meta = model_meta(variant)
    meta["student"]["top_noise_projection"] = variant == "paper"
    teacher, student = build_denoiser(meta).eval(), build_student(meta)
    student.net.load_state_dict(teacher.net.state_dict())
    cfg = DistillSection(
        grid_size=4, endpoint_weight=0.5, endpoint_obs_noise=obs_noise, experimental={"variant": variant}
    )
    sampler = {"solver": "euler", "steps": 6, "sigma_min": 0.05, "sigma_max": 5.0}
    windows = bimodal_windows(64, torch.Generator().manual_seed(0))
    task = ConsistencyDistillationTask(windows, None, teacher, cfg, sampler)
    calls: list[tuple[torch.Tensor, ...]] = []
    batch = task.sample_batch(torch.Generator().manual_seed(1), 32, torch.device("cpu"))
    loss, metrics = task._consistency_loss(Recording(student, calls), student, batch, torch.Generator().manual_seed(2))
    assert len(calls) == 1  # both terms in one forward: DDP all-reduces once per step
    inp, seen_obs, _, _, sigma = calls[0]
    assert inp.shape[0] == 64 and bool((sigma[32:] == cfg.sigma_max).all())
    # Replay the loss's draws: levels, tau's noise, then the endpoint noise z.
    replay = torch.Generator().manual_seed(2)
    torch.randint(0, cfg.grid_size - cfg.skip, (32,), generator=replay)
    torch.randn(batch["traj"].shape, generator=replay)
    z = torch.randn(batch["traj"].shape, generator=replay)
    obs, y0, dy0 = batch["obs"], batch["y0"], batch["dy0"]
    torch.testing.assert_close(seen_obs[:32], obs)
    if obs_noise:  # the endpoint half asks teacher and student about observations near the batch's
        obs = obs + obs_noise * torch.randn(obs.shape, generator=replay)
        assert float((seen_obs[32:] - batch["obs"]).abs().max()) > 0.05
    torch.testing.assert_close(seen_obs[32:], obs)
    if variant == "paper":
        theta = projected_parameter_noise(z, student.top_noise_basis, student.decoder.num_params, torch.Generator())
    else:
        theta = z * cfg.sigma_max
    torch.testing.assert_close(inp[32:], theta)
    with torch.no_grad():
        plan_params = teacher.sample(obs, y0, dy0, geometric_sigmas(5.0, 0.05, 6).float(), "euler", noise=z)
        plan = teacher.decode(plan_params, y0, dy0)[0]
        mine = student.decode(student(theta, obs, y0, dy0, cfg.sigma_max), y0, dy0)[0]
    expected = float(pseudo_huber(mine - plan).mean())
    assert metrics["endpoint_loss"] == pytest.approx(expected, rel=1e-4)
    assert float(loss.detach()) == pytest.approx(metrics["consistency_loss"] + 0.5 * expected, rel=1e-5)
    assert expected > 1e-3  # an untrained student is measurably off the teacher's plan: the term can fail


@pytest.mark.parametrize("variant", ["paper", "trajectory"])
def test_consistency_weight_zero_fits_the_top_level_alone_to_the_teachers_plan(variant: str) -> None:
    torch.manual_seed(0)
    meta = model_meta(variant)
    meta["student"]["top_noise_projection"] = variant == "paper"
    teacher, student = build_denoiser(meta).eval(), build_student(meta)
    cfg = DistillSection(
        grid_size=4,
        consistency_weight=0.0,
        endpoint_weight=0.5,
        endpoint_obs_noise=0.1,
        experimental={"variant": variant},
    )
    sampler = {"solver": "euler", "steps": 6, "sigma_min": 0.05, "sigma_max": 5.0}
    task = ConsistencyDistillationTask(
        bimodal_windows(64, torch.Generator().manual_seed(0)), None, teacher, cfg, sampler
    )
    batch = task.sample_batch(torch.Generator().manual_seed(1), 32, torch.device("cpu"))
    calls: list[tuple[torch.Tensor, ...]] = []
    loss, metrics = task.loss(Recording(student, calls), batch, {}, torch.Generator().manual_seed(2))
    # One forward, over the batch once, all of it at the top level: no grid level is drawn, no consistency target.
    assert len(calls) == 1
    inp, seen_obs, _, _, sigma = calls[0]
    assert inp.shape[0] == 32 and bool((sigma == cfg.sigma_max).all())
    replay = torch.Generator().manual_seed(2)  # the endpoint draws come first: z, then the jitter
    z = torch.randn(batch["traj"].shape, generator=replay)
    obs = batch["obs"] + 0.1 * torch.randn(batch["obs"].shape, generator=replay)
    y0, dy0 = batch["y0"], batch["dy0"]
    torch.testing.assert_close(seen_obs, obs)
    if variant == "paper":
        theta = projected_parameter_noise(z, student.top_noise_basis, student.decoder.num_params, torch.Generator())
    else:
        theta = z * cfg.sigma_max
    torch.testing.assert_close(inp, theta)
    with torch.no_grad():
        plan_params = teacher.sample(obs, y0, dy0, geometric_sigmas(5.0, 0.05, 6).float(), "euler", noise=z)
        plan = teacher.decode(plan_params, y0, dy0)[0]
        mine = student.decode(student(theta, obs, y0, dy0, cfg.sigma_max), y0, dy0)[0]
    expected = float(pseudo_huber(mine - plan).mean())
    assert metrics == {"endpoint_loss": pytest.approx(expected, rel=1e-4)}  # no consistency term, none logged
    assert float(loss.detach()) == pytest.approx(0.5 * expected, rel=1e-4)
    assert expected > 1e-3  # an untrained student is off the teacher's plan: the loss can fail
    loss.backward()  # the loss trains the student
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in student.parameters())


def test_only_a_consistency_term_keeps_a_target_network() -> None:
    assert distill_emas(DistillSection()) == {"target": 0.95}
    assert distill_emas(DistillSection(target_ema=0.9, consistency_weight=0.5, endpoint_weight=1.0)) == {"target": 0.9}
    assert distill_emas(DistillSection(consistency_weight=0.0, endpoint_weight=1.0)) == {}
    teacher, windows = build_denoiser(model_meta("paper")).eval(), bimodal_windows(8, torch.Generator())
    task = ConsistencyDistillationTask(windows, None, teacher, DistillSection())
    batch = task.sample_batch(torch.Generator().manual_seed(1), 8, torch.device("cpu"))
    with pytest.raises(ValueError, match="target network"):
        task.loss(build_student(model_meta("paper")), batch, {}, torch.Generator())


def test_consistency_weight_scales_algorithm_1s_term_beside_the_endpoint_term() -> None:
    torch.manual_seed(0)
    meta = model_meta("paper")
    meta["student"]["top_noise_projection"] = True
    teacher, student = build_denoiser(meta).eval(), build_student(meta)
    sampler = {"solver": "euler", "steps": 3, "sigma_min": 0.05, "sigma_max": 5.0}
    windows = bimodal_windows(64, torch.Generator().manual_seed(0))

    def loss_of(weight: float) -> tuple[float, dict[str, float]]:
        cfg = DistillSection(grid_size=4, consistency_weight=weight, endpoint_weight=1.0)
        task = ConsistencyDistillationTask(windows, None, teacher, cfg, sampler)
        batch = task.sample_batch(torch.Generator().manual_seed(1), 16, torch.device("cpu"))
        loss, metrics = task._consistency_loss(student, student, batch, torch.Generator().manual_seed(2))
        return float(loss.detach()), metrics

    full, full_metrics = loss_of(1.0)
    quarter, metrics = loss_of(0.25)
    assert metrics == pytest.approx(full_metrics)  # the same draws, the same terms
    assert full == pytest.approx(metrics["consistency_loss"] + metrics["endpoint_loss"], rel=1e-5)
    assert quarter == pytest.approx(0.25 * metrics["consistency_loss"] + metrics["endpoint_loss"], rel=1e-5)
    assert metrics["consistency_loss"] > 1e-6
    with pytest.raises(ValueError, match="no loss to learn"):
        DistillSection(consistency_weight=0.0)
    with pytest.raises(ValueError, match="would only rescale the loss"):
        DistillSection(consistency_weight=0.5)
    assert DistillSection(consistency_weight=1).consistency_weight == 1.0  # the default, written as YAML's integer


def test_endpoint_term_draws_its_states_from_recorded_plan_inputs() -> None:
    torch.manual_seed(0)
    meta = model_meta("paper")
    meta["student"]["top_noise_projection"] = True
    teacher, student = build_denoiser(meta).eval(), build_student(meta)
    pool = {"obs": torch.randn(10, 1, 1) + 5.0, "y0": torch.randn(10, 1), "dy0": torch.randn(10, 1)}
    cfg = DistillSection(grid_size=4, endpoint_weight=1.0)
    sampler = {"solver": "euler", "steps": 3, "sigma_min": 0.05, "sigma_max": 5.0}
    task = ConsistencyDistillationTask(bimodal_windows(64, torch.Generator()), None, teacher, cfg, sampler, pool)
    batch = task.sample_batch(torch.Generator().manual_seed(1), 16, torch.device("cpu"))
    # Every endpoint row is one of the pool's rows, whole (obs with its own y0 and dy0).
    for i in range(16):
        row = int((pool["obs"].view(-1) == batch["endpoint_obs"][i].view(-1)).nonzero())
        assert torch.equal(batch["endpoint_y0"][i], pool["y0"][row])
        assert torch.equal(batch["endpoint_dy0"][i], pool["dy0"][row])
    seen: list[tuple[torch.Tensor, ...]] = []
    task._consistency_loss(Recording(student, seen), student, batch, torch.Generator().manual_seed(2))
    _, obs, y0, dy0, _ = seen[0]
    torch.testing.assert_close(obs[:16], batch["obs"])  # the consistency half keeps the demonstrations' states
    torch.testing.assert_close(obs[16:], batch["endpoint_obs"])
    torch.testing.assert_close(y0[16:], batch["endpoint_y0"])
    torch.testing.assert_close(dy0[16:], batch["endpoint_dy0"])


def test_the_within_episode_spread_is_zero_for_what_stays_put_within_an_episode() -> None:
    # Two episodes of 4 steps: dimension 0 a per-episode constant (a goal), dimension 1 moving by +-1 around its mean.
    newest = torch.tensor([[3.0, 0.0], [3.0, 2.0], [3.0, 0.0], [3.0, 2.0], [-5.0, 1.0], [-5.0, 3.0], [-5.0, 1.0],
                           [-5.0, 3.0]])  # fmt: skip
    obs = torch.stack([torch.zeros_like(newest), newest], dim=1)  # [N, T_obs 2, O]: the spread reads the newest
    traj = torch.zeros(8, 3, 1)
    windows = Windows(
        obs=obs, traj=traj, y0=torch.zeros(8, 1), dy0=torch.zeros(8, 1), episode=torch.tensor([0] * 4 + [1] * 4)
    )
    torch.testing.assert_close(within_episode_spread(windows), torch.tensor([0.0, 1.0]))


def test_motion_scaled_jitter_leaves_still_dimensions_alone_and_moves_the_others_by_their_spread() -> None:
    torch.manual_seed(0)
    meta = model_meta("paper")
    meta["student"]["top_noise_projection"] = True
    teacher = build_denoiser(meta).eval()
    windows = bimodal_windows(64, torch.Generator().manual_seed(0))
    moving = torch.linspace(-1.0, 1.0, len(windows)).view(-1, 1, 1).expand_as(windows.obs).clone()
    windows.obs = moving  # one dimension, moving within the one episode
    sampler = {"solver": "euler", "steps": 2, "sigma_min": 0.05, "sigma_max": 5.0}

    def task(scale: str, obs: torch.Tensor) -> ConsistencyDistillationTask:
        windows.obs = obs
        cfg = DistillSection(grid_size=4, endpoint_weight=1.0, endpoint_obs_noise=0.5, endpoint_obs_noise_scale=scale)
        return ConsistencyDistillationTask(windows, None, teacher, cfg, sampler)

    spread = float(within_episode_spread(windows))
    assert spread == pytest.approx(0.58, abs=0.01)  # the std of a uniform ramp over [-1, 1]
    assert float(task("motion", moving).obs_jitter) == pytest.approx(0.5 * spread)
    assert float(task("uniform", moving).obs_jitter) == 0.5
    still = task("motion", torch.full_like(moving, 0.3))  # a goal: the same all episode long
    batch = still.sample_batch(torch.Generator().manual_seed(1), 16, torch.device("cpu"))
    end, _, _ = still._endpoint_inputs(build_student(meta), batch, torch.Generator().manual_seed(2))
    torch.testing.assert_close(end["obs"], batch["obs"])
    with pytest.raises(ValueError, match="set endpoint_obs_noise > 0"):
        DistillSection(endpoint_weight=1.0, endpoint_obs_noise_scale="motion")
