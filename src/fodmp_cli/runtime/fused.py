"""Plans as affine maps around the network's residual core: fewer calls at batch 1, the same plan.

At batch 1 a plan's time is as much the overhead of each call as flops. Around the residual MLP's nonlinear core
(its blocks and output LayerNorm) every step of planning is affine at a fixed noise level:

- in: normalizing obs/y0/dy0, the trajectory the network reads (a student's decoded noise parameters, or scaled
  trajectory noise; a teacher's noisy trajectory), the preconditioning ``c_in``, the concatenation, and the
  network's input Linear;
- out: the network's head Linear, the skip combination (``c_skip``/``c_out``, with the decoder's fit where the
  preconditioning asks for one), decoding, and the map back to env units.

So a one-step student's plan is one input GEMV (which also gives the plan's part that skips the network), the
core and one output GEMV (:class:`FusedOneStepPlan`), where the general path makes some twenty small calls besides
the network's; a teacher's ODE step is a GEMV into the core and one out of it, with everything that depends only on
the observation computed once per plan (:class:`FusedTeacherPlan`). The ODE arithmetic itself is the general
path's (``diffusion.sample_ode``).

The maps are not re-derived by hand: they are read off the model's own code, run in float64 with the network
replaced by a recorder, by probing with unit vectors, then checked for affinity on random inputs, around zero and
where real inputs lie (the normalizer's range). A model whose pieces are not affine (a decoder someone adds later,
say), that calls its network other than once per step, or that the probe cannot run, is refused and plans through
the general path, as does any network but the residual MLP.

Built plans run in numpy, the core too (``nets/numpy_core.py``: at batch 1, after a simulator step, a torch call's
dispatch costs more than its arithmetic). They hold float32 copies of the weights as they were when built (one
copy of the network's Linears, shared by a teacher's levels): a :class:`~fodmp_cli.runtime.policy.Policy` builds them
from its file's weights and never changes them.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from fodmp_cli.models.diffusion import sample_ode
from fodmp_cli.models.nets.mlp import PlanningWeights, ResidualMLP
from fodmp_cli.models.numpy_core import NumpyCore, SharedArrays, float32_copy

if TYPE_CHECKING:
    from fodmp_cli.data.normalizer import Normalizer
    from fodmp_cli.models.denoiser import TrajectoryDenoiser
    from fodmp_cli.models.student import ConsistencyStudent

# Float64 probes of an affine map reproduce it to ~1e-13 relative; anything worse is not affine.
_AFFINE_TOLERANCE = 1e-9
F64 = torch.float64


class _NetworkRecorder(nn.Module):
    """Stands in for the network while probing: records the network's input, returns a given output."""

    def __init__(self) -> None:
        super().__init__()
        self.flat: torch.Tensor | None = None
        self.c_noise: torch.Tensor | None = None
        self.output: torch.Tensor | None = None
        self.calls = 0

    def forward(self, x: torch.Tensor, obs: torch.Tensor, state: torch.Tensor, c_noise: torch.Tensor) -> torch.Tensor:
        batch = x.shape[0]
        self.flat = torch.cat([x.reshape(batch, -1), obs.reshape(batch, -1), state], dim=-1)
        self.c_noise = c_noise
        self.calls += 1
        assert self.output is not None
        return self.output.expand(batch, -1)


class NotFusable(Exception):
    """A model's planning step is not one network call between affine maps; it plans the general way."""


@dataclass(frozen=True)
class _Input:
    """One input of a probed map: its size and where real inputs lie (``centre``, ``spread`` per entry), which is
    where the affinity check samples: a clamp far from zero would look affine around zero."""

    size: int
    centre: torch.Tensor | float = 0.0
    spread: torch.Tensor | float = 1.0


@dataclass
class _Affine:
    """``y = const + sum_i inputs[i] @ maps[i]`` (float64)."""

    const: torch.Tensor  # [Q]
    maps: list[torch.Tensor]  # [n_i, Q]


