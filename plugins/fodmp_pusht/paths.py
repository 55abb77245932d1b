"""Collision-free agent paths around the T and speed-limited target sequences along them.

Planning happens in the block's local frame, where the T is two axis-aligned boxes; inflated by the
agent's radius plus a margin they are the region the agent's centre must stay out of. Paths come from
a small visibility graph whose nodes sit just outside the inflated boxes' corners.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence

import numpy as np

from fodmp_pusht import geometry

R = geometry.AGENT_RADIUS
#: clearance kept between the agent's surface and the block while travelling (obstacle inflation)
CLEARANCE = 4.0
#: how much further out than the obstacle the graph nodes sit, so node-to-node edges stay free
NODE_OFFSET = 7.0

# the T's boxes in local coordinates: (x_min, y_min, x_max, y_max)
_BAR = (-60.0, 0.0, 60.0, 30.0)
_STEM = (-15.0, 30.0, 15.0, 120.0)


def _inflate(box: tuple[float, float, float, float], by: float) -> tuple[float, float, float, float]:
    return (box[0] - by, box[1] - by, box[2] + by, box[3] + by)


def _segment_hits_box(p: np.ndarray, q: np.ndarray, box: tuple[float, float, float, float]) -> bool:
    """Whether segment p-q passes through the open box (Liang-Barsky clipping)."""
    t0, t1 = 0.0, 1.0
    d = q - p
    for axis in (0, 1):
        lo, hi = box[axis], box[axis + 2]
        if abs(d[axis]) < 1e-12:
            if p[axis] <= lo or p[axis] >= hi:
                return False
            continue
        a = (lo - p[axis]) / d[axis]
        b = (hi - p[axis]) / d[axis]
        if a > b:
            a, b = b, a
        t0, t1 = max(t0, a), min(t1, b)
        if t0 >= t1:
            return False
    return t1 - t0 > 1e-9


def distance_to_block(point_local: np.ndarray) -> float:
    """Distance from a local-frame point to the T (0 inside)."""
    best = math.inf
    for box in (_BAR, _STEM):
        dx = max(box[0] - point_local[0], 0.0, point_local[0] - box[2])
        dy = max(box[1] - point_local[1], 0.0, point_local[1] - box[3])
        best = min(best, math.hypot(dx, dy))
    return best


def closest_block_point(point_local: np.ndarray) -> np.ndarray:
    """The point of the T nearest to a local-frame point (the point itself when inside)."""
    best, best_d = point_local, math.inf
    for box in (_BAR, _STEM):
        c = np.array([min(max(point_local[0], box[0]), box[2]), min(max(point_local[1], box[1]), box[3])])
        d = float(np.hypot(*(point_local - c)))
        if d < best_d:
            best, best_d = c, d
    return best


class PathPlanner:
    """Shortest paths for the agent's centre around the T at one block pose (local frame inside)."""

    def __init__(self, block_pose: np.ndarray, clearance: float = CLEARANCE) -> None:
        self.pose = np.asarray(block_pose, dtype=np.float64)
        self.obstacles = [_inflate(b, R + clearance) for b in (_BAR, _STEM)]
        node_pad = R + clearance + NODE_OFFSET
        bx0, by0, bx1, by1 = _inflate(_BAR, node_pad)
        sx0, _, sx1, sy1 = _inflate(_STEM, node_pad)
        self.nodes = [
            np.array(p)
            for p in (
                (bx0, by0), (bx1, by0), (bx1, by1), (bx0, by1),  # around the bar
                (sx0, sy1), (sx1, sy1),  # the stem's foot
                (sx0, by1), (sx1, by1),  # the two notches between bar and stem
            )
        ]  # fmt: skip
        n = len(self.nodes)
        self._edges: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for i in range(n):
            for j in range(i + 1, n):
                if self.visible(self.nodes[i], self.nodes[j]):
                    w = float(np.hypot(*(self.nodes[i] - self.nodes[j])))
                    self._edges[i].append((j, w))
                    self._edges[j].append((i, w))

    def inside(self, p: np.ndarray) -> bool:
        """Whether a local point lies in the travel obstacle (too close to the block)."""
        return any(b[0] < p[0] < b[2] and b[1] < p[1] < b[3] for b in self.obstacles)

    def visible(self, p: np.ndarray, q: np.ndarray) -> bool:
        return not any(_segment_hits_box(p, q, box) for box in self.obstacles)

    def local(self, world: np.ndarray) -> np.ndarray:
        return geometry.to_local(self.pose, np.asarray(world, dtype=np.float64).reshape(1, 2))[0]

    def world(self, local_points: Sequence[np.ndarray]) -> list[np.ndarray]:
        return list(geometry.to_world(self.pose, np.array(local_points).reshape(-1, 2)))

    def shortest(self, start: np.ndarray, goal: np.ndarray) -> tuple[list[np.ndarray], float] | None:
        """Local-frame waypoints from ``start`` to ``goal`` (both outside the obstacle) and the length."""
        if self.visible(start, goal):
            return [start, goal], float(np.hypot(*(goal - start)))
        n = len(self.nodes)
        goal_cost = {i: float(np.hypot(*(self.nodes[i] - goal))) for i in range(n) if self.visible(self.nodes[i], goal)}
        if not goal_cost:
            return None
        dist = [math.inf] * n
        prev: list[int | None] = [None] * n
        heap: list[tuple[float, int]] = []
        for i in range(n):
            if self.visible(start, self.nodes[i]):
                dist[i] = float(np.hypot(*(self.nodes[i] - start)))
                heapq.heappush(heap, (dist[i], i))
        best, best_node = math.inf, -1
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i] or d >= best:
                continue
            if i in goal_cost and d + goal_cost[i] < best:
                best, best_node = d + goal_cost[i], i
            for j, w in self._edges[i]:
                if d + w < dist[j]:
                    dist[j] = d + w
                    prev[j] = i
                    heapq.heappush(heap, (dist[j], j))
        if best_node < 0:
            return None
        chain = [best_node]
        while prev[chain[-1]] is not None:
            chain.append(prev[chain[-1]])  # type: ignore[arg-type]
        return [start, *[self.nodes[i] for i in reversed(chain)], goal], best


