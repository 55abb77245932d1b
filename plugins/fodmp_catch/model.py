"""The MuJoCo model of the catching scene, built as MJCF text (no external assets).

Frame: ``x`` lateral (the robot's left-right), ``y`` towards the thrower (depth), ``z`` up; the floor is
``z = 0``. A Cartesian gantry carries the net: ``slide_x`` moves the ``carriage_x`` body, ``slide_y`` the
``carriage_y`` body on it, ``slide_z`` the ``net`` body on that. Joint ranges are the workspace, and each
slide has a velocity servo (``<velocity>`` actuator, high gain, integrated implicitly by
``implicitfast``) whose reference the env computes from the commanded velocity with the speed and
acceleration limits (see :mod:`fodmp_catch.env`). The carriages are gravity compensated, as a real
robot's controller is, so the servo does not sag.

The net is an open box: a floor, a back wall (the side away from the thrower, ``-y``), two side walls
and a low lip at the front (``+y``); the top and the front above the lip are open, so balls arriving
flat enter through the front and steep ones drop in from above. The net body's origin is the centre of
the inner volume (``NET_INNER``): the end-effector position ``ee_pos`` is that point.

Contacts are explicit ``<pair>`` elements (every geom has ``contype = conaffinity = 0``), so only
ball-net and ball-floor contacts exist and each has its own parameters. The net's walls are stiff and
heavily over-damped (``solref`` 5 ms, damping ratio 5: a ball arriving at 6 m/s sinks < 1 cm into a
wall and does not bounce back) with rolling friction (``condim 6``); with the damped spin below, a ball
caught by a still net comes to rest 0.05-0.2 s after it arrives (tuned on arrivals of 3-6 m/s,
descending 10-60 degrees). The floor is a springy ground (a touch there ends the episode anyway).

The ball moves on three slide joints (its position is ``qpos[3:6]`` in world coordinates) plus a ball
joint for its spin, so the spin can be damped without damping the flight.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering by default

from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = [
    "BALL_MASS",
    "BALL_RADIUS",
    "NET_INNER",
    "Geometry",
    "build_model",
    "build_xml",
]

#: a tennis ball (REFERENCE section 11): radius 3.3 cm, 58 g
BALL_RADIUS = 0.033
BALL_MASS = 0.058
#: inner size of the net (x width, y depth, z height) in metres
NET_INNER = (0.26, 0.22, 0.20)
#: half thickness of the net's walls
NET_WALL = 0.012
#: height of the front lip that keeps a resting ball from rolling out of the front
NET_LIP = 0.05
#: masses of the moving parts (kg): carriage x, carriage y, net
CARRIAGE_MASSES = (1.5, 1.0, 0.6)
#: velocity-servo gain per unit of moved mass (N s/m per kg): time constant 1 / 1000 s
SERVO_GAIN_PER_KG = 1000.0
#: rotational damping of the ball (N m s): a net's mesh soaks up spin, so a caught ball does not roll
#: out of its spin; it acts only on the rotation (the ball's translation has slide joints of its own)
BALL_SPIN_DAMPING = 1e-3
NET_GEOMS = ("net_floor", "net_back", "net_left", "net_right", "net_lip")
#: round rims along the walls' top edges, so a ball landing on a wall rolls off instead of resting on it
NET_RIMS = ("rim_back", "rim_left", "rim_right", "rim_lip")


@dataclass(frozen=True)
class Geometry:
    """Where things are: the net's start, the joint ranges (workspace), the thrower."""

    #: net centre (inner volume) at rest, world frame
    start: tuple[float, float, float]
    #: joint ranges relative to ``start``: (low, high) per axis x, y, z
    ranges: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    #: nominal release point of the throws (world), for the thrower's marker
    thrower: tuple[float, float, float]

    def low(self) -> np.ndarray:
        return np.asarray(self.start) + np.array([r[0] for r in self.ranges])

    def high(self) -> np.ndarray:
        return np.asarray(self.start) + np.array([r[1] for r in self.ranges])


def _f(values: object) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(np.asarray(values, dtype=np.float64)))


def _look_at(position: tuple[float, ...], target: tuple[float, ...]) -> str:
    """MJCF ``xyaxes`` of a camera at ``position`` looking at ``target`` with the image's up towards +z."""
    forward = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return _f(np.concatenate([right, up]))


