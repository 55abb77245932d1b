"""A dataset read for training: split by episode, normalized with training statistics, cut into windows."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fodmp_cli import registry
from fodmp_cli.api import EnvPlugin, EnvSpec
from fodmp_cli.artifacts import tree_sha256
from fodmp_cli.data.episodes import episode_arrays, fit_normalizer, normalize_episode
from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.data.replay_buffer import ReplayBuffer
from fodmp_cli.data.windows import Windows, build_windows, split_episodes
from fodmp_cli.errors import UserError
from fodmp_cli.memory import require_memory
from fodmp_cli.recipe import Recipe

if TYPE_CHECKING:
    pass


@dataclass
class TrainingData:
    train: Windows
    val: Windows | None
    normalizer: Normalizer
    spec: EnvSpec
    plugin: EnvPlugin
    train_episodes: list[int]
    val_episodes: list[int]
    dataset_sha256: str
    dataset_seeds: list[int]


#: bytes per window value while windows are built: the float64 parts, their concatenation, the float32 result
_WINDOW_BYTES_PER_VALUE = 20


def check_window_sizes(recipe: Recipe, store_path: Path, lengths: list[int], obs_dim: int, spec: EnvSpec) -> None:
    """Refuse, before building them, windows no demonstration fills or that would not fit in memory."""
    horizon = recipe.horizon
    longest = max(lengths, default=0)
    if horizon.pred > longest:
        raise UserError(
            f"horizon.pred {horizon.pred}: longer than the longest episode of {store_path} ({longest} steps); a plan "
            "cannot learn to predict past what the demonstrations show"
        )
    dof = spec.action_mapping.trajectory_dim
    values = sum(lengths) * (horizon.obs * obs_dim + horizon.pred * dof + 2 * dof)
    require_memory(
        _WINDOW_BYTES_PER_VALUE * values, f"the training windows of horizon.obs {horizon.obs} / pred {horizon.pred}"
    )


def load_training_data(recipe: Recipe, store_path: Path, normalizer: Normalizer | None = None) -> TrainingData:
    """Read the dataset, split by episode, normalize with training statistics and cut windows."""

    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    if plugin.suite():
        raise UserError(
            f"recipe {recipe.name!r} names a suite of tasks; training and distillation take one task per recipe "
            "(collect the suite at once, then train each task's own recipe)"
        )
    if not store_path.exists():
        raise UserError(f"{store_path}: dataset not found; run `fodmp collect` first or pass --data")
    try:
        buffer = ReplayBuffer.open(store_path)
    except ValueError as exc:
        raise UserError(f"{store_path}: {exc}") from None
    stored_env = (buffer.attrs or {}).get("env", {})
    stored_name = stored_env.get("name") if isinstance(stored_env, dict) else None
    if stored_name is not None and stored_name != recipe.env.name:
        raise UserError(
            f"{store_path}: dataset was collected with env {stored_name!r}, the recipe names {recipe.env.name!r}"
        )
    spec = plugin.spec()
    try:
        episodes = [episode_arrays(buffer.episode(i), plugin, spec) for i in range(buffer.n_episodes)]
    except ValueError as exc:
        raise UserError(f"{store_path}: {exc}") from None
    check_window_sizes(recipe, store_path, [len(e.obs) for e in episodes], episodes[0].obs.shape[1], spec)
    train_idx, val_idx = split_episodes(len(episodes), recipe.data.val_fraction, recipe.seed)
    if normalizer is None:
        normalizer = fit_normalizer([episodes[i] for i in train_idx])

    def windows(indices: list[int]) -> Windows:
        eps = [normalize_episode(episodes[i], normalizer) for i in indices]
        return build_windows(eps, recipe.horizon.obs, recipe.horizon.pred, spec.control_dt)

    return TrainingData(
        train=windows(train_idx),
        val=windows(val_idx) if val_idx else None,
        normalizer=normalizer,
        spec=spec,
        plugin=plugin,
        train_episodes=train_idx,
        val_episodes=val_idx,
        dataset_sha256=tree_sha256(store_path),
        dataset_seeds=[int(s) for s in buffer.episode_seeds] if buffer.episode_seeds is not None else [],
    )
