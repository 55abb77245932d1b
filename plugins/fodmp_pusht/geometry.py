"""The T-block's geometry: its two boxes, keypoints, poses and the coverage measure.

Everything here is pure numpy/shapely (no physics), so the env, the expert and the renderer share one
definition of the T. Coordinates follow Diffusion Policy's Push-T: workspace pixels, y pointing down
on images, a pose ``(x, y, angle)`` places the block's body origin (the middle of the bar's top
edge) at ``(x, y)`` rotated by ``angle`` radians.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

WORKSPACE = 512.0
SCALE = 30.0
#: the bar (120 x 30, y in [0, 30]) and the stem (30 x 90, y in [30, 120]) in the block's local frame,
#: vertex order as in Diffusion Policy's ``add_tee``
BAR_VERTICES = np.array([(-2 * SCALE, SCALE), (2 * SCALE, SCALE), (2 * SCALE, 0.0), (-2 * SCALE, 0.0)])
STEM_VERTICES = np.array([(-SCALE / 2, SCALE), (-SCALE / 2, 4 * SCALE), (SCALE / 2, 4 * SCALE), (SCALE / 2, SCALE)])
#: the eight corners of the T's outline, counter-clockwise in image coordinates
OUTLINE = np.array(
    [
        (-60.0, 0.0),
        (-60.0, 30.0),
        (-15.0, 30.0),
        (-15.0, 120.0),
        (15.0, 120.0),
        (15.0, 30.0),
        (60.0, 30.0),
        (60.0, 0.0),
    ]
)
BLOCK_MASS = 1.0
#: Diffusion Policy sums ``moment_for_poly`` of the *bar* twice (a typo there): 2 * 1500 = 3000
BLOCK_MOMENT = 3000.0
#: Diffusion Policy averages the two boxes' centres instead of area-weighting them: (0, 45), not (0, 40.7)
BLOCK_COG = (0.0, 45.0)
AGENT_RADIUS = 15.0
AGENT_START = (256.0, 400.0)
GOAL_POSE = np.array([256.0, 256.0, np.pi / 4])
SUCCESS_COVERAGE = 0.95
N_KEYPOINTS = 9


def rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def to_world(pose: np.ndarray, local_points: np.ndarray) -> np.ndarray:
    """Local block-frame points ``[N, 2]`` placed at ``pose = (x, y, angle)``."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (3,):
        raise ValueError(f"a block pose is (x, y, angle), got shape {pose.shape}")
    return local_points @ rotation(pose[2]).T + pose[:2]


def to_local(pose: np.ndarray, world_points: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_world`."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (3,):
        raise ValueError(f"a block pose is (x, y, angle), got shape {pose.shape}")
    return (np.asarray(world_points, dtype=np.float64) - pose[:2]) @ rotation(pose[2])


def block_polygon(pose: np.ndarray) -> MultiPolygon:
    """The T at ``pose`` as two shapely boxes (as Diffusion Policy builds it for coverage)."""
    return MultiPolygon([Polygon(to_world(pose, BAR_VERTICES)), Polygon(to_world(pose, STEM_VERTICES))])


_GOAL_GEOMETRY = block_polygon(GOAL_POSE)
shapely.prepare(_GOAL_GEOMETRY)
_GOAL_AREA = _GOAL_GEOMETRY.area


def coverage(pose: np.ndarray) -> float:
    """area(goal T intersect block T) / area(goal T)."""
    return float(_GOAL_GEOMETRY.intersection(block_polygon(pose)).area / _GOAL_AREA)


def normalized_reward(coverage_value: float) -> float:
    """Diffusion Policy's reward: coverage relative to the success threshold, clipped to [0, 1]."""
    return float(np.clip(coverage_value / SUCCESS_COVERAGE, 0.0, 1.0))


def _farthest_point_keypoints(n_points: int) -> np.ndarray:
    """Keypoints spread over the T by farthest-point sampling of its 1-px cells.

    Diffusion Policy samples its keypoints the same way from a rendered mask (with a random start and a
    random sub-pixel shift); here the start is fixed (the cell farthest from the T's centroid, the stem's
    foot) so the keypoints are a pure function of the geometry.
    """
    xs, ys = np.meshgrid(np.arange(-60, 60) + 0.5, np.arange(0, 120) + 0.5)
    cells = np.stack([xs.ravel(), ys.ravel()], axis=1)
    in_bar = (np.abs(cells[:, 0]) < 60) & (cells[:, 1] < 30)
    in_stem = (np.abs(cells[:, 0]) < 15) & (cells[:, 1] >= 30)
    cells = cells[in_bar | in_stem]
    centroid = cells.mean(axis=0)
    chosen = [int(np.argmax(np.linalg.norm(cells - centroid, axis=1)))]
    min_dist = np.linalg.norm(cells - cells[chosen[0]], axis=1)
    for _ in range(n_points - 1):
        nxt = int(np.argmax(min_dist))
        chosen.append(nxt)
        min_dist = np.minimum(min_dist, np.linalg.norm(cells - cells[nxt], axis=1))
    return cells[chosen]


#: the nine block keypoints in the local frame, ``[9, 2]``
LOCAL_KEYPOINTS = _farthest_point_keypoints(N_KEYPOINTS)


def keypoints(pose: np.ndarray) -> np.ndarray:
    """The nine block keypoints in the workspace, ``[9, 2]``."""
    return to_world(pose, LOCAL_KEYPOINTS)


def wrap_angle(angle: float) -> float:
    """An angle in (-pi, pi]."""
    return float(np.pi - (np.pi - angle) % (2 * np.pi))
