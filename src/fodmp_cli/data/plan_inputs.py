"""Plan inputs recorded in closed loop: the ``(obs_history, y0, dy0)`` a policy was asked to plan from.

``fodmp eval --record-inputs FILE`` writes them (env units, one row per plan, a safetensors file with JSON
metadata naming the env and the policy); ``distill.endpoint_observations`` reads them, so a student is taught
its teacher's plans at the states closed-loop control actually reaches, not only at the demonstrations'.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError, safe_open

from fodmp_cli.artifacts import atomic_save_safetensors
from fodmp_cli.errors import UserError

KIND = "plan-inputs"
METADATA_KEY = "fodmp"
FIELDS = ("obs", "y0", "dy0")


def save_plan_inputs(path: Path, rows: Sequence[Mapping[str, Any]], meta: Mapping[str, Any]) -> int:
    """Write ``rows`` (each ``{"obs": [T_obs, O], "y0": [D], "dy0": [D]}``) to ``path``; returns the row count."""
    if not rows:
        raise UserError(f"{path}: no plans were made, nothing to record")
    tensors = {
        name: torch.from_numpy(np.stack([np.asarray(r[name], dtype=np.float32) for r in rows])) for name in FIELDS
    }
    full = {"kind": KIND, "rows": len(rows), **meta}
    atomic_save_safetensors(path, tensors, metadata={METADATA_KEY: json.dumps(full, sort_keys=True)})
    return len(rows)


def load_plan_inputs(path: Path, obs_steps: int, obs_dim: int, dof: int) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a plan-inputs file and check it fits a policy with these shapes; UserError names what is wrong."""

    if not path.is_file():
        raise UserError(f"{path}: plan-inputs file not found (write one with `fodmp eval RUN --record-inputs FILE`)")
    try:
        with safe_open(str(path), framework="pt") as fh:
            raw = (fh.metadata() or {}).get(METADATA_KEY)
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118 - safe_open has no __iter__
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"{path}: not a readable safetensors file ({exc})") from None
    try:
        meta = json.loads(raw) if raw is not None else {}
    except json.JSONDecodeError:
        meta = {}
    if not isinstance(meta, dict) or meta.get("kind") != KIND:
        raise UserError(f"{path}: not a plan-inputs file (written by `fodmp eval --record-inputs`)")
    missing = [name for name in FIELDS if name not in tensors]
    if missing:
        raise UserError(f"{path}: plan-inputs file lacks {missing}")
    if tensors["obs"].ndim != 3:
        raise UserError(f"{path}: obs is {list(tensors['obs'].shape)}, expected [rows, {obs_steps}, {obs_dim}]")
    rows = tensors["obs"].shape[0]
    if rows == 0:
        raise UserError(f"{path}: plan-inputs file has no rows")
    expected = {"obs": (rows, obs_steps, obs_dim), "y0": (rows, dof), "dy0": (rows, dof)}
    for name, shape in expected.items():
        if tuple(tensors[name].shape) != shape:
            raise UserError(f"{path}: {name} is {list(tensors[name].shape)}, this policy needs {list(shape)}")
        if not torch.isfinite(tensors[name]).all():
            raise UserError(f"{path}: {name} contains NaN or Inf")
    return {name: tensors[name].float() for name in FIELDS}, meta