def _probe_affine(fn: Callable[[list[torch.Tensor]], list[torch.Tensor]], inputs: Sequence[_Input]) -> list[_Affine]:
    """Each output of ``fn`` (float64 inputs ``[B, n_i]`` -> outputs ``[B, Q_j]``) as an affine map of the inputs;
    :class:`NotFusable` where one is not affine, around zero or where the inputs lie."""
    zeros = [torch.zeros(1, spec.size, dtype=F64) for spec in inputs]
    base = fn(zeros)
    maps: list[list[torch.Tensor]] = [[] for _ in base]
    for i, spec in enumerate(inputs):
        probes = [z.expand(spec.size, -1) for z in zeros]
        probes[i] = torch.eye(spec.size, dtype=F64)
        for j, out in enumerate(fn(probes)):
            maps[j].append(out - base[j])
    generator = torch.Generator().manual_seed(0)
    for centred in (False, True):
        points = []
        for spec in inputs:
            noise = torch.randn(8, spec.size, dtype=F64, generator=generator) * 3
            points.append(spec.centre + spec.spread * noise if centred else noise)
        for j, out in enumerate(fn(points)):
            predicted = base[j] + sum(x @ m for x, m in zip(points, maps[j], strict=True))
            if not (out - predicted).abs().max() <= _AFFINE_TOLERANCE * (1 + out.abs().max()):
                raise NotFusable("a planning step is not affine around the network")
    return [_Affine(b.reshape(-1), m) for b, m in zip(base, maps, strict=True)]


def _level_weights(net: ResidualMLP, c_noise: torch.Tensor) -> PlanningWeights:
    """The network's planning weights at one level (its FiLM folded in; the Linears' weights are the network's own
    tensors, shared by every level, which :class:`SharedArrays` then copies once)."""
    with torch.inference_mode():
        return net.noise_conditioning(c_noise[:1].float())


def _end_linears(net: ResidualMLP) -> tuple[torch.Tensor, ...]:
    """The input and head Linears, which the fused maps fold in: ``(in_weight, in_bias, head_weight, head_bias)``,
    float64."""
    return tuple(t.detach().double() for t in (net.inp.weight, net.inp.bias, net.head.weight, net.head.bias))


def fusion_refusal(model: Any, kind: str, sampler: Mapping[str, Any]) -> str | None:
    """Why this policy's model cannot plan through a fused plan, or ``None`` where it can (``fuse`` may still find
    a piece that is not affine)."""
    if type(getattr(model, "net", None)) is not ResidualMLP:
        return f"network {type(getattr(model, 'net', None)).__name__} (fusion knows the residual MLP's core)"
    if kind == "student":
        if int(sampler["steps"]) != 1:
            return f"{sampler['steps']} consistency steps (a student is fused for one step)"
        if sampler.get("noise") == "teacher_estimate":
            return "the student reads the teacher network's estimate of its noise (a second network)"
    return None


