"""MetaWorld's scripted policies (``metaworld.policies.ENV_POLICY_MAP``) behind fodmp's Expert interface."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fodmp_cli.api import Expert
from fodmp_metaworld.sim import ENV_POLICY_MAP


class MetaWorldExpert(Expert):
    """The task's hand-written policy; stateless, it reads only the 39-D observation."""

    def __init__(self, task: str) -> None:
        if task not in ENV_POLICY_MAP:
            raise ValueError(f"MetaWorld has no scripted policy for task {task!r}")
        self.task = task
        self._policy = ENV_POLICY_MAP[task]()

    @property
    def policy_name(self) -> str:
        return type(self._policy).__name__

    def act(self, obs: Any, info: Mapping[str, Any], env: Any) -> np.ndarray:
        action = self._policy.get_action(np.asarray(obs, dtype=np.float64))
        # The policies emit gains up to ~5 that the env clips anyway; clipping here and casting to the
        # float32 the dataset stores makes the recorded action exactly the one that was executed, so a
        # recorded episode replays bit for bit (render_episode relies on it).
        return np.clip(action, -1.0, 1.0).astype(np.float32)