def corner_speed(sin_half_turn: float, accel: float) -> float:
    """Top speed through a corner turning by ``2 asin(sin_half_turn)``: the turn alone changes the
    velocity by ``2 v sin(turn / 2) <= accel``, leaving ``accel`` for the change of speed after it."""
    return accel / (2 * sin_half_turn) if sin_half_turn > 1e-6 else math.inf


def _braking_speed(ahead: float, v_lim: float, accel: float) -> float:
    """Top step length ``ahead`` px before a limit ``v_lim``, braking by ``accel`` per step.

    Counted in steps: braking steps ``v_lim + k a, v_lim + (k - 1) a, ..., v_lim`` cover
    ``(k + 1) v_lim + a k (k + 1) / 2`` px; solving that for ``k`` (not rounded: a whole ``k`` would
    leave a remainder to crawl at ``v_lim``) gives a step after which the same rule asks for exactly
    ``accel`` less, so braking is an even ramp that ends on the limit.
    """
    if math.isinf(v_lim):
        return math.inf
    if ahead <= v_lim:
        return v_lim
    b = v_lim + accel / 2
    k = (-b + math.sqrt(b * b + 2 * accel * (ahead - v_lim))) / accel
    return v_lim + accel * k


def targets_along(
    waypoints: Sequence[np.ndarray],
    start_speed: float,
    max_speed: float,
    end_speed: float,
    accel: float,
) -> list[np.ndarray]:
    """Per-step targets along a world-frame polyline.

    Speed (px/step) ramps up by at most ``accel`` per step to ``max_speed`` and down to ``end_speed`` at
    the end; at each corner it is capped by :func:`corner_speed`, so a step's velocity differs from the
    previous one by about ``2 * accel`` at most (a sharp turn is taken slowly). The last target is the
    last waypoint.
    """
    pts = [np.asarray(p, dtype=np.float64) for p in waypoints]
    keep = [pts[0]]
    for p in pts[1:]:
        if float(np.hypot(*(p - keep[-1]))) > 1e-6:
            keep.append(p)
    pts = keep
    if len(pts) < 2:
        return []
    seg = [float(np.hypot(*(b - a))) for a, b in itertools.pairwise(pts)]
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(cum[-1])
    # speed limits at arc-length positions: corners, and the end
    limits: list[tuple[float, float]] = []
    for i in range(1, len(pts) - 1):
        u, w = (pts[i] - pts[i - 1]) / seg[i - 1], (pts[i + 1] - pts[i]) / seg[i]
        half_turn = math.sqrt(max(0.0, (1.0 - float(np.dot(u, w))) / 2.0))  # sin(turn / 2)
        limits.append((float(cum[i]), corner_speed(half_turn, accel)))
    limits.append((total, end_speed))
    out: list[np.ndarray] = []
    s, v = 0.0, max(0.0, start_speed)
    while s < total - 1e-9:
        v = min(max_speed, v + accel)
        for at, v_lim in limits:
            ahead = at - s
            if ahead <= 1e-9:
                continue
            v = min(v, _braking_speed(ahead, v_lim, accel))
        v = max(v, 0.5)
        s = min(total, s + v)
        k = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        frac = (s - cum[k]) / seg[k]
        out.append(pts[k] + frac * (pts[k + 1] - pts[k]))
    return out
