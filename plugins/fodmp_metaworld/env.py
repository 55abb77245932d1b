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
``reset()`` without a seed continues the stream of the last seed, or starts from fresh entropy on a
new env (gymnasium's convention): reproducible runs pass seeds.
"""

from __future__ import annotations

import threading
from typing import Any, ClassVar, Literal

import gymnasium
import numpy as np

from fodmp_metaworld.sim import RandomTaskSelectWrapper
from fodmp_metaworld.tasks import validate_camera, validate_task

GYM_ID = "fodmp/MetaWorld-v0"
GoalMode = Literal["per_seed", "mt1"]


def register_gym_env() -> None:
    """Register ``fodmp/MetaWorld-v0`` once; ``gymnasium.make(GYM_ID, task="push-v3", ...)`` then works."""
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(
            id=GYM_ID,
            entry_point="fodmp_metaworld.env:MetaWorldEnv",
            max_episode_steps=500,  # MetaWorld's horizon; gymnasium.make(max_episode_steps=N) shortens it
            # the passive checker would warn on every make about MetaWorld's degenerate goal bounds;
            # the tests run gymnasium's full check_env on this id instead
            disable_env_checker=True,
        )


#: serializes MT1 construction within a process (see MetaWorldEnv.__init__)
_MT1_CONSTRUCTION = threading.Lock()


class MetaWorldEnv(gymnasium.Env):
    """Entry point of ``fodmp/MetaWorld-v0``: one MT1 task with seeded episodes.

    ``info`` gains ``is_success`` (from MetaWorld's ``success``), ``ee_command`` (the command in force,
    ``(mocap_pos, gripper ctrl)``: the point in decoder space that the next action moves, see
    :mod:`fodmp_metaworld.mapping`) and ``ee_command_vel`` (its change over the last step per second,
    zero right after reset). The MT1 env is held, not wrapped, so ``env.spec.make()`` recreates this env
    exactly; the simulator itself is ``env.unwrapped.sawyer``.
    """

    # as SawyerXYZEnv declares them (80 fps = 1 / (5 substeps x 2.5 ms))
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 80}

    def __init__(
        self,
        task: str,
        goals: GoalMode = "per_seed",
        mt1_seed: int = 0,
        terminate_on_success: bool = True,
        render_mode: str | None = None,
        render_size: int = 128,
        camera_name: str = "corner",
    ) -> None:
        validate_task(task)
        validate_camera(task, camera_name)
        if goals not in ("per_seed", "mt1"):
            raise ValueError(f"goals must be 'per_seed' or 'mt1', got {goals!r}")
        self.task = task
        self._goals = goals
        # MetaWorld builds MT1's goals with process-global numpy randomness: two envs made at once in one
        # process (two robots in two threads) can interleave and fail its "50 unique goals" check.
        with _MT1_CONSTRUCTION:
            self._mt1 = gymnasium.make(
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
        sampler = _find_task_sampler(self._mt1)
        sampler.toggle_sample_tasks_on_reset(False)  # reset() below chooses the goal itself
        self._tasks = list(sampler.tasks)
        self.sawyer = self._mt1.unwrapped
        # set_task also puts the goal into the observation (MT1 is fully observable)
        self.sawyer.set_task(self._tasks[0])
        if goals == "per_seed":
            self.sawyer._freeze_rand_vec = False
            self.sawyer.seeded_rand_vec = True  # draw from sawyer.np_random, which reset() replaces
        # MetaWorld's observation_space has wrong goal bounds; step() clips to sawyer_observation_space
        self.observation_space = self.sawyer.sawyer_observation_space
        self.action_space = self.sawyer.action_space
        self.render_mode = render_mode
        self._dt = float(self.sawyer.dt)
        self._previous_command: np.ndarray | None = None
        self._upside_down = False
        if render_mode is not None:
            self._upside_down = _configure_cheap_rendering(self.sawyer, camera_name)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        # one generator for this env and the simulator: it draws the goal (per_seed) or picks it (mt1)
        self.sawyer.np_random = self.np_random
        if self._goals == "mt1":
            self.sawyer.set_task(self._tasks[int(self.np_random.integers(len(self._tasks)))])
        obs, info = self._mt1.reset(options=options)
        self._previous_command = None
        return obs, self._augment(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self._mt1.step(action)
        return obs, float(reward), bool(terminated), bool(truncated), self._augment(info)

    def render(self) -> Any:
        frame = self._mt1.render()
        if self._upside_down and isinstance(frame, np.ndarray):
            frame = np.ascontiguousarray(frame[::-1, ::-1])
        return frame

    def close(self) -> None:
        self._mt1.close()

    def _augment(self, info: dict[str, Any]) -> dict[str, Any]:
        data = self.sawyer.data
        command = np.concatenate([data.mocap_pos[0], np.clip(data.ctrl[:1], -1.0, 1.0)])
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
