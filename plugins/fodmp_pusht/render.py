"""Off-screen rendering of a Push-T state to an ``[H, W, 3] uint8`` array (PIL; no pygame, no display).

The picture follows Diffusion Policy's: white 512 x 512 canvas, image row = workspace y, light-green
goal T, slate-grey block, royal-blue agent, light-grey walls, and a red cross at the latest action.
It is drawn at 512 x 512 and then resized with a box filter, as the original drew at 512 and resized.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from fodmp_pusht import geometry, physics

_CANVAS = int(geometry.WORKSPACE)
# pygame's named colours used by the original
_WHITE = (255, 255, 255)
_GOAL = (144, 238, 144)  # LightGreen
_BLOCK = (119, 136, 153)  # LightSlateGray
_AGENT = (65, 105, 225)  # RoyalBlue
_WALL = (211, 211, 211)  # LightGray
_ACTION = (255, 0, 0)


def _polygon(draw: ImageDraw.ImageDraw, pose: np.ndarray, local: np.ndarray, colour: tuple[int, int, int]) -> None:
    draw.polygon([tuple(p) for p in geometry.to_world(pose, local).tolist()], fill=colour)


def render_state(
    agent_pos: np.ndarray,
    block_pose: np.ndarray,
    size: int,
    action: np.ndarray | None = None,
) -> np.ndarray:
    """One frame of the scene, ``[size, size, 3] uint8``."""
    if size < 1:
        raise ValueError(f"render size must be a positive number of pixels, got {size}")
    image = Image.new("RGB", (_CANVAS, _CANVAS), _WHITE)
    draw = ImageDraw.Draw(image)
    for local in (geometry.BAR_VERTICES, geometry.STEM_VERTICES):
        _polygon(draw, geometry.GOAL_POSE, local, _GOAL)
    for a, b in physics.WALLS:
        draw.line([a, b], fill=_WALL, width=int(2 * physics.WALL_RADIUS))
    for local in (geometry.BAR_VERTICES, geometry.STEM_VERTICES):
        _polygon(draw, np.asarray(block_pose), local, _BLOCK)
    ax, ay = float(agent_pos[0]), float(agent_pos[1])
    r = geometry.AGENT_RADIUS
    draw.ellipse([ax - r, ay - r, ax + r, ay + r], fill=_AGENT)
    if action is not None:
        cx, cy = float(action[0]), float(action[1])
        arm = 12.0
        width = max(2, round(3 * _CANVAS / max(size, 1) / 4))
        draw.line([(cx - arm, cy), (cx + arm, cy)], fill=_ACTION, width=width)
        draw.line([(cx, cy - arm), (cx, cy + arm)], fill=_ACTION, width=width)
    if size != _CANVAS:
        image = image.resize((size, size), Image.Resampling.BOX)
    return np.asarray(image, dtype=np.uint8).copy()
