"""Datasets: the zarr replay buffer written by ``fodmp collect`` and read by training."""

from fodmp_cli.data.replay_buffer import (
    STORE_FORMAT,
    Repair,
    ReplayBuffer,
    ReplayBufferError,
    ReplayBufferWriter,
)
from fodmp_cli.data.seeds import SEED_SCHEME, episode_seed

__all__ = [
    "SEED_SCHEME",
    "STORE_FORMAT",
    "Repair",
    "ReplayBuffer",
    "ReplayBufferError",
    "ReplayBufferWriter",
    "episode_seed",
]