def _tag(tag: str, **attrs: object) -> str:
    """An empty MJCF element; numbers and sequences are written with 6 significant digits."""
    text = []
    for key, value in attrs.items():
        written = value if isinstance(value, str) else _f(value)
        text.append(f'{key}="{written}"')
    return f"<{tag} {' '.join(text)}/>"


def _geom(name: str, **attrs: object) -> str:
    """A geom that collides with nothing by itself (contacts are the explicit pairs only)."""
    return _tag("geom", name=name, **attrs, contype="0", conaffinity="0")


def _net_geoms() -> list[str]:
    """The net's walls (boxes) and round rims along their top edges, in the net body's frame."""
    w, d, h = NET_INNER
    t = NET_WALL
    net_mass = CARRIAGE_MASSES[2]
    walls = {
        "net_floor": ((0, 0, -h / 2 - t), (w / 2 + 2 * t, d / 2 + 2 * t, t), 0.4),
        "net_back": ((0, -d / 2 - t, 0), (w / 2 + 2 * t, t, h / 2), 0.2),
        "net_left": ((-w / 2 - t, 0, 0), (t, d / 2, h / 2), 0.15),
        "net_right": ((w / 2 + t, 0, 0), (t, d / 2, h / 2), 0.15),
        "net_lip": ((0, d / 2 + t, -h / 2 + NET_LIP / 2), (w / 2 + 2 * t, t, NET_LIP / 2), 0.1),
    }
    rims = {
        "rim_back": ((-w / 2 - t, -d / 2 - t, h / 2), (w / 2 + t, -d / 2 - t, h / 2)),
        "rim_left": ((-w / 2 - t, -d / 2 - t, h / 2), (-w / 2 - t, d / 2, h / 2)),
        "rim_right": ((w / 2 + t, -d / 2 - t, h / 2), (w / 2 + t, d / 2, h / 2)),
        "rim_lip": ((-w / 2 - t, d / 2 + t, -h / 2 + NET_LIP), (w / 2 + t, d / 2 + t, -h / 2 + NET_LIP)),
    }
    out = [
        _geom(name, type="box", pos=pos, size=size, mass=net_mass * share, material="net")
        for name, (pos, size, share) in walls.items()
    ]
    out += [
        _geom(name, type="capsule", fromto=(*start, *end), size=t, mass=0.001, material="net")
        for name, (start, end) in rims.items()
    ]
    return out


