"""Parameter networks ``E(noisy trajectory, observations, initial state, noise level) -> decoder params``."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fodmp_cli.models.nets.mlp import ResidualMLP
from fodmp_cli.models.nets.transformer import TrajectoryTransformer


@dataclass(frozen=True)
class NetShapes:
    """The shapes a parameter network is built for."""

    pred_steps: int  # T
    dof: int  # D
    obs_steps: int  # T_obs
    obs_dim: int  # O
    num_params: int  # P


def build_network(kind: str, shapes: NetShapes, **sizes: int | float) -> torch.nn.Module:
    """Build the network named by ``recipe.teacher.network.kind`` with the recipe's sizes."""
    if kind == "mlp":
        return ResidualMLP(
            shapes,
            width=int(sizes["width"]),
            depth=int(sizes["depth"]),
            sigma_embedding=int(sizes["sigma_embedding"]),
            dropout=float(sizes["dropout"]),
        )
    if kind == "transformer":
        return TrajectoryTransformer(
            shapes,
            width=int(sizes["width"]),
            depth=int(sizes["depth"]),
            heads=int(sizes["heads"]),
            ff_mult=int(sizes["ff_mult"]),
            sigma_embedding=int(sizes["sigma_embedding"]),
            dropout=float(sizes["dropout"]),
        )
    raise ValueError(f"unknown network kind {kind!r}; expected 'mlp' or 'transformer'")


__all__ = ["NetShapes", "ResidualMLP", "TrajectoryTransformer", "build_network"]