class _Probe:
    """A float64 copy of a model, its network replaced by a recorder, and the normalizer in float64."""

    def __init__(self, model: nn.Module, normalizer: Normalizer, obs_steps: int, obs_dim: int) -> None:
        self.recorder = _NetworkRecorder()
        # A float64 copy of everything but the network, which the recorder replaces (the memo skips copying it).
        self.model = copy.deepcopy(model, memo={id(model.net): self.recorder}).double()
        self.obs_steps, self.obs_dim = obs_steps, obs_dim
        self.dof = int(model.shapes.dof)
        self.obs_offset, self.obs_scale = normalizer.offsets["obs"], normalizer.scales["obs"]
        self.traj_offset, self.traj_scale = normalizer.offsets["traj"], normalizer.scales["traj"]

    @property
    def condition_size(self) -> int:
        return self.obs_steps * self.obs_dim + 2 * self.dof

    def normalized(self, condition: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``[obs, y0, dy0]`` in env units ``[B, C]`` -> the normalized ``obs[B, To, O], y0, dy0``."""
        batch, size = condition.shape[0], self.obs_steps * self.obs_dim
        obs = condition[:, :size].reshape(batch, self.obs_steps, self.obs_dim)
        y0, dy0 = condition[:, size : size + self.dof], condition[:, size + self.dof :]
        return (
            (obs - self.obs_offset) / self.obs_scale,
            (y0 - self.traj_offset) / self.traj_scale,
            dy0 / self.traj_scale,
        )

    def env_plan(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> torch.Tensor:
        """``[params, pos, vel]`` flat, positions and velocities in env units."""
        pos, vel = self.model.decode(params, y0, dy0)
        batch = params.shape[0]
        env_pos = (pos * self.traj_scale + self.traj_offset).reshape(batch, -1)
        return torch.cat([params, env_pos, (vel * self.traj_scale).reshape(batch, -1)], dim=-1)

    @property
    def condition(self) -> _Input:
        """Where real ``[obs, y0, dy0]`` lie: the normalizer's offsets, a scale either side."""
        obs_centre = self.obs_offset.repeat(self.obs_steps)
        centre = torch.cat([obs_centre, self.traj_offset, torch.zeros_like(self.traj_offset)])
        spread = torch.cat([self.obs_scale.repeat(self.obs_steps), self.traj_scale, self.traj_scale])
        return _Input(self.condition_size, centre, spread)

    def network_io(self, estimate: torch.Tensor, run: Callable[[], torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Run ``run`` with the network answering ``estimate``: (the network's input, ``run``'s result)."""
        self.recorder.output, self.recorder.calls = estimate, 0
        result = run()
        if self.recorder.calls != 1 or self.recorder.flat is None:
            raise NotFusable(f"a planning step calls the network {self.recorder.calls} times, not once")
        return self.recorder.flat, result


@dataclass
class FusedOneStepPlan:
    """``plan_flat(z)``: ``z = [noise, obs, y0, dy0][B, N + C]``, the noise as the general path draws it, flat, and
    the condition in env units (float32 numpy) -> ``[params, pos, vel][B, P + 2 T D]`` in env units."""

    noise_shape: tuple[int, ...]  # per sample, as the general path draws it: (P,) or (T, D)
    width: int
    # [N + C, W + P + 2 T D]: z's two affine images in one GEMV, the core's input and the plan's skip part
    z_weight: np.ndarray
    z_bias: np.ndarray
    core: NumpyCore  # the core's weights at this level
    head_weight: np.ndarray  # [W, P + 2 T D]: the core's output to the plan, added to the skip part

    def plan_flat(self, z: np.ndarray) -> np.ndarray:
        both = z @ self.z_weight
        both += self.z_bias
        out = self.core(both[:, : self.width]) @ self.head_weight
        out += both[:, self.width :]
        return out


def fuse_one_step_student(
    model: ConsistencyStudent, normalizer: Normalizer, sampler: Mapping[str, Any], obs_steps: int, obs_dim: int
) -> FusedOneStepPlan:
    """The student's one-step plan as a :class:`FusedOneStepPlan`; :class:`NotFusable` where it is not one."""
    steps, dof, num_params = model.shapes.pred_steps, model.shapes.dof, model.decoder.num_params
    sigma = model.sampling_sigmas(1, int(sampler["grid_size"]), float(sampler.get("rho", 7.0)))[0]
    paper = model.variant == "paper"
    noise_shape = (num_params,) if paper else (steps, dof)
    probe = _Probe(model, normalizer, obs_steps, obs_dim)

    def student(inputs: list[torch.Tensor]) -> list[torch.Tensor]:
        """The general path's arithmetic (Policy.plan_batch, ConsistencyStudent.plan_params) with the network's
        output given: the network's input and ``[params, pos, vel]`` in env units."""
        noise, condition, estimate = inputs
        obs, y0, dy0 = probe.normalized(condition)
        inp = noise if paper else noise.reshape(-1, steps, dof) * sigma
        flat, params = probe.network_io(estimate, lambda: probe.model(inp, obs, y0, dy0, sigma))
        return [flat, probe.env_plan(params, y0, dy0)]

    with torch.no_grad():
        net_in, out = _probe_affine(student, [_Input(math.prod(noise_shape)), probe.condition, _Input(num_params)])
    net = model.net
    assert isinstance(net, ResidualMLP) and probe.recorder.c_noise is not None
    in_w, in_b, head_w, head_b = _end_linears(net)
    from_noise, from_condition, from_estimate = out.maps
    in_weight = torch.cat(net_in.maps[:2]) @ in_w.T
    skip_weight = torch.cat([from_noise, from_condition])
    return FusedOneStepPlan(
        noise_shape=noise_shape,
        width=int(in_w.shape[0]),
        z_weight=float32_copy(torch.cat([in_weight, skip_weight], dim=1)),
        z_bias=float32_copy(torch.cat([net_in.const @ in_w.T + in_b, head_b @ from_estimate + out.const])),
        core=NumpyCore(_level_weights(net, probe.recorder.c_noise), SharedArrays()),
        head_weight=float32_copy(head_w.T @ from_estimate),
    )


@dataclass
class _FusedLevel:
    """One ODE level: ``h = x @ x_in + u``; the denoised ``hn @ head_out + x @ x_out + v`` (``x_out`` None where
    the denoised trajectory does not read ``x``); ``u, v`` from the per-plan condition product at ``offset``."""

    x_in: np.ndarray
    core: NumpyCore  # the core's weights at this level
    head_out: np.ndarray
    x_out: np.ndarray | None
    offset: int


@dataclass
class FusedTeacherPlan:
    """``plan(noise, condition)`` (or :meth:`plan_flat`): unit trajectory noise ``[B, T, D]`` as the general path
    draws it and ``condition = [obs, y0, dy0][B, C]`` in env units -> ``[params, pos, vel][B, P + 2 T D]`` in env
    units."""

    noise_shape: tuple[int, ...]  # per sample, as the general path draws it: (T, D)
    sigmas: torch.Tensor  # the sampler's levels, ending at 0
    solver: str
    levels: dict[float, _FusedLevel]
    final: _FusedLevel  # at sigmas[-2], answering the plan's parameters
    width: int
    condition_weight: np.ndarray  # [C, sum of every level's W + Q]: everything the observation decides, at once
    condition_bias: np.ndarray
    plan_weight: np.ndarray  # [P, P + 2 T D]: the parameters' part of [params, pos, vel]

    def plan_flat(self, z: np.ndarray) -> np.ndarray:
        """The same from ``z = [noise, condition][B, T D + C]``, as :meth:`FusedOneStepPlan.plan_flat` takes it."""
        noise_size = math.prod(self.noise_shape)
        return self.plan(z[:, :noise_size], z[:, noise_size:])

    def plan(self, noise: np.ndarray, condition: np.ndarray) -> np.ndarray:
        batch = noise.shape[0]
        conditioned = condition @ self.condition_weight
        conditioned += self.condition_bias
        width = self.width

        def run(level: _FusedLevel, x: np.ndarray) -> np.ndarray:
            h = x @ level.x_in
            h += conditioned[:, level.offset : level.offset + width]
            out = level.core(h) @ level.head_out
            out += conditioned[:, level.offset + width : level.offset + width + out.shape[1]]
            if level.x_out is not None:
                out += x @ level.x_out
            return out

        x = noise.reshape(batch, -1) * float(self.sigmas[0])
        # sample_ode's scalar-level arithmetic is plain operators, which numpy arrays run as tensors do.
        x = sample_ode(lambda xt, s: run(self.levels[s], xt), x, self.sigmas[:-1], self.solver, True)  # type: ignore[arg-type, return-value]
        out = run(self.final, x) @ self.plan_weight
        out += conditioned[:, -self.plan_weight.shape[1] :]
        return out


def fuse_teacher(
    model: TrajectoryDenoiser,
    normalizer: Normalizer,
    sigmas: torch.Tensor,
    solver: str,
    obs_steps: int,
    obs_dim: int,
) -> FusedTeacherPlan:
    """The teacher's sampler as a :class:`FusedTeacherPlan`; :class:`NotFusable` where it is not one."""
    steps, dof, num_params = model.shapes.pred_steps, model.shapes.dof, model.decoder.num_params
    levels = sigmas.tolist()  # the floats sample_ode passes, so they key the levels exactly
    probe = _Probe(model, normalizer, obs_steps, obs_dim)
    traj = steps * dof
    net = model.net
    assert isinstance(net, ResidualMLP)
    in_w, in_b, head_w, head_b = _end_linears(net)

    def level_fn(sigma: float, final: bool) -> Callable[[list[torch.Tensor]], list[torch.Tensor]]:
        def fn(inputs: list[torch.Tensor]) -> list[torch.Tensor]:
            x, condition, estimate = inputs
            obs, y0, dy0 = probe.normalized(condition)
            x = x.reshape(-1, steps, dof)
            call = probe.model.final_params if final else probe.model
            flat, out = probe.network_io(estimate, lambda: call(x, obs, y0, dy0, sigma))
            return [flat, out.reshape(x.shape[0], -1)]

        return fn

    weights, biases, offset = [], [], 0
    arrays = SharedArrays()  # every level's core reads the network's one set of Linear weights

    def fused_level(sigma: float, final: bool) -> _FusedLevel:
        nonlocal offset
        # The noisy trajectory at this level: normalized positions plus noise of std sigma.
        x = _Input(traj, 0.0, 1.0 + sigma)
        net_in, out = _probe_affine(level_fn(sigma, final), [x, probe.condition, _Input(num_params)])
        from_x, from_condition, from_estimate = out.maps
        weights.extend([net_in.maps[1] @ in_w.T, from_condition])
        biases.extend([net_in.const @ in_w.T + in_b, head_b @ from_estimate + out.const])
        reads_x = bool(from_x.abs().max() > 0)
        level = _FusedLevel(
            x_in=float32_copy(net_in.maps[0] @ in_w.T),
            core=NumpyCore(_level_weights(net, probe.recorder.c_noise), arrays),  # type: ignore[arg-type]
            head_out=float32_copy(head_w.T @ from_estimate),
            x_out=float32_copy(from_x) if reads_x else None,
            offset=offset,
        )
        offset += net.inp.weight.shape[0] + from_estimate.shape[1]
        return level

    with torch.no_grad():
        fused = {sigma: fused_level(sigma, final=False) for sigma in levels[:-1]}
        final = fused_level(levels[-2], final=True)

        def plan_fn(inputs: list[torch.Tensor]) -> list[torch.Tensor]:
            params, condition = inputs
            _, y0, dy0 = probe.normalized(condition)
            return [probe.env_plan(params, y0, dy0)]

        (plan,) = _probe_affine(plan_fn, [_Input(num_params), probe.condition])
        weights.append(plan.maps[1])
        biases.append(plan.const)
    return FusedTeacherPlan(
        noise_shape=(steps, dof),
        sigmas=sigmas,
        solver=solver,
        levels=fused,
        final=final,
        width=int(net.inp.weight.shape[0]),
        condition_weight=float32_copy(torch.cat(weights, dim=1)),
        condition_bias=float32_copy(torch.cat(biases)),
        plan_weight=float32_copy(plan.maps[0]),
    )


def fuse_policy_model(
    model: nn.Module,
    kind: str,
    normalizer: Normalizer,
    sampler: Mapping[str, Any],
    teacher_sigmas: torch.Tensor | None,
    obs_steps: int,
    obs_dim: int,
) -> tuple[FusedOneStepPlan | FusedTeacherPlan | None, str | None]:
    """A policy model's fused plan, or ``(None, why not)``. Probing that fails in any way (a decoder whose arithmetic
    the float64 probe copy cannot run, say) is a refusal too: the general path plans every model."""
    refusal = fusion_refusal(model, kind, sampler)
    if refusal is not None:
        return None, refusal
    try:
        if kind == "student":
            return fuse_one_step_student(model, normalizer, sampler, obs_steps, obs_dim), None  # type: ignore[arg-type]
        assert teacher_sigmas is not None, "a teacher is fused with its sampler's levels"
        return fuse_teacher(model, normalizer, teacher_sigmas, sampler["solver"], obs_steps, obs_dim), None  # type: ignore[arg-type]
    except NotFusable as exc:
        return None, str(exc)
    except (RuntimeError, TypeError, ValueError) as exc:
        return None, f"probing the model failed ({type(exc).__name__}: {exc})"
