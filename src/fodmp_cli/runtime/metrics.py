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
        return {"mean_squared_jerk": 0.0, "seam_accel": 0.0, "nonseam_accel": 0.0}
    acc = np.diff(commanded, n=2, axis=0) / dt**2  # acc[k] is centred on commanded[k + 1]
    jerk = np.diff(commanded, n=3, axis=0) / dt**3
    acc_norm = np.linalg.norm(acc, axis=1)
    # The seam at commanded index s changes the velocity between s-1 and s: that is acc[s - 2] (centred on s-1).
    seam_rows = sorted({s - 2 for s in seams if s >= 2 and s - 2 < len(acc)})
    mask = np.zeros(len(acc), dtype=bool)
    mask[seam_rows] = True
    return {
        "mean_squared_jerk": float(np.mean(jerk**2)),
        "seam_accel": float(acc_norm[mask].mean()) if mask.any() else 0.0,
        "nonseam_accel": float(acc_norm[~mask].mean()) if (~mask).any() else 0.0,
    }
