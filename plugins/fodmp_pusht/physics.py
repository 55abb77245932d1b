"""Push-T physics: a pymunk 7 space with walls, a PD-driven kinematic pusher and the T-block.

Faithful to Diffusion Policy's ``PushTEnv``: 100 Hz physics, 10 substeps per control step, zero
gravity, ``space.damping = 0`` (bodies keep no velocity between substeps, so the block moves only
while pushed: quasi-static), walls as static segments (5, 5)-(506, 506) of radius 2, an agent circle of
radius 15 on a kinematic body, and a T of mass 1 with the original's moment (3000) and centre of gravity
(0, 45). Shapes keep pymunk's default friction 0 (the original set ``friction`` on bodies, a no-op), so
contacts are frictionless.

:class:`PushTSim` owns no RNG and knows nothing of gymnasium: the env wraps it, and the expert builds
throw-away copies of it (:meth:`PushTSim.from_state`) to try pushes before making them.
"""

from __future__ import annotations

import numpy as np
import pymunk

from fodmp_pusht import geometry

SIM_HZ = 100
CONTROL_HZ = 10
SUBSTEPS = SIM_HZ // CONTROL_HZ
DT = 1.0 / SIM_HZ
K_P, K_V = 100.0, 20.0
WALLS = (((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506)))
WALL_RADIUS = 2.0


class _ContactCounter:
    """Counts contact points of every solved collision, as Diffusion Policy's ``n_contacts``."""

    def __init__(self) -> None:
        self.points = 0

    def post_solve(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self.points += len(arbiter.contact_point_set.points)


class PushTSim:
    """One Push-T world. State is ``[agent x, agent y, block x, block y, block angle]`` plus agent velocity."""

    def __init__(self) -> None:
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.damping = 0.0
        self.space.add(*[pymunk.Segment(self.space.static_body, a, b, WALL_RADIUS) for a, b in WALLS])
        self.agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.agent.position = geometry.AGENT_START
        self.space.add(self.agent, pymunk.Circle(self.agent, geometry.AGENT_RADIUS))

        self.block = pymunk.Body(geometry.BLOCK_MASS, geometry.BLOCK_MOMENT)
        bar = pymunk.Poly(self.block, geometry.BAR_VERTICES.tolist())
        stem = pymunk.Poly(self.block, geometry.STEM_VERTICES.tolist())
        self.block.center_of_gravity = geometry.BLOCK_COG
        self.block.position = (256.0, 300.0)
        self.space.add(self.block, bar, stem)

        self._contacts = _ContactCounter()
        # pymunk 7: collision handlers are registered with on_collision (add_collision_handler is gone);
        # every shape keeps collision type 0, so the original's (0, 0) handler sees every pair
        self.space.on_collision(0, 0, post_solve=self._contacts.post_solve)

    @classmethod
    def from_state(cls, state: np.ndarray, agent_velocity: np.ndarray | None = None) -> PushTSim:
        sim = cls()
        sim.set_state(state, agent_velocity)
        return sim

    def set_state(self, state: np.ndarray, agent_velocity: np.ndarray | None = None) -> None:
        """Place agent and block exactly at ``state`` (5 values), at rest unless ``agent_velocity`` is given.

        The angle is set before the position: pymunk rotates a body about its centre of gravity, so
        setting the position last is what makes ``block.position`` equal the requested one (Diffusion
        Policy's non-legacy order). Unlike the original no physics step follows, so the state read back is
        exactly the one given; an overlap, if any, is resolved by the next step.
        """
        values = np.asarray(state, dtype=np.float64).reshape(-1)
        if values.shape != (5,) or not np.all(np.isfinite(values)):
            raise ValueError(f"a Push-T state is 5 finite numbers [ax, ay, bx, by, angle], got {state!r}")
        self.agent.position = (float(values[0]), float(values[1]))
        vel = (0.0, 0.0) if agent_velocity is None else tuple(float(v) for v in agent_velocity)
        self.agent.velocity = vel
        self.block.velocity = (0.0, 0.0)
        self.block.angular_velocity = 0.0
        self.block.angle = float(values[4])
        self.block.position = (float(values[2]), float(values[3]))
        self.space.reindex_shapes_for_body(self.agent)
        self.space.reindex_shapes_for_body(self.block)

    def step(self, target: np.ndarray) -> int:
        """One control step toward the absolute ``target``; returns contact points per substep (ceil)."""
        tx, ty = float(target[0]), float(target[1])
        self._contacts.points = 0
        agent = self.agent
        for _ in range(SUBSTEPS):
            px, py = agent.position
            vx, vy = agent.velocity
            agent.velocity = (vx + (K_P * (tx - px) - K_V * vx) * DT, vy + (K_P * (ty - py) - K_V * vy) * DT)
            self.space.step(DT)
        return int(np.ceil(self._contacts.points / SUBSTEPS))

    @property
    def agent_pos(self) -> np.ndarray:
        return np.array(self.agent.position, dtype=np.float64)

    @property
    def agent_vel(self) -> np.ndarray:
        return np.array(self.agent.velocity, dtype=np.float64)

    @property
    def block_pose(self) -> np.ndarray:
        """``(x, y, angle)`` with the raw (unwrapped) angle, as Diffusion Policy's ``info['block_pose']``."""
        x, y = self.block.position
        return np.array([x, y, self.block.angle], dtype=np.float64)

    def state(self) -> np.ndarray:
        """``[agent x, agent y, block x, block y, angle mod 2 pi]``, Diffusion Policy's state observation."""
        pose = self.block_pose
        return np.array([*self.agent.position, pose[0], pose[1], pose[2] % (2 * np.pi)], dtype=np.float64)
