"""Policy: an observation history and the initial state in, a decoded plan out, built from a policy file alone
(``policy_file.py``). Teacher and student files share this interface, so evaluation, export and serving never
care which one they hold.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.errors import UserError
from fodmp_cli.models.denoiser import build_denoiser
from fodmp_cli.models.diffusion import network_calls
from fodmp_cli.models.student import build_student
from fodmp_cli.runtime.planners import TorchPlanner, choose_planner, reference_planner
from fodmp_cli.runtime.policy_file import load_policy_tensors, read_policy_metadata

# The largest magnitude a float32 holds: plans are computed in float32, so a larger input would become Inf.
_FLOAT32_MAX = float(np.finfo(np.float32).max)


@dataclass
class Plan:
    """A decoded plan in env units: ``pos/vel[T, D]`` at ``times[T]`` seconds after it starts."""

    params: np.ndarray
    times: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    y0: np.ndarray
    dy0: np.ndarray
    computed_at: float
    compute_ms: float


def sampler_with_steps(meta: Mapping[str, Any], steps: int | None) -> dict[str, Any]:
    """The policy file's sampler, with its step count replaced by ``steps`` where given.

    A teacher may sample with any number of ODE levels (MPD evaluates at 35, trains recipes at a few); a
    student takes 1 to 3 consistency steps, and the paper's parameter-noise student only one.
    """
    sampler = dict(meta["sampler"])
    if steps is None:
        return sampler
    if steps < 1:
        raise UserError(f"sampler steps must be at least 1, got {steps}")
    if meta["kind"] == "student":
        # As distill.inference_steps: 1-3 levels of the training grid, and fewer than its size (distinct levels).
        limit = min(3, int(sampler["grid_size"]) - 1)
        if steps > limit:
            raise UserError(f"a student takes 1 to {limit} consistency steps, got {steps}")
        if steps > 1 and sampler.get("noise") == "standard_normal":
            raise UserError(
                "this student starts from parameter noise N(0, I) (variant paper, standard_normal): "
                "multistep sampling needs variant trajectory or paper_inference_noise teacher_estimate"
            )
    sampler["steps"] = int(steps)
    return sampler


def resolve_act_steps(
    horizon: Mapping[str, Any], act_steps: int | None = None, recipe_act: int | None = None
) -> tuple[int, int | None]:
    """How many steps of each plan run before the next plan takes over, for a policy of ``horizon`` (a policy
    file's or a served policy's): ``(steps, override)``, ``override`` being what reports record (``None`` where the
    policy's own ``horizon.act`` runs).

    ``act_steps`` (``--act-steps``) wins; else ``recipe_act``, a recipe's ``horizon.act``, which ``fodmp run`` and
    ``fodmp robot RECIPE`` execute whatever act the policy was trained under (training never reads it); else the
    policy's own. Any count from 1 to the plan's length ``horizon["pred"]`` is valid.
    """
    pred, own = int(horizon["pred"]), int(horizon["act"])
    if act_steps is not None:
        if not 1 <= act_steps <= pred:
            raise UserError(f"--act-steps {act_steps}: a plan of this policy has {pred} steps, so execute 1 to {pred}")
        return int(act_steps), int(act_steps)
    if recipe_act is not None and recipe_act != own:
        if not 1 <= recipe_act <= pred:  # possible only against a policy of another recipe (fodmp robot)
            raise UserError(f"the recipe's horizon.act {recipe_act}: a plan of this policy has {pred} steps")
        return int(recipe_act), int(recipe_act)
    return own, None


def sampler_network_calls(kind: str, sampler: Mapping[str, Any]) -> int:
    """Network evaluations per plan: a teacher's ODE solver calls; a student's consistency steps, each one
    preceded by a teacher estimate where the student reads the teacher's estimate of noise."""
    if kind == "student":
        per_step = 2 if sampler.get("noise") == "teacher_estimate" else 1
        return per_step * int(sampler["steps"])

    return network_calls(int(sampler["steps"]), sampler["solver"])


class Policy:
    """Plans from a window of observations and the decoder's initial state.

    ``sampler_steps`` overrides the file's sampler step count (see :func:`sampler_with_steps`); ``act_steps``
    the file's ``horizon.act``, how many steps of each plan a controller executes before it replans (see
    :func:`resolve_act_steps`). Residual-MLP policies (one-step students, teachers) plan through their fused form
    (``planners.py``, ``fused.py``: the same plan, to float32 rounding, in fewer calls, in numpy) unless ``fused``
    is false; :attr:`planner` says which planner plans.
    """

    def __init__(
        self,
        meta: dict[str, Any],
        tensors: Mapping[str, torch.Tensor],
        seed: int = 0,
        sampler_steps: int | None = None,
        act_steps: int | None = None,
        fused: bool = True,
    ) -> None:

        self.meta = meta
        self.kind = meta["kind"]
        self.method = meta["method"]
        model_tensors = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
        self.normalizer = Normalizer.from_state_tensors(tensors, ["obs", "traj"])
        if self.kind == "teacher":
            self.model = build_denoiser(meta["model"])
        elif self.kind == "student":
            self.model = build_student(meta["model"])
        else:
            raise UserError(f"policy kind {self.kind!r} is not known (expected teacher or student)")
        missing, unexpected = self.model.load_state_dict(model_tensors, strict=False)
        if missing or unexpected:
            raise UserError(
                f"policy weights do not match the model: missing {missing[:5]}, unexpected {unexpected[:5]}"
            )
        self.model.eval()
        self.obs_steps = int(meta["horizon"]["obs"])
        self.pred_steps = int(meta["horizon"]["pred"])
        self.act_steps, _ = resolve_act_steps(meta["horizon"], act_steps)
        self.dt = float(meta["control_dt"])
        self.dof = int(meta["model"]["dof"])
        self.obs_dim = int(meta["model"]["obs_dim"])
        self.sampler = sampler_with_steps(meta, sampler_steps)
        self.generator = torch.Generator().manual_seed(seed)
        self.times = self.dt * np.arange(1, self.pred_steps + 1)
        horizon = (self.obs_steps, self.obs_dim, self.pred_steps, self.dof)
        self._planner, self.fusion_refusal = choose_planner(
            self.model, self.kind, self.normalizer, self.sampler, horizon, fused
        )
        self._reference: TorchPlanner | None = None  # built when a guided plan first asks for it

    @classmethod
    def from_file(
        cls,
        path: Path,
        seed: int = 0,
        sampler_steps: int | None = None,
        act_steps: int | None = None,
        fused: bool = True,
    ) -> Policy:
        meta = read_policy_metadata(path)
        tensors = load_policy_tensors(path)
        return cls(meta, tensors, seed=seed, sampler_steps=sampler_steps, act_steps=act_steps, fused=fused)

    @property
    def planner(self) -> str:
        """``fused`` (affine maps around the network's core in numpy, ``fused.py``) or ``general`` (the torch
        sampler loop), chosen once at load (:func:`~fodmp_cli.runtime.planners.choose_planner`)."""
        return self._planner.name

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    @property
    def network_calls(self) -> int:
        """Network evaluations per plan (the sampler steps a user compares across methods)."""
        return sampler_network_calls(self.kind, self.sampler)

    def plan_batch(self, obs: np.ndarray, y0: np.ndarray, dy0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``obs[B, T_obs, O]``, ``y0/dy0[B, D]`` in env units -> ``params, pos[B,T,D], vel[B,T,D]``."""
        return self._planner.plan(self._condition(obs, y0, dy0), self.generator)

    def plan(
        self,
        obs_history: np.ndarray,
        y0: np.ndarray,
        dy0: np.ndarray,
        guide: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Plan:
        """One plan at batch 1 from ``obs_history[T_obs, O]``; times its network plus decode. ``guide``:
        ``(target positions [T, D] in env units, weights [T])`` that a teacher's plan is inpainted toward (real-time
        chunking), on the torch planner, which the guidance's gradients need."""
        start = time.perf_counter()
        if guide is None:
            params, pos, vel = self.plan_batch(obs_history[None], np.asarray(y0)[None], np.asarray(dy0)[None])
        else:
            if self._reference is None:
                horizon = (self.obs_steps, self.obs_dim, self.pred_steps, self.dof)
                self._reference = reference_planner(self.model, self.kind, self.normalizer, self.sampler, horizon)
            condition = self._condition(obs_history[None], np.asarray(y0)[None], np.asarray(dy0)[None])
            params, pos, vel = self._reference.plan(condition, self.generator, (guide[0][None], guide[1]))
        elapsed = (time.perf_counter() - start) * 1000.0
        return Plan(
            params=params[0],
            times=self.times.copy(),
            pos=pos[0],
            vel=vel[0],
            y0=np.asarray(y0),
            dy0=np.asarray(dy0),
            computed_at=time.time(),
            compute_ms=elapsed,
        )

    def _condition(self, obs: np.ndarray, y0: np.ndarray, dy0: np.ndarray) -> np.ndarray:
        """The checked ``[obs, y0, dy0][B, C]`` (in their own dtype, flat): ``ValueError`` naming a wrong shape, or
        the array holding NaN, Inf or a value the float32 network cannot hold."""
        batch = obs.shape[0]
        flat = math.prod(obs.shape[2:]) if obs.ndim >= 3 else -1
        if obs.ndim < 3 or obs.shape[1] != self.obs_steps or flat != self.obs_dim:
            raise ValueError(f"observations must be [B, {self.obs_steps}, {self.obs_dim}], got {list(obs.shape)}")
        for name, arr in (("y0", y0), ("dy0", dy0)):
            if arr.shape != (batch, self.dof):
                raise ValueError(f"{name} must be [{batch}, {self.dof}], got {list(arr.shape)}")
        condition = np.concatenate([obs.reshape(batch, -1), y0, dy0], axis=1)
        # One reduction clears the common case (NaN compares false, so it fails too); only a failure pays for the
        # tests that name the culprit.
        if not np.abs(condition).max(initial=0.0) <= _FLOAT32_MAX:
            for name, arr in (("observations", obs), ("y0", y0), ("dy0", dy0)):
                if not np.isfinite(arr).all():
                    raise ValueError(f"{name} contain NaN or Inf")
                if arr.size and np.abs(arr).max() > _FLOAT32_MAX:
                    limit = f"{_FLOAT32_MAX:.3g}"
                    raise ValueError(f"{name} hold values beyond float32's range (|x| > {limit}), which plans use")
        return condition
