"""Task names, the paper's difficulty suites, and validation with 'did you mean' hints."""

from __future__ import annotations

import difflib

from fodmp_metaworld.sim import TASK_NAMES, task_constants

#: the FODMP paper's grouping: easy = reaching/pushing, medium = dials, handles, doors,
#: hard = precise contact and tools (three representative tasks each)
SUITES: dict[str, tuple[str, ...]] = {
    "easy": ("reach-v3", "push-v3", "button-press-v3"),
    "medium": ("dial-turn-v3", "door-open-v3", "handle-press-v3"),
    "hard": ("peg-insert-side-v3", "assembly-v3", "hammer-v3"),
}


def validate_task(task: str) -> str:
    """Return ``task`` if MT1 knows it, else raise a ValueError with the closest names."""
    if task in TASK_NAMES:
        return task
    close = difflib.get_close_matches(task, TASK_NAMES, n=3, cutoff=0.6)
    if not close and f"{task}-v3" in TASK_NAMES:
        close = [f"{task}-v3"]
    if close:
        hint = "did you mean " + " or ".join(repr(c) for c in close) + "?"
    else:
        hint = "valid tasks: " + ", ".join(TASK_NAMES)
    raise ValueError(f"unknown MetaWorld task {task!r}; {hint}")


def validate_camera(task: str, camera_name: str) -> str:
    """Return ``camera_name`` if the task's model has it (MuJoCo would silently use a free camera)."""
    cameras = task_constants(task).cameras
    if camera_name not in cameras:
        close = difflib.get_close_matches(camera_name, cameras, n=1, cutoff=0.6)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ValueError(f"task {task!r} has no camera {camera_name!r}; {hint}cameras: {', '.join(cameras)}")
    return camera_name
