"""From a recorded dataset to normalized training episodes, following the env plugin's declarations."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from fodmp_cli.api import EnvPlugin, EnvSpec
from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.data.windows import EpisodeArrays


def episode_arrays(episode: Mapping[str, np.ndarray], plugin: EnvPlugin, spec: EnvSpec) -> EpisodeArrays:
    """The policy observation, decoder-space trajectory and measured initial state of one episode."""
    traj_key = spec.action_mapping.trajectory
    for key in (spec.obs_key, traj_key):
        if key not in episode:
            raise ValueError(f"dataset has no per-step array {key!r} (has {sorted(episode)})")
    obs = np.asarray(episode[spec.obs_key], dtype=np.float64)
    obs = obs.reshape(len(obs), -1)
    traj = np.asarray(episode[traj_key], dtype=np.float64).reshape(len(obs), -1)
    if traj.shape[1] != spec.action_mapping.trajectory_dim:
        raise ValueError(
            f"dataset {traj_key!r} has {traj.shape[1]} columns, the env declares {spec.action_mapping.trajectory_dim}"
        )
    first = {key: np.asarray(values[0]) for key, values in episode.items()}
    init_pos, init_vel = plugin.measured_trajectory_state(first)
    return EpisodeArrays(
        obs=obs, traj=traj, init_pos=np.asarray(init_pos, np.float64), init_vel=np.asarray(init_vel, np.float64)
    )


def fit_normalizer(episodes: Sequence[EpisodeArrays]) -> Normalizer:
    """Statistics over the training episodes; initial positions count too, since plans start there."""
    return Normalizer.fit(
        {
            "obs": np.concatenate([e.obs for e in episodes]),
            "traj": np.concatenate([np.concatenate([e.traj, e.init_pos[None]]) for e in episodes]),
        }
    )


def normalize_episode(ep: EpisodeArrays, normalizer: Normalizer) -> EpisodeArrays:
    def norm(key: str, x: np.ndarray) -> np.ndarray:
        return normalizer.normalize(key, torch.from_numpy(x)).numpy()

    return EpisodeArrays(
        obs=norm("obs", ep.obs),
        traj=norm("traj", ep.traj),
        init_pos=norm("traj", ep.init_pos),
        init_vel=normalizer.scale_rate("traj", torch.from_numpy(ep.init_vel)).numpy(),
    )
