"""The fused one-step planner plans what the general path plans, and is refused where it cannot."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.models.denoiser import build_denoiser
from fodmp_cli.models.diffusion import sampler_sigmas
from fodmp_cli.models.student import build_student
from fodmp_cli.runtime.fused import NotFusable, fuse_one_step_student, fuse_policy_model, fusion_refusal
from fodmp_cli.runtime.policy import Policy

STEPS, DOF, OBS_STEPS, OBS_DIM = 8, 2, 2, 3


def model_meta(variant: str, decoder: str, network: str = "mlp", projection: bool = False) -> dict:
    config = {"num_basis": 4} if decoder in ("prodmp", "bspline") else {}
    return {
        "decoder": {"name": decoder, "config": config},
        "grid": {"dt": 0.1, "steps": STEPS},
        "dof": DOF,
        "obs_steps": OBS_STEPS,
        "obs_dim": OBS_DIM,
        "network": {
            "kind": network,
            "width": 32,
            "depth": 2,
            "heads": 2,
            "ff_mult": 1,
            "dropout": 0.0,
            "sigma_embedding": 16,
        },
        "precond": {"kind": "edm" if decoder == "chunk" else "mpd", "sigma_data": 0.5},
        "student": {
            "variant": variant,
            "parametrization": "song",
            "sigma_min": 0.05,
            "sigma_max": 5.0,
            "sigma_data": 0.5,
            "carries_teacher": False,
            "top_noise_projection": projection,
        },
    }


NORMALIZER = Normalizer(
    {"obs": torch.tensor([0.5, -2.0, 10.0]), "traj": torch.tensor([1.0, -3.0])},
    {"obs": torch.tensor([2.0, 0.5, 30.0]), "traj": torch.tensor([0.2, 4.0])},
)


def random_weights_tensors(model: torch.nn.Module, normalizer: Normalizer = NORMALIZER) -> dict[str, torch.Tensor]:
    """Random (not initial: the head starts near zero, FiLM at zero) weights and a non-trivial normalizer."""
    with torch.no_grad():
        for param in model.parameters():
            param.add_(0.3 * torch.randn_like(param))
    return {f"model.{k}": v for k, v in model.state_dict().items()} | normalizer.state_tensors()


def policy_meta(kind: str, method: str, model: dict, sampler: dict) -> dict:
    horizon = {"obs": OBS_STEPS, "pred": STEPS, "act": 4}
    return {"kind": kind, "method": method, "model": model, "horizon": horizon, "control_dt": 0.1, "sampler": sampler}


def student_policy(variant: str, decoder: str, *, fused: bool = True, steps: int = 1, **kwargs: object) -> Policy:
    meta = model_meta(variant, decoder, **kwargs)  # type: ignore[arg-type]
    torch.manual_seed(0)
    tensors = random_weights_tensors(build_student(meta))
    noise = "trajectory" if variant == "trajectory" else "standard_normal"
    sampler = {"steps": 1, "grid_size": 10, "noise": noise, "sigma_max": 5.0, "sigma_min": 0.05}
    method = "fodmp" if decoder != "chunk" else "manicm"
    override = steps if steps != 1 else None
    return Policy(policy_meta("student", method, meta, sampler), tensors, seed=3, sampler_steps=override, fused=fused)


def teacher_policy(
    decoder: str,
    solver: str,
    *,
    fused: bool = True,
    network: str = "mlp",
    steps: int | None = None,
    precond: str | None = None,
) -> Policy:
    meta = model_meta("trajectory", decoder, network=network)
    if precond is not None:
        meta["precond"]["kind"] = precond
    torch.manual_seed(0)
    tensors = random_weights_tensors(build_denoiser(meta))
    sampler = {"solver": solver, "steps": 4, "sigma_max": 5.0, "sigma_min": 0.05, "rho": 7.0}
    method = "mpd" if decoder != "chunk" else "dp"
    meta = policy_meta("teacher", method, meta, sampler)
    return Policy(meta, tensors, seed=3, sampler_steps=steps, fused=fused)


def assert_same_plans(fused: Policy, general: Policy) -> None:
    assert (fused.planner, general.planner) == ("fused", "general")
    for batch, seed in ((1, 0), (1, 1), (4, 2)):
        fused.reseed(seed)
        general.reseed(seed)
        inputs = plan_inputs(batch, seed)
        for got, want in zip(fused.plan_batch(*inputs), general.plan_batch(*inputs), strict=True):
            assert got.shape == want.shape and got.dtype == want.dtype
            # float32 rounding of two orders of the same arithmetic, relative to each output's size
            assert np.abs(got - want).max() <= 2e-5 * (1 + np.abs(want).max())
    # The plan differs with the noise: a fused plan that ignored it would pass the comparison above only by luck.
    obs, y0, dy0 = (a[0] for a in plan_inputs(1, 5))
    assert np.abs(fused.plan(obs, y0, dy0).pos - fused.plan(obs, y0, dy0).pos).max() > 1e-3


def plan_inputs(batch: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = rng.normal([0.5, -2.0, 10.0], [2.0, 0.5, 30.0], size=(batch, OBS_STEPS, OBS_DIM))
    return obs, rng.normal([1.0, -3.0], [0.2, 4.0], size=(batch, DOF)), rng.normal(0, [0.5, 5.0], size=(batch, DOF))


CASES = [
    ("paper", "prodmp", False),
    ("paper", "prodmp", True),  # noise_projection: the top-level input is the trajectory noise theta stands for
    ("paper", "bspline", False),
    ("paper", "chunk", False),  # the ManiCM-style student, EDM preconditioning (a decoder fit inside)
    ("trajectory", "prodmp", False),
    ("trajectory", "chunk", False),
]


@pytest.mark.parametrize(("variant", "decoder", "projection"), CASES)
def test_the_fused_plan_is_the_general_paths_plan(variant: str, decoder: str, projection: bool) -> None:
    student = student_policy(variant, decoder, projection=projection)
    assert_same_plans(student, student_policy(variant, decoder, projection=projection, fused=False))


@pytest.mark.parametrize("solver", ["euler", "heun"])
@pytest.mark.parametrize("decoder", ["prodmp", "chunk"])  # MPD (mpd preconditioning) and DP (edm: a skip term)
def test_the_fused_teacher_plan_is_the_general_paths_plan(decoder: str, solver: str) -> None:
    assert_same_plans(teacher_policy(decoder, solver), teacher_policy(decoder, solver, fused=False))


@pytest.mark.parametrize(
    ("decoder", "solver", "steps", "precond"),
    [
        ("prodmp", "euler", 1, None),  # mpd@1: no ODE step, the last level only
        ("prodmp", "heun", 7, None),  # another step count than the file's (fodmp eval --sampler-steps)
        ("bspline", "euler", None, None),
        ("prodmp", "heun", None, "edm"),  # a skip term through the ProDMP decoder's fit
    ],
)
def test_fused_teachers_follow_step_overrides_decoders_and_preconditioning(
    decoder: str, solver: str, steps: int | None, precond: str | None
) -> None:
    fused = teacher_policy(decoder, solver, steps=steps, precond=precond)
    assert_same_plans(fused, teacher_policy(decoder, solver, fused=False, steps=steps, precond=precond))


@pytest.mark.parametrize("kind", ["student", "teacher"])
def test_the_fused_plan_reads_every_input(kind: str) -> None:
    """Each of obs, y0 and dy0 changes the plan: no input was folded away as a constant."""
    policy = student_policy("paper", "prodmp") if kind == "student" else teacher_policy("prodmp", "euler")
    assert policy.planner == "fused"
    obs, y0, dy0 = plan_inputs(1, 0)
    policy.reseed(0)
    base = policy.plan_batch(obs, y0, dy0)[1]
    for index in range(3):
        moved = [obs.copy(), y0.copy(), dy0.copy()]
        moved[index].flat[0] += 1.0
        policy.reseed(0)
        assert np.abs(policy.plan_batch(*moved)[1] - base).max() > 1e-4


def test_policies_fusion_does_not_know_plan_the_general_way() -> None:
    assert student_policy("trajectory", "prodmp", steps=2).planner == "general"
    assert student_policy("paper", "prodmp", network="transformer").planner == "general"
    assert teacher_policy("prodmp", "euler", network="transformer").planner == "general"
    assert "network Linear" in str(fusion_refusal(SimpleNamespace(net=torch.nn.Linear(1, 1)), "teacher", {"steps": 1}))
    refusal = fusion_refusal(
        student_policy("paper", "prodmp").model, "student", {"steps": 1, "noise": "teacher_estimate"}
    )
    assert refusal is not None and "teacher network" in refusal


def bend(model: torch.nn.Module, decode: object) -> type:
    """Give ``model``'s decoder another ``decode`` (a subclass, so the probe's deep copy keeps it); returns the old
    class."""
    old = type(model.decoder)
    model.decoder.__class__ = type("Bent", (old,), {"decode": decode})
    return old


def refusal(policy: Policy) -> str | None:
    sigmas = sampler_sigmas(policy.sampler) if policy.kind == "teacher" else None
    args = (policy.model, policy.kind, policy.normalizer, policy.sampler, sigmas, OBS_STEPS, OBS_DIM)
    plan, why = fuse_policy_model(*args)
    assert (plan is None) == (why is not None)
    return why


@pytest.mark.parametrize("kind", ["student", "teacher"])
def test_a_model_whose_pieces_are_not_affine_is_not_fused(kind: str) -> None:
    """The maps are probed, not assumed: a decoder with a nonlinearity fails the affinity check."""
    policy = student_policy("paper", "prodmp", fused=False) if kind == "student" else teacher_policy("prodmp", "euler")
    assert refusal(policy) is None

    def tanh_decode(self, params, y0, dy0):  # type: ignore[no-untyped-def]
        pos, vel = super(type(self), self).decode(params, y0, dy0)
        return torch.tanh(pos), vel

    old = bend(policy.model, tanh_decode)
    assert "not affine" in str(refusal(policy))
    policy.model.decoder.__class__ = old
    assert refusal(policy) is None


def test_the_affinity_check_samples_where_the_inputs_lie() -> None:
    """A clamp on the normalized initial state is flat around env zero when the normalizer's range is far from zero
    (every probe saturates it): the check must also sample the normalizer's range, where it bends."""
    far = Normalizer(
        {"obs": torch.tensor([0.5, -2.0, 10.0]), "traj": torch.tensor([300.0, -300.0])},
        {"obs": torch.tensor([2.0, 0.5, 30.0]), "traj": torch.tensor([10.0, 10.0])},
    )
    meta = model_meta("paper", "prodmp")
    torch.manual_seed(0)
    policy = Policy(
        policy_meta("student", "fodmp", meta, {"steps": 1, "grid_size": 10, "noise": "standard_normal"}),
        random_weights_tensors(build_student(meta), far),
        fused=False,
    )

    def clamped_decode(self, params, y0, dy0):  # type: ignore[no-untyped-def]
        return super(type(self), self).decode(params, y0.clamp(-1, 1), dy0)

    bend(policy.model, clamped_decode)
    assert "not affine" in str(refusal(policy))


def test_a_model_the_probe_cannot_run_or_that_calls_its_network_twice_plans_the_general_way() -> None:
    policy = student_policy("paper", "prodmp", fused=False)

    def float32_decode(self, params, y0, dy0):  # type: ignore[no-untyped-def]
        pos, vel = super(type(self), self).decode(params, y0, dy0)
        return pos @ torch.eye(pos.shape[-1]), vel  # float32 constant: the float64 probe cannot multiply it

    old = bend(policy.model, float32_decode)
    assert "probing the model failed (RuntimeError" in str(refusal(policy))
    policy.model.decoder.__class__ = old
    student_class = type(policy.model)

    def twice(self, net, x, obs, y0, dy0, sigma):  # type: ignore[no-untyped-def]
        first = student_class._denoised_params(self, net, x, obs, y0, dy0, sigma)
        return student_class._denoised_params(self, net, x + first.sum(), obs, y0, dy0, sigma)

    policy.model.__class__ = type("Twice", (student_class,), {"_denoised_params": twice})
    assert "calls the network 2 times" in str(refusal(policy))
    with pytest.raises(NotFusable):
        fuse_one_step_student(policy.model, policy.normalizer, policy.sampler, OBS_STEPS, OBS_DIM)