def build_xml(geometry: Geometry, timestep: float) -> str:
    """MJCF text of the scene for ``geometry`` and physics ``timestep`` (seconds)."""
    _, d, h = NET_INNER
    t = NET_WALL
    sx, sy, sz = geometry.start
    (xl, xh), (yl, yh), (zl, zh) = geometry.ranges
    moved = [sum(CARRIAGE_MASSES[i:]) for i in range(3)]  # mass each slide moves
    gains = [SERVO_GAIN_PER_KG * m for m in moved]
    # gantry frame (visual only): two posts beside the workspace and a top beam
    frame_z = sz + zh + 0.25
    beam_half = (xh - xl) / 2 + 0.25
    beam_x = sx + (xl + xh) / 2
    post_y = sy + yl
    rod_y = -d / 2 - 2 * t - 0.02
    tx, ty, tz = geometry.thrower
    side = (sx + 3.9, sy + 1.3, sz + 0.9)
    behind = (sx, sy - 1.7, sz + 0.6)
    left, right = beam_x - beam_half, beam_x + beam_half
    frame = [
        _geom("floor", type="plane", size=(6, 6, 0.1), material="floor"),
        _geom(
            "post_left", type="cylinder", fromto=(left, post_y, 0, left, post_y, frame_z), size=0.03, material="frame"
        ),
        _geom(
            "post_right",
            type="cylinder",
            fromto=(right, post_y, 0, right, post_y, frame_z),
            size=0.03,
            material="frame",
        ),
        _geom("beam", type="box", pos=(beam_x, post_y, frame_z), size=(beam_half, 0.03, 0.03), material="frame"),
        _geom(
            "thrower", type="cylinder", fromto=(tx, ty + 0.25, 0, tx, ty + 0.25, tz), size=0.05, rgba="0.8 0.4 0.3 1"
        ),
    ]
    carriage_x = _geom(
        "carriage_x",
        type="box",
        pos=(0, yl, frame_z - sz),
        size=(0.05, 0.03, 0.03),
        mass=CARRIAGE_MASSES[0],
        material="frame",
    )
    carriage_y = _geom(
        "carriage_y",
        type="cylinder",
        fromto=(0, rod_y, -h / 2 - t, 0, rod_y, frame_z - sz),
        size=0.015,
        mass=CARRIAGE_MASSES[1],
        material="frame",
    )
    slides = [
        _tag("joint", name=f"slide_{axis}", type="slide", axis=direction, range=bounds, solreflimit="0.004 1")
        for axis, direction, bounds in (("x", "1 0 0", (xl, xh)), ("y", "0 1 0", (yl, yh)), ("z", "0 0 1", (zl, zh)))
    ]
    servos = [
        _tag("velocity", name=f"servo_{axis}", joint=f"slide_{axis}", kv=gain)
        for axis, gain in zip("xyz", gains, strict=True)
    ]
    net_geoms = "\n          ".join(_net_geoms())
    frame_geoms = "\n    ".join(frame)
    actuators = "\n    ".join(servos)
    return f"""
<mujoco model="fodmp_catch">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.6g}" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="1024" offheight="1024"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.85 0.95" rgb2="0.95 0.97 1.0"
             width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.80" rgb2="0.72 0.74 0.70"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8" reflectance="0"/>
    <material name="net" rgba="0.15 0.35 0.75 0.55"/>
    <material name="frame" rgba="0.35 0.35 0.38 1"/>
    <material name="ball" rgba="0.85 0.95 0.15 1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="1 1 5" dir="-0.2 -0.2 -1" directional="true" castshadow="false"/>
    {_tag("camera", name="side", pos=side, xyaxes=_look_at(side, (sx, sy + 1.3, sz - 0.15)), fovy=60)}
    {_tag("camera", name="behind", pos=behind, xyaxes=_look_at(behind, (sx, sy + 1.5, sz)), fovy=55)}
    {frame_geoms}
    <body name="carriage_x" pos="{_f((sx, sy, sz))}" gravcomp="1">
      {slides[0]}
      {carriage_x}
      <body name="carriage_y" gravcomp="1">
        {slides[1]}
        {carriage_y}
        <body name="net" gravcomp="1">
          {slides[2]}
          <site name="net_centre" pos="0 0 0" size="0.006" rgba="1 0 0 1"/>
          {net_geoms}
        </body>
      </body>
    </body>
    <body name="ball">
      <joint name="ball_x" type="slide" axis="1 0 0"/>
      <joint name="ball_y" type="slide" axis="0 1 0"/>
      <joint name="ball_z" type="slide" axis="0 0 1"/>
      <joint name="ball_spin" type="ball" damping="{BALL_SPIN_DAMPING}"/>
      {_tag("inertial", pos="0 0 0", mass=BALL_MASS, diaginertia=[2 / 3 * BALL_MASS * BALL_RADIUS**2] * 3)}
      {_geom("ball", type="sphere", size=BALL_RADIUS, material="ball")}
    </body>
  </worldbody>
  <contact>
    <pair geom1="ball" geom2="floor" condim="3" friction="0.6 0.6" solref="0.01 0.3"/>
{_net_pairs()}
  </contact>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""


def _net_pairs() -> str:
    # stiff, over-damped walls with rolling friction: absorb the ball, then let it settle; the rims have
    # little rolling friction, so nothing balances on them
    walls = [
        f'    <pair geom1="ball" geom2="{name}" condim="6" friction="0.9 0.9 0.01 0.01 0.01" '
        f'solref="0.005 5" solimp="0.95 0.99 0.001"/>'
        for name in NET_GEOMS
    ]
    rims = [
        f'    <pair geom1="ball" geom2="{name}" condim="6" friction="0.5 0.5 0.001 0.0005 0.0005" '
        f'solref="0.005 5" solimp="0.95 0.99 0.001"/>'
        for name in NET_RIMS
    ]
    return "\n".join(walls + rims)


def build_model(geometry: Geometry, timestep: float) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(build_xml(geometry, timestep))
