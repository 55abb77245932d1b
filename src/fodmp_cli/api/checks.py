"""Contract checkers for plugin authors, in the spirit of gymnasium's ``check_env``.

``check_decoder(MyDecoder)`` and ``check_env_plugin(MyEnvPlugin)`` build the plugin and exercise what fodmp's core
relies on: shapes, dtypes, determinism, the least-squares fit, gradients, boundary conditions, refusals of bad
input, and for envs the spec, the records, the expert and the action mapping. Each raises one
:class:`ContractError` listing every check that failed (so a plugin author sees all of them at once); fodmp's own
tests run both over every registered plugin.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from pydantic import ValidationError

from fodmp_cli.api.config import PluginConfig
from fodmp_cli.api.decoders import Decoder, TimeGrid
from fodmp_cli.api.envs import EnvPlugin, EnvSpec

__all__ = ["ContractError", "check_decoder", "check_env_plugin"]

F64 = torch.float64


class ContractError(AssertionError):
    """One or more contract checks failed; ``failures`` lists them, one line each."""

    def __init__(self, subject: str, failures: list[str]) -> None:
        self.failures = failures
        super().__init__(f"{subject} breaks the plugin contract:\n" + "\n".join(f"- {f}" for f in failures))


class _Checks:
    """Runs named checks, recording each failure (an exception, or a returned message) instead of stopping."""

    def __init__(self) -> None:
        self.failures: list[str] = []

    def run(self, name: str, check: Callable[[], str | None]) -> None:
        try:
            problem = check()
        except Exception as exc:  # a failing check is reported with what it raised, not propagated
            problem = f"raised {type(exc).__name__}: {exc}"
        if problem:
            self.failures.append(f"{name}: {problem}")

    def raise_if_failed(self, subject: str) -> None:
        if self.failures:
            raise ContractError(subject, self.failures)


def _config_checks(checks: _Checks, cls: type, base: type) -> None:
    def subclass() -> str | None:
        if not (isinstance(cls, type) and issubclass(cls, base)):
            return f"{cls!r} is not a subclass of fodmp_cli.api.{base.__name__}"
        if not issubclass(cls.Config, PluginConfig):
            return f"{cls.__name__}.Config is not a subclass of fodmp_cli.api.PluginConfig"
        return None

    def unknown_keys() -> str | None:
        try:
            cls.Config(no_such_field_for_the_contract_check=1)
        except ValidationError:
            return None
        return "its Config accepts an unknown key (recipes would silently ignore typos)"

    checks.run("class", subclass)
    checks.run("config refuses unknown keys", unknown_keys)


def _close(a: torch.Tensor, b: torch.Tensor, rel: float) -> bool:
    scale = max(1.0, float(b.abs().max()))
    return bool((a.double() - b.double()).abs().max() <= rel * scale)


def check_decoder(
    decoder_cls: type[Decoder],
    config: PluginConfig | Mapping[str, Any] | None = None,
    grid: TimeGrid = TimeGrid(dt=0.1, steps=16),
    dof: int = 3,
) -> None:
    """Check a :class:`~fodmp_cli.api.Decoder` class (built from ``config``, its Config's defaults when omitted,
    on ``grid`` with ``dof`` degrees of freedom); raises :class:`ContractError` listing what failed."""
    checks = _Checks()
    name = getattr(decoder_cls, "__name__", repr(decoder_cls))
    _config_checks(checks, decoder_cls, Decoder)
    checks.raise_if_failed(name)
    cfg = config if isinstance(config, PluginConfig) else decoder_cls.Config.model_validate(dict(config or {}))
    decoder = decoder_cls(cfg, grid, dof).double()
    gen = torch.Generator().manual_seed(0)
    batch = 4

    def inputs(dtype: torch.dtype = F64) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        params = torch.randn(batch, decoder.num_params, generator=gen, dtype=F64)
        y0, dy0 = torch.randn(batch, dof, generator=gen, dtype=F64), torch.randn(batch, dof, generator=gen, dtype=F64)
        return params.to(dtype), y0.to(dtype), dy0.to(dtype)

    params, y0, dy0 = inputs()

    def num_params() -> str | None:
        expected = dof * decoder_cls.params_per_dof(cfg, grid)
        return None if decoder.num_params == expected else f"num_params {decoder.num_params}, expected {expected}"

    def shapes_and_dtypes() -> str | None:
        for dtype in (torch.float32, F64):
            pos, vel = copy.deepcopy(decoder).to(dtype).decode(*inputs(dtype))
            for label, out in (("pos", pos), ("vel", vel)):
                if tuple(out.shape) != (batch, grid.steps, dof) or out.dtype != dtype:
                    return f"{label} is {list(out.shape)} {out.dtype}, expected {[batch, grid.steps, dof]} {dtype}"
                if not torch.isfinite(out).all():
                    return f"{label} holds NaN or Inf for standard-normal inputs"
        return None

    def float32_agrees() -> str | None:
        pos64, vel64 = decoder.decode(params, y0, dy0)
        pos32, vel32 = copy.deepcopy(decoder).float().decode(params.float(), y0.float(), dy0.float())
        if not (_close(pos32, pos64, 1e-4) and _close(vel32, vel64, 1e-4)):
            return "float32 decoding differs from float64 by more than 1e-4 (relative)"
        return None

    def batch_rows_independent() -> str | None:
        pos, vel = decoder.decode(params, y0, dy0)
        for i in range(batch):
            one_pos, one_vel = decoder.decode(params[i : i + 1], y0[i : i + 1], dy0[i : i + 1])
            if not (_close(one_pos[0], pos[i], 1e-9) and _close(one_vel[0], vel[i], 1e-9)):
                return f"row {i} decodes differently alone than in a batch"
        return None

    def fit_inverts_decode() -> str | None:
        pos, _ = decoder.decode(params, y0, dy0)
        fitted = decoder.fit(pos, y0, dy0)
        if tuple(fitted.shape) != tuple(params.shape):
            return f"fit returned {list(fitted.shape)}, expected {list(params.shape)}"
        refit, _ = decoder.decode(fitted, y0, dy0)
        return None if _close(refit, pos, 1e-7) else "decode(fit(decode(p))) does not reproduce decode(p)"

    def fit_is_least_squares() -> str | None:
        pos, _ = decoder.decode(params, y0, dy0)
        noisy = pos + 0.1 * torch.randn(pos.shape, generator=gen, dtype=F64)
        fitted = decoder.fit(noisy, y0, dy0).detach().requires_grad_(True)
        loss = 0.5 * (decoder.decode(fitted, y0, dy0)[0] - noisy).pow(2).sum()
        (grad,) = torch.autograd.grad(loss, fitted)
        worst = float(grad.abs().max())
        return (
            None if worst < 1e-6 else f"the fit's residual is not orthogonal to the parameters (gradient {worst:.2e})"
        )

    def gradients_flow() -> str | None:
        p, a, b = (t.clone().requires_grad_(True) for t in (params, y0, dy0))
        pos, vel = decoder.decode(p, a, b)
        (pos.sum() + vel.sum()).backward()
        if p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0:
            return "decode is not differentiable in params (no finite, non-zero gradient)"
        return None

    def refuses_wrong_shapes() -> str | None:
        cases = {
            "params with one column too few": (params[:, :-1], y0, dy0),
            "params without a batch axis": (params[0], y0, dy0),
            "y0 with a wrong DoF count": (params, y0[:, :-1] if dof > 1 else y0.repeat(1, 2), dy0),
            "dy0 with another batch": (params, y0, dy0[:-1]),
        }
        for label, args in cases.items():
            try:
                decoder.decode(*args)
            except ValueError:
                continue
            return f"decode accepted {label} (expected a ValueError naming the shape)"
        return None

    def boundary_conditions() -> str | None:
        if not decoder_cls.has_boundary_conditions or not hasattr(decoder, "decode_at"):
            return None
        pos, vel = decoder.decode_at(params, y0, dy0, torch.zeros(1, dtype=F64))
        if not (_close(pos[:, 0], y0, 1e-8) and _close(vel[:, 0], dy0, 1e-8)):
            return "has_boundary_conditions is set, but pos(0) != y0 or vel(0) != dy0"
        return None

    def deepcopy_decodes_alike() -> str | None:
        twin = copy.deepcopy(decoder)
        ok = all(
            _close(a, b, 0.0)
            for a, b in zip(twin.decode(params, y0, dy0), decoder.decode(params, y0, dy0), strict=True)
        )
        return None if ok else "a deep copy (EMA, target network) decodes differently"

    for label, check in [
        ("num_params", num_params),
        ("decode shapes and dtypes", shapes_and_dtypes),
        ("float32 agrees with float64", float32_agrees),
        ("batch rows are independent", batch_rows_independent),
        ("fit inverts decode", fit_inverts_decode),
        ("fit is least squares", fit_is_least_squares),
        ("gradients flow", gradients_flow),
        ("wrong shapes are refused", refuses_wrong_shapes),
        ("boundary conditions", boundary_conditions),
        ("deep copies decode alike", deepcopy_decodes_alike),
    ]:
        checks.run(label, check)
    checks.raise_if_failed(name)


def _records_equal(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def check_env_plugin(
    plugin_cls: type[EnvPlugin],
    config: PluginConfig | Mapping[str, Any] | None = None,
    seed: int = 0,
    steps: int = 10,
) -> None:
    """Check an :class:`~fodmp_cli.api.EnvPlugin` class with ``config`` (else its ``example_config``): the spec,
    seeded resets, the records, the expert for ``steps`` steps and the action mapping; raises
    :class:`ContractError` listing what failed."""
    checks = _Checks()
    name = getattr(plugin_cls, "__name__", repr(plugin_cls))
    _config_checks(checks, plugin_cls, EnvPlugin)
    checks.raise_if_failed(name)
    fields = config if config is not None else plugin_cls.example_config
    cfg = fields if isinstance(fields, PluginConfig) else plugin_cls.Config.model_validate(dict(fields))
    plugin = plugin_cls(cfg)
    spec = plugin.spec()
    state: dict[str, Any] = {}

    def spec_is_sane() -> str | None:
        if not isinstance(spec, EnvSpec):
            return f"spec() returned {type(spec).__name__}, not an EnvSpec"
        if not spec.control_dt > 0 or spec.max_episode_steps < 1 or spec.action_dim < 1:
            return "control_dt, max_episode_steps and action_dim must be positive"
        if spec.obs_key not in spec.record_shapes:
            return f"obs_key {spec.obs_key!r} is not one of the record keys {sorted(spec.record_shapes)}"
        if spec.action_mapping.trajectory_dim < 1:
            return "action_mapping.trajectory_dim must be positive"
        return None

    def registered_with_gymnasium() -> str | None:
        import gymnasium  # the env's own dependency: only this check needs it here

        try:
            gymnasium.spec(spec.gym_id)
        except gymnasium.error.Error:
            return f"{spec.gym_id!r} is not registered with gymnasium"
        return None

    def resets_are_seeded() -> str | None:
        env = state["env"] = plugin.make_env()
        first = plugin.record(*env.reset(seed=seed))
        again = plugin.record(*env.reset(seed=seed))
        if not _records_equal(first, again):
            return f"two resets with seed {seed} gave different records"
        other = plugin.record(*env.reset(seed=seed + 1))
        if _records_equal(first, other):
            return f"seeds {seed} and {seed + 1} gave the same record (is the seed used?)"
        return None

    def records_match_the_spec() -> str | None:
        obs, info = state["env"].reset(seed=seed)
        record = plugin.record(obs, info)
        if set(record) != set(spec.record_shapes):
            return f"record() keys {sorted(record)}, spec.record_shapes {sorted(spec.record_shapes)}"
        for key, shape in spec.record_shapes.items():
            value = np.asarray(record[key])
            if tuple(value.shape) != tuple(shape) or not np.isfinite(value).all():
                return (
                    f"record[{key!r}] is {list(value.shape)} (finite: {bool(np.isfinite(value).all())}), spec {shape}"
                )
        y0, dy0 = plugin.measured_trajectory_state(record)
        dim = spec.action_mapping.trajectory_dim
        if np.shape(y0) != (dim,) or np.shape(dy0) != (dim,):
            return f"measured_trajectory_state gave {np.shape(y0)}, {np.shape(dy0)}; expected ({dim},) each"
        return None

    def expert_and_action_mapping() -> str | None:
        env, expert = state["env"], plugin.make_expert()
        obs, info = env.reset(seed=seed)
        expert.reset(env, seed)
        dim = spec.action_mapping.trajectory_dim
        for step in range(steps):
            record = plugin.record(obs, info)
            action = np.asarray(expert.act(obs, info, env))
            if action.shape != (spec.action_dim,) or not np.isfinite(action).all():
                return f"step {step}: the expert's action is {list(action.shape)}, expected ({spec.action_dim},) finite"
            target = np.asarray(plugin.trajectory_target(record, action))
            if target.shape != (dim,) or not np.isfinite(target).all():
                return f"step {step}: trajectory_target is {list(target.shape)}, expected ({dim},) finite"
            planned = np.asarray(plugin.action_from_plan(target, np.zeros(dim), record))
            if planned.shape != (spec.action_dim,) or not np.isfinite(planned).all():
                return f"step {step}: action_from_plan is {list(planned.shape)}, expected ({spec.action_dim},) finite"
            obs, _, terminated, truncated, info = env.step(action)
            if not isinstance(plugin.is_success(info), bool | np.bool_):
                return f"step {step}: is_success returned {type(plugin.is_success(info)).__name__}, not a bool"
            if not np.isfinite(float(plugin.score(info))):
                return f"step {step}: score is not a finite number"
            if terminated or truncated:
                break
        return None

    checks.run("spec", spec_is_sane)
    checks.run("gymnasium registration", registered_with_gymnasium)
    checks.run("seeded resets", resets_are_seeded)
    if "env" in state:
        checks.run("records match the spec", records_match_the_spec)
        checks.run("expert and action mapping", expert_and_action_mapping)
        state["env"].close()
    checks.raise_if_failed(name)
