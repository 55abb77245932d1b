"""Episode metrics that eval and the robot report alike: confidence intervals and the smoothness of commanded motion."""

from __future__ import annotations

import math

import numpy as np


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def smoothness(commanded: np.ndarray, seams: list[int], dt: float) -> dict[str, float]:
    """Mean squared jerk of the commanded trajectory and acceleration at plan seams vs elsewhere."""
    if len(commanded) < 4:
        return dict.fromkeys(
            ("mean_squared_jerk", "seam_accel", "nonseam_accel", "seam_velocity_jump", "nonseam_velocity_jump"), 0.0
        )
    acc = np.diff(commanded, n=2, axis=0) / dt**2  # acc[k] is centred on commanded[k + 1]
    jerk = np.diff(commanded, n=3, axis=0) / dt**3
    acc_norm = np.linalg.norm(acc, axis=1)
    # The seam at commanded index s changes the velocity between s-1 and s: that is acc[s - 2] (centred on s-1).
    seam_rows = sorted({s - 2 for s in seams if s >= 2 and s - 2 < len(acc)})
    mask = np.zeros(len(acc), dtype=bool)
    mask[seam_rows] = True
    seam = float(acc_norm[mask].mean()) if mask.any() else 0.0
    nonseam = float(acc_norm[~mask].mean()) if (~mask).any() else 0.0
    return {
        "mean_squared_jerk": float(np.mean(jerk**2)),
        "seam_accel": seam,
        "nonseam_accel": nonseam,
        # the commanded velocity's change from one step to the next, where a plan took over and elsewhere
        "seam_velocity_jump": seam * dt,
        "nonseam_velocity_jump": nonseam * dt,
    }


def percentile_summary(values: list[float]) -> dict[str, float | int | None]:
    """Count, p50, p99, mean and max of ``values`` (all None when there are none)."""
    if not values:
        return {"n": 0, "p50": None, "p99": None, "mean": None, "max": None}
    arr = np.asarray(values, dtype=np.float64)
    return {
        "n": len(values),
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "mean": float(arr.mean()),
        "max": float(arr.max()),
    }
