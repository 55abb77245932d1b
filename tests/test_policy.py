"""Sampler bookkeeping of policy files (step overrides, the network calls a plan costs) and plan input checks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from fodmp_cli.errors import UserError
from fodmp_cli.runtime.policy import (
    Policy,
    resolve_act_steps,
    sampler_network_calls,
    sampler_with_steps,
)

TEACHER = {"kind": "teacher", "sampler": {"solver": "euler", "steps": 10, "sigma_max": 5.0, "sigma_min": 0.05}}


def student(noise: str) -> dict:
    return {"kind": "student", "sampler": {"steps": 1, "grid_size": 10, "noise": noise}}


def test_network_calls_count_every_evaluation() -> None:
    assert sampler_network_calls("teacher", TEACHER["sampler"]) == 10
    assert sampler_network_calls("teacher", {**TEACHER["sampler"], "solver": "heun"}) == 19
    assert sampler_network_calls("student", student("standard_normal")["sampler"]) == 1
    assert sampler_network_calls("student", student("trajectory")["sampler"]) == 1
    # Reading the teacher's estimate of the noise is a second network call per consistency step.
    assert sampler_network_calls("student", student("teacher_estimate")["sampler"]) == 2
    assert sampler_network_calls("student", sampler_with_steps(student("teacher_estimate"), 3)) == 6


def test_sampler_steps_override_and_its_limits() -> None:
    assert sampler_with_steps(TEACHER, None) == TEACHER["sampler"]
    assert sampler_with_steps(TEACHER, 35)["steps"] == 35 and TEACHER["sampler"]["steps"] == 10  # a copy
    assert sampler_with_steps(student("trajectory"), 3)["steps"] == 3
    with pytest.raises(UserError, match="1 to 3 consistency steps"):
        sampler_with_steps(student("trajectory"), 4)
    with pytest.raises(UserError, match="multistep sampling needs variant trajectory"):
        sampler_with_steps(student("standard_normal"), 2)
    with pytest.raises(UserError, match="at least 1"):
        sampler_with_steps(TEACHER, 0)


def test_one_resolver_for_the_steps_of_each_plan() -> None:
    horizon = {"obs": 2, "pred": 16, "act": 8}
    assert resolve_act_steps(horizon) == (8, None)  # the policy's own horizon.act, no override to report
    assert resolve_act_steps(horizon, 1) == (1, 1) and resolve_act_steps(horizon, 16) == (16, 16)
    for bad in (0, 17):
        with pytest.raises(UserError, match="has 16 steps, so execute 1 to 16"):
            resolve_act_steps(horizon, bad)
    # A recipe's act overrides only a policy trained under another (the report is then the stage's own).
    assert resolve_act_steps(horizon, recipe_act=8) == (8, None)
    assert resolve_act_steps(horizon, recipe_act=4) == (4, 4)
    assert resolve_act_steps(horizon, 3, recipe_act=4) == (3, 3)  # --act-steps wins
    with pytest.raises(UserError, match=r"the recipe's horizon\.act 17: a plan of this policy has 16 steps"):
        resolve_act_steps(horizon, recipe_act=17)


def test_plan_inputs_are_checked_for_shape_and_finiteness() -> None:
    policy = Policy.__new__(Policy)  # the checks need only the shapes, not a network
    policy.obs_steps, policy.obs_dim, policy.dof = 2, 3, 2
    obs, y0, dy0 = np.arange(6.0).reshape(1, 2, 3), np.array([[6.0, 7.0]]), np.array([[8.0, 9.0]])
    # The condition the network reads, flat and in order.
    np.testing.assert_array_equal(policy._condition(obs, y0, dy0), np.arange(10.0)[None])
    # Huge values that float32 still holds are valid inputs, however a sum of them goes.
    policy._condition(np.full((1, 2, 3), 3e38), y0, dy0)
    for name, index in (("observations", 0), ("y0", 1), ("dy0", 2)):
        for bad in (np.nan, np.inf, -np.inf):
            arrays = [obs.copy(), y0.copy(), dy0.copy()]
            arrays[index].flat[-1] = bad
            with pytest.raises(ValueError, match=f"^{name} contain NaN or Inf"):
                policy._condition(*arrays)
        # Finite, but Inf once in float32, the network's precision: refused by name rather than planned as NaN.
        arrays = [obs.copy(), y0.copy(), dy0.copy()]
        arrays[index].flat[0] = -1e300
        with pytest.raises(ValueError, match=rf"^{name} hold values beyond float32's range \(\|x\| > 3.4e\+38\)"):
            policy._condition(*arrays)
    with pytest.raises(ValueError, match=r"observations must be \[B, 2, 3\], got \[1, 2, 4\]"):
        policy._condition(np.zeros((1, 2, 4)), y0, dy0)
    with pytest.raises(ValueError, match=r"dy0 must be \[1, 2\], got \[1, 3\]"):
        policy._condition(obs, y0, np.zeros((1, 3)))


def test_the_finiteness_check_warns_about_nothing() -> None:
    """Both infinities in one array, or values that overflow a float32, are an error, not a RuntimeWarning first."""
    policy = Policy.__new__(Policy)
    policy.obs_steps, policy.obs_dim, policy.dof = 2, 4, 2
    obs, y0 = np.zeros((1, 2, 4)), np.zeros((1, 2))
    mixed = np.array([[[np.inf, -np.inf, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]])
    huge = np.array([[[3e38, -3e38, 3e38, -3e38], [3e38, -3e38, 3e38, -3e38]]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="observations contain NaN or Inf"):
            policy._condition(mixed, y0, y0)
        with pytest.raises(ValueError, match="observations hold values beyond float32's range"):
            policy._condition(huge * 1e10, y0, y0)
        policy._condition(huge, y0, y0)  # finite in float32, however the sum goes
        policy._condition(obs, y0, y0)
