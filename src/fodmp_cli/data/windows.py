"""Windowed training samples from recorded episodes: observation history, future trajectory, (y0, dy0).

Timing convention (shared with the executor in ``runtime/executor.py``, so training and execution agree): at env
step ``i`` the policy sees observations ``i-T_obs+1 .. i`` and plans from the previously *commanded*
trajectory point ``y0 = traj[i-1]`` with ``dy0 = (traj[i-1] - traj[i-2]) / dt`` (MPD's choice). The plan's
points at ``dt, 2dt, ..., T_pred dt`` are the targets ``traj[i], ..., traj[i+T_pred-1]``; the first is
executed at step ``i``. Before the first command of an episode the measured initial state stands in for
``traj[-1]`` (and ``traj[-2]``), exactly as the executor does at reset.

Padding at episode edges follows Diffusion Policy: observations repeat the first step, trajectories
repeat the last step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class EpisodeArrays:
    """One episode: ``obs[L, O]``, ``traj[L, D]`` and the measured initial state ``init_pos/init_vel[D]``."""

    obs: np.ndarray
    traj: np.ndarray
    init_pos: np.ndarray
    init_vel: np.ndarray

    def __post_init__(self) -> None:
        if self.obs.ndim != 2 or self.traj.ndim != 2 or len(self.obs) != len(self.traj):
            raise ValueError(
                f"episode needs obs [L, O] and traj [L, D] of equal length, got {self.obs.shape} and {self.traj.shape}"
            )
        if len(self.obs) == 0:
            raise ValueError("episode is empty")


@dataclass
class Windows:
    """All training windows of a set of episodes, as tensors indexed by sample."""

    obs: torch.Tensor  # [N, T_obs, O]
    traj: torch.Tensor  # [N, T_pred, D]
    y0: torch.Tensor  # [N, D]
    dy0: torch.Tensor  # [N, D]
    episode: torch.Tensor  # [N] episode index of each window

    def __len__(self) -> int:
        return self.obs.shape[0]

    def select(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"obs": self.obs[index], "traj": self.traj[index], "y0": self.y0[index], "dy0": self.dy0[index]}


def within_episode_spread(windows: Windows) -> torch.Tensor:
    """``[O]``: each observation dimension's std along an episode, averaged over the episodes (each step is the
    newest observation of one window); 0 for a dimension that stays put within every episode."""
    newest = windows.obs[:, -1, :].to(torch.float64)
    spreads = [newest[windows.episode == e].std(dim=0, correction=0) for e in torch.unique(windows.episode)]
    return torch.stack(spreads).mean(dim=0).to(windows.obs.dtype)


def initial_conditions(
    traj: np.ndarray, init_pos: np.ndarray, init_vel: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(y0[L, D], dy0[L, D])`` for plans starting at each step of one episode (see module docstring)."""
    previous = np.concatenate([init_pos[None], traj[:-1]], axis=0)  # traj[i-1], measured state at i = 0
    before = np.concatenate([init_pos[None], previous[:-1]], axis=0)  # traj[i-2]
    dy0 = (previous - before) / dt
    dy0[0] = init_vel
    return previous, dy0


def build_windows(episodes: Sequence[EpisodeArrays], obs_steps: int, pred_steps: int, dt: float) -> Windows:
    if not episodes:
        raise ValueError("no episodes to build training windows from")
    obs_out, traj_out, y0_out, dy0_out, ep_out = [], [], [], [], []
    for index, ep in enumerate(episodes):
        length = len(ep.obs)
        steps = np.arange(length)
        obs_idx = np.clip(steps[:, None] + np.arange(-obs_steps + 1, 1)[None, :], 0, length - 1)
        traj_idx = np.clip(steps[:, None] + np.arange(pred_steps)[None, :], 0, length - 1)
        y0, dy0 = initial_conditions(ep.traj, ep.init_pos, ep.init_vel, dt)
        obs_out.append(ep.obs[obs_idx])
        traj_out.append(ep.traj[traj_idx])
        y0_out.append(y0)
        dy0_out.append(dy0)
        ep_out.append(np.full(length, index))

    def cat(parts: list[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.concatenate(parts, axis=0).astype(np.float32))

    return Windows(
        obs=cat(obs_out),
        traj=cat(traj_out),
        y0=cat(y0_out),
        dy0=cat(dy0_out),
        episode=torch.from_numpy(np.concatenate(ep_out)),
    )


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Train/validation split by episode (never by window, so validation windows are unseen motions)."""
    if n_episodes < 1:
        raise ValueError("dataset has no episodes")
    order = np.random.default_rng(seed).permutation(n_episodes)
    n_val = min(int(n_episodes * val_fraction), n_episodes - 1)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())
