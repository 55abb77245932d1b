"""benchmarks/cold_plan.py: the steps it times one by one are the fused one-step plan's own (same numbers), and
it counts the bytes of weights a fused plan reads once each."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from conftest import REPO
from test_fused_plan import student_policy, teacher_policy

sys.path.insert(0, str(REPO / "benchmarks"))
import cold_plan


def test_the_timed_pieces_make_the_fused_plan() -> None:
    policy = student_policy("paper", "prodmp")
    times, z, out = cold_plan.pieces(policy, calls=3, evict=np.zeros(1024, dtype=np.float32))
    assert "noise draw (torch.randn)" in times and "head product" in times
    assert all(value > 0 for value in times.values())
    np.testing.assert_allclose(out, policy._planner.fused.plan_flat(z), rtol=1e-6, atol=1e-6)


def test_pieces_refuse_a_policy_without_a_fused_one_step_plan() -> None:
    with pytest.raises(SystemExit, match="fused one-step student"):
        cold_plan.pieces(teacher_policy("prodmp", "euler"), calls=1, evict=np.zeros(8, dtype=np.float32))


def test_weight_bytes_count_shared_arrays_once() -> None:
    fused = student_policy("paper", "prodmp")
    plan = fused._planner.fused
    expected = plan.z_weight.nbytes + plan.z_bias.nbytes + plan.head_weight.nbytes
    expected += sum(a.nbytes for block in plan.core.blocks for a in block) + sum(a.nbytes for a in plan.core.out_norm)
    assert cold_plan.policy_weight_bytes(fused) == expected
    assert cold_plan.policy_weight_bytes(student_policy("paper", "prodmp", fused=False)) == 0
