"""The gymnasium env ``fodmp/MetaWorld-v0``: MetaWorld MT1 with seeded episodes, success and set-points.

Seeding. MT1 builds 50 goal vectors from its make seed, and its ``RandomTaskSelectWrapper`` picks one on
every reset from an RNG that ``reset(seed=...)`` never reaches: ``SawyerXYZEnv.reset`` ignores the seed.
So in plain MT1 the same episode seed gives different goals depending on how many resets came before.
This wrapper takes over the choice:

* ``goals="per_seed"`` (default): ``reset(seed=s)`` draws the goal and object positions from the task's
  own reset space with a generator seeded by ``s`` (MetaWorld's ``seeded_rand_vec`` path; the same
  distribution MT1 samples its 50 goals from). Every seed is its own episode, so evaluation seeds are
  held out from collection seeds.
* ``goals="mt1"``: ``reset(seed=s)`` picks one of MT1's 50 pre-generated goals (those of make seed
  ``mt1_seed``) with a generator seeded by ``s``: the MT1 benchmark protocol, made reproducible.

Either way the episode depends only on ``s`` (and ``mt1_seed``), never on the episodes before it.
``reset()`` without a seed continues the stream of the last seed (gymnasium's convention).
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium
import numpy as np
from gymnasium.utils import seeding

from fodmp_metaworld.sim import RandomTaskSelectWrapper
from fodmp_metaworld.tasks import validate_camera, validate_task

GYM_ID = "fodmp/MetaWorld-v0"
GoalMode = Literal["per_seed", "mt1"]


def register_gym_env() -> None:
    """Register ``fodmp/MetaWorld-v0`` once; ``gymnasium.make(GYM_ID, task="push-v3", ...)`` then works."""
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(
            id=GYM_ID,
            entry_point="fodmp_metaworld.env:make_metaworld_env",
            max_episode_steps=500,  # MetaWorld's horizon; gymnasium.make(max_episode_steps=N) shortens it
            # the passive checker would warn on every make about MetaWorld's degenerate goal bounds;
            # the tests run gymnasium's full check_env on this id instead
            disable_env_checker=True,
        )


def make_metaworld_env(
    task: str,
    goals: GoalMode = "per_seed",
    mt1_seed: int = 0,
    terminate_on_success: bool = True,
    render_mode: str | None = None,
    render_size: int = 128,
    camera_name: str = "corner",
) -> gymnasium.Env:
    """Entry point of ``fodmp/MetaWorld-v0`` (also usable directly)."""
    validate_task(task)
    validate_camera(task, camera_name)
    if goals not in ("per_seed", "mt1"):
        raise ValueError(f"goals must be 'per_seed' or 'mt1', got {goals!r}")
    inner = gymnasium.make(
        "Meta-World/MT1",
        env_name=task,
        seed=mt1_seed,
        terminate_on_success=terminate_on_success,
        render_mode=render_mode,
        camera_name=camera_name,
        width=render_size,
        height=render_size,
        disable_env_checker=True,
    )
    return SeededMetaWorld(inner, goals=goals, camera_name=camera_name)


class SeededMetaWorld(gymnasium.Wrapper):
    """Deterministic per-seed episodes; ``info`` gains ``is_success``, ``ee_command`` and ``ee_command_vel``.

    ``info["ee_command"]`` is the command in force, ``(mocap_pos, gripper ctrl)``: the point in decoder
    space that the next action moves (see :mod:`fodmp_metaworld.mapping`). ``info["ee_command_vel"]`` is
    its change over the last step divided by the control period (zero right after reset).
    """

    def __init__(self, env: gymnasium.Env, goals: GoalMode, camera_name: str) -> None:
        super().__init__(env)
        self._goals = goals
        self._sampler = _find_task_sampler(env)
        self._sampler.toggle_sample_tasks_on_reset(False)  # this wrapper chooses the goal itself
        self._tasks = list(self._sampler.tasks)
        base = env.unwrapped
        # set_task also switches the goal into the observation (MT1 is fully observable)
        base.set_task(self._tasks[0])
        if goals == "per_seed":
            base._freeze_rand_vec = False
            base.seeded_rand_vec = True  # draw from base.np_random, which reset(seed) reseeds below
        # MetaWorld's own observation_space has wrong goal bounds; sawyer_observation_space is what
        # step() clips observations to
        self.observation_space = base.sawyer_observation_space
        self.action_space = base.action_space
        self._dt = float(base.dt)
        self._previous_command: np.ndarray | None = None
        self._upside_down = False
        if env.render_mode is not None:
            self._upside_down = _configure_cheap_rendering(base, camera_name)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        base = self.env.unwrapped
        if seed is not None:
            base.np_random, _ = seeding.np_random(seed)
        if self._goals == "mt1":
            base.set_task(self._tasks[int(base.np_random.integers(len(self._tasks)))])
        obs, info = self.env.reset(seed=seed, options=options)  # MetaWorld ignores this seed
        self._previous_command = None
        return obs, self._augment(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float(reward), bool(terminated), bool(truncated), self._augment(info)

    def render(self) -> Any:
        frame = self.env.render()
        if self._upside_down and isinstance(frame, np.ndarray):
            frame = np.ascontiguousarray(frame[::-1, ::-1])
        return frame

    def _augment(self, info: dict[str, Any]) -> dict[str, Any]:
        base = self.env.unwrapped
        command = np.concatenate([base.data.mocap_pos[0], np.clip(base.data.ctrl[:1], -1.0, 1.0)])
        previous = command if self._previous_command is None else self._previous_command
        self._previous_command = command
        out = dict(info)
        out["is_success"] = bool(info.get("success", 0.0))
        out["ee_command"] = command
        out["ee_command_vel"] = (command - previous) / self._dt
        return out


def _find_task_sampler(env: gymnasium.Env) -> RandomTaskSelectWrapper:
    layer: Any = env
    while isinstance(layer, gymnasium.Wrapper):
        if isinstance(layer, RandomTaskSelectWrapper):
            return layer
        layer = layer.env
    raise RuntimeError(
        "Meta-World/MT1 no longer wraps its env in RandomTaskSelectWrapper; fodmp_metaworld needs updating"
    )


def _configure_cheap_rendering(base: Any, camera_name: str) -> bool:
    """Turn off multisampling, shadows and reflections (~100 ms -> ~10 ms a frame at 128 px).

    Must run before the first render creates the GL context. Returns whether the camera is mounted
    upside down (MetaWorld's ``corner*`` cameras look at the table with image-up pointing at the
    floor), in which case frames are rotated by 180 degrees (a rotation, so nothing is mirrored).
    """
    model = base.model
    model.vis.quality.offsamples = 0
    model.vis.quality.shadowsize = 0
    model.mat_reflectance[:] = 0.0
    camera_up = base.data.camera(camera_name).xmat.reshape(3, 3)[:, 1]
    return bool(camera_up[2] < 0.0)
