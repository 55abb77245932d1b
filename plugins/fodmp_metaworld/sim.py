"""The one module that imports MetaWorld and MuJoCo, so headless rendering is chosen before they load.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is imported; EGL renders without a display
(servers, CI). A value the user set is kept.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before the imports below load mujoco

import functools
import warnings
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import metaworld  # noqa: F401 - importing it registers the Meta-World/* gymnasium ids
import mujoco
from metaworld.env_dict import ALL_V3_ENVIRONMENTS
from metaworld.policies import ENV_POLICY_MAP
from metaworld.wrappers import RandomTaskSelectWrapper

# The scripted policies warn on most steps that their gains exceed the action range (the env clips).
warnings.filterwarnings("ignore", category=UserWarning, module=r"metaworld(\.|$)")

#: every MetaWorld v3 task name that MT1 accepts, sorted
TASK_NAMES: tuple[str, ...] = tuple(sorted(ALL_V3_ENVIRONMENTS))

__all__ = [
    "ENV_POLICY_MAP",
    "TASK_NAMES",
    "RandomTaskSelectWrapper",
    "TaskConstants",
    "package_versions",
    "task_constants",
]


@dataclass(frozen=True)
class TaskConstants:
    """Per-task facts that the action mapping and the spec need without a running env."""

    #: metres of mocap motion per unit of the xyz action (MetaWorld's ``action_scale``)
    action_scale: float
    #: box the mocap target is clipped to after every step (``mocap_low``, ``mocap_high``)
    mocap_low: tuple[float, float, float]
    mocap_high: tuple[float, float, float]
    #: seconds per env step (``frame_skip * timestep``)
    control_dt: float
    #: MetaWorld's own episode horizon; stepping past it raises inside the env
    max_path_length: int
    #: cameras defined in the task's MuJoCo model
    cameras: tuple[str, ...]


@functools.cache
def task_constants(task: str) -> TaskConstants:
    """Read the constants from a bare instance of the task's env class (~0.15 s, once per process)."""
    env = ALL_V3_ENVIRONMENTS[task]()
    try:
        model = env.model
        cameras = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam))
        return TaskConstants(
            action_scale=float(env.action_scale),
            mocap_low=tuple(float(v) for v in env.mocap_low),  # type: ignore[arg-type]
            mocap_high=tuple(float(v) for v in env.mocap_high),  # type: ignore[arg-type]
            control_dt=float(env.dt),
            max_path_length=int(env.max_path_length),
            cameras=cameras,
        )
    finally:
        env.close()


def package_versions() -> dict[str, Any]:
    """Versions of the simulation stack, stored with datasets and evals (experts regress between releases)."""
    out: dict[str, Any] = {}
    for dist in ("metaworld", "mujoco", "gymnasium"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:  # pragma: no cover - all three are dependencies of fodmp
            out[dist] = None
    return out
