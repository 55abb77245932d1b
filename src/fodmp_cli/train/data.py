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
