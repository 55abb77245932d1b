"""Sampler bookkeeping of policy files: step overrides and the network calls a plan costs."""

from __future__ import annotations

import pytest

from fodmp_cli.errors import UserError
from fodmp_cli.policy import sampler_network_calls, sampler_with_steps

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
