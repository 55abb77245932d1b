"""What a dataset holds, as JSON-able data: the body of ``fodmp dataset info``."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from fodmp_cli.data.replay_buffer import ReplayBuffer

_BLOCK_ROWS = 65536  # statistics are accumulated block by block so image datasets need not fit in memory
_MAX_COLUMNS = 64  # per-column min/max only for narrow 1-D per-step arrays (state, action, ...)


def _key_stats(buffer: ReplayBuffer, key: str) -> dict[str, Any]:
    shape = buffer.shapes[key]
    dtype = buffer.dtypes[key]
    out: dict[str, Any] = {"shape": list(shape), "dtype": str(dtype)}
    n = buffer.n_steps
    if n == 0:
        return {**out, "min": None, "max": None, "nonfinite": 0}
    per_column = len(shape) == 1 and shape[0] <= _MAX_COLUMNS
    columns = shape[0] if per_column else 1
    low = np.full(columns, np.inf)
    high = np.full(columns, -np.inf)
    nonfinite = 0
    for start in range(0, n, _BLOCK_ROWS):
        block = np.asarray(buffer.rows(key, start, min(start + _BLOCK_ROWS, n)), dtype=np.float64)
        block = block.reshape(len(block), columns if per_column else -1)
        finite = np.isfinite(block)
        nonfinite += int(block.size - finite.sum())
        low = np.minimum(low, np.where(finite, block, np.inf).min(axis=0 if per_column else None))
        high = np.maximum(high, np.where(finite, block, -np.inf).max(axis=0 if per_column else None))

    def plain(values: np.ndarray) -> list[float | None]:
        return [float(v) if np.isfinite(v) else None for v in values]

    out["min"] = plain(np.atleast_1d(low.min()))[0]
    out["max"] = plain(np.atleast_1d(high.max()))[0]
    if per_column:
        out["column_min"] = plain(low)
        out["column_max"] = plain(high)
    out["nonfinite"] = nonfinite
    return out


def describe(buffer: ReplayBuffer) -> dict[str, Any]:
    """Episodes, steps, success, per-key shape/dtype/range and the store's attributes."""
    lengths = buffer.episode_lengths
    success = buffer.episode_success
    attrs = buffer.attrs
    return {
        "path": str(buffer.path),
        "layout": buffer.layout,
        "episodes": buffer.n_episodes,
        "steps": buffer.n_steps,
        "episode_length": (
            {"min": int(lengths.min()), "mean": float(lengths.mean()), "max": int(lengths.max())}
            if len(lengths)
            else None
        ),
        "success": (
            {"count": int(success.sum()), "rate": float(success.mean()) if len(success) else None}
            if success is not None
            else None
        ),
        "dropped_attempts": len(buffer.dropped_attempts()) if buffer.layout == "fodmp" else None,
        "keys": {key: _key_stats(buffer, key) for key in buffer.keys},
        "meta_keys": buffer.meta_keys,
        "env": attrs.get("env"),
        "attrs": {key: value for key, value in attrs.items() if key not in ("env", "dropped_attempts")},
    }


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.6g}"


def describe_text(info: dict[str, Any]) -> str:
    """A terminal rendering of :func:`describe`'s result."""
    lines = [f"{info['path']}  ({info['layout']} layout)"]
    lengths = info["episode_length"]
    span = f", length min/mean/max {lengths['min']}/{lengths['mean']:.1f}/{lengths['max']}" if lengths else ""
    lines.append(f"episodes  {info['episodes']}   steps {info['steps']}{span}")
    if info["success"] is not None:
        rate = info["success"]["rate"]
        shown = f" ({rate:.1%})" if rate is not None else ""
        lines.append(f"success   {info['success']['count']}/{info['episodes']}{shown}")
    if info["dropped_attempts"]:
        lines.append(f"dropped   {info['dropped_attempts']} failed attempts (not stored)")
    env = info["env"]
    if env:
        lines.append(f"env       {env.get('name')}  {json.dumps(env.get('config'))}")
        if env.get("suite_label"):
            lines.append(f"task      {env['suite_label']}")
    rows = [("key", "shape", "dtype", "min", "max")]
    for key, stats in info["keys"].items():
        rows.append(
            (f"data/{key}", str(tuple(stats["shape"])), stats["dtype"], _number(stats["min"]), _number(stats["max"]))
        )
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines.extend("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip() for row in rows)
    for key, stats in info["keys"].items():
        if stats.get("nonfinite"):
            lines.append(f"warning: data/{key} has {stats['nonfinite']} NaN/inf values")
    attrs = info["attrs"]
    versions = attrs.get("versions")
    if versions:
        lines.append("versions  " + ", ".join(f"{k} {v}" for k, v in versions.items() if v is not None))
    if attrs.get("created"):
        lines.append(f"created   {attrs['created']}")
    return "\n".join(lines)
