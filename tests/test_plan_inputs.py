"""Plan-inputs files: what `fodmp eval --record-inputs` writes and `distill.endpoint_observations` reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fodmp_cli.artifacts import atomic_save_safetensors
from fodmp_cli.data.plan_inputs import load_plan_inputs, save_plan_inputs
from fodmp_cli.errors import UserError


def rows(n: int, obs_steps: int = 2, obs_dim: int = 3, dof: int = 2) -> list[dict]:
    rng = np.random.default_rng(0)
    return [
        {"obs": rng.normal(size=(obs_steps, obs_dim)), "y0": rng.normal(size=dof), "dy0": rng.normal(size=dof)}
        for _ in range(n)
    ]


def test_plan_inputs_round_trip_in_order(tmp_path: Path) -> None:
    written = rows(5)
    assert save_plan_inputs(tmp_path / "in.st", written, {"env": {"name": "fake"}}) == 5
    tensors, meta = load_plan_inputs(tmp_path / "in.st", 2, 3, 2)
    assert meta["kind"] == "plan-inputs" and meta["rows"] == 5 and meta["env"]["name"] == "fake"
    for name in ("obs", "y0", "dy0"):
        expected = np.stack([r[name] for r in written]).astype(np.float32)
        np.testing.assert_array_equal(tensors[name].numpy(), expected)


def test_plan_inputs_that_do_not_fit_the_policy_are_refused_by_name(tmp_path: Path) -> None:
    save_plan_inputs(tmp_path / "in.st", rows(3), {})
    with pytest.raises(UserError, match=r"y0 is \[3, 2\], this policy needs \[3, 4\]"):
        load_plan_inputs(tmp_path / "in.st", 2, 3, 4)
    with pytest.raises(UserError, match=r"obs is \[3, 2, 3\]"):
        load_plan_inputs(tmp_path / "in.st", 1, 3, 2)
    with pytest.raises(UserError, match="not found"):
        load_plan_inputs(tmp_path / "missing.st", 2, 3, 2)
    (tmp_path / "junk.st").write_bytes(b"not safetensors")
    with pytest.raises(UserError, match="not a readable safetensors file"):
        load_plan_inputs(tmp_path / "junk.st", 2, 3, 2)
    atomic_save_safetensors(tmp_path / "other.st", {"obs": torch.zeros(1)}, metadata={"fodmp": "{}"})
    with pytest.raises(UserError, match="not a plan-inputs file"):
        load_plan_inputs(tmp_path / "other.st", 2, 3, 2)
    bad = rows(2)
    bad[1]["y0"] = np.array([np.nan, 0.0])
    save_plan_inputs(tmp_path / "nan.st", bad, {})
    with pytest.raises(UserError, match="y0 contains NaN"):
        load_plan_inputs(tmp_path / "nan.st", 2, 3, 2)
    with pytest.raises(UserError, match="no plans"):
        save_plan_inputs(tmp_path / "empty.st", [], {})
