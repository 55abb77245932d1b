"""Rolling out an env plugin's scripted expert: one seeded episode -> per-step arrays for the dataset.

Per step: ``plugin.record(obs, info)`` (the record keys), the expert's action (``action``) and, unless
the decoder models the action itself, ``plugin.trajectory_target(record, action)`` under the key
``spec.action_mapping.trajectory``. An episode ends at termination, truncation or
``spec.max_episode_steps``; it succeeded if ``plugin.is_success(info)`` held after any step.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fodmp_cli import registry
from fodmp_cli.api import EnvPlugin, EnvSpec


@dataclass
class EpisodeResult:
    attempt: int
    seed: int
    success: bool
    #: index of the first step after which ``plugin.is_success(info)`` held; -1 if never
    success_step: int
    arrays: dict[str, np.ndarray] = field(default_factory=dict)


def build_plugin(env_name: str, config: Mapping[str, Any]) -> EnvPlugin:
    """The env plugin ``env_name`` with a JSON config (how collect workers rebuild it)."""
    cls = registry.load_env(env_name)
    return cls(cls.Config.model_validate(dict(config)))


class EpisodeRunner:
    """Owns one plugin's env and expert and rolls out seeded episodes with them."""

    def __init__(self, plugin: EnvPlugin) -> None:
        self.plugin = plugin
        self.spec: EnvSpec = plugin.spec()
        trajectory = self.spec.action_mapping.trajectory
        # data/action and data/<trajectory> are written by the rollout itself; a record key of the same
        # name would be overwritten silently
        clashes = {"action", trajectory} & set(self.spec.record_shapes)
        if clashes:
            raise ValueError(
                f"{type(plugin).__name__}: record key(s) {sorted(clashes)} clash with the dataset's "
                "action/trajectory keys"
            )
        self.env = plugin.make_env()
        self.expert = plugin.make_expert()

    def _check_shape(self, what: str, value: np.ndarray, expected: tuple[int, ...]) -> None:
        if value.shape != expected:
            raise ValueError(f"{type(self.plugin).__name__}: {what} has shape {value.shape}, spec says {expected}")

    def run(self, attempt: int, seed: int) -> EpisodeResult:
        spec, plugin = self.spec, self.plugin
        trajectory = spec.action_mapping.trajectory
        columns: dict[str, list[np.ndarray]] = {key: [] for key in spec.record_shapes}
        actions: list[np.ndarray] = []
        targets: list[np.ndarray] = []
        success_step = -1
        obs, info = self.env.reset(seed=seed)
        self.expert.reset(self.env, seed)
        for step in range(spec.max_episode_steps):
            record = plugin.record(obs, info)
            if set(record) != set(spec.record_shapes):
                raise ValueError(
                    f"{type(plugin).__name__}.record() returned keys {sorted(record)}, "
                    f"spec.record_shapes has {sorted(spec.record_shapes)}"
                )
            for key, value in record.items():
                array = np.array(value, copy=True)  # envs may hand out views of buffers they reuse
                self._check_shape(f"record[{key!r}]", array, tuple(spec.record_shapes[key]))
                columns[key].append(array)
            action = np.array(self.expert.act(obs, info, self.env), copy=True)
            self._check_shape("the expert's action", action, (spec.action_dim,))
            if trajectory != "action":
                target = np.asarray(plugin.trajectory_target(record, action))
                self._check_shape(f"trajectory_target ({trajectory!r})", target, (spec.action_mapping.trajectory_dim,))
                targets.append(np.array(target, copy=True))
            actions.append(action.copy())  # stored as commanded, even if the env clips its argument in place
            obs, _reward, terminated, truncated, info = self.env.step(action)
            if success_step < 0 and plugin.is_success(info):
                success_step = step
            if terminated or truncated:
                break
        arrays = {key: np.stack(values) for key, values in columns.items()}
        arrays["action"] = np.stack(actions)
        if trajectory != "action":
            arrays[trajectory] = np.stack(targets)
        return EpisodeResult(attempt, seed, success_step >= 0, success_step, arrays)

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if callable(close):
            close()
