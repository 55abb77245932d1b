"""Residual MLP parameter network: the CPU default (a 3x512 forward is ~0.1 ms at batch 1 here)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from fodmp_cli.nets.embedding import SigmaEmbedding

if TYPE_CHECKING:
    from fodmp_cli.nets import NetShapes


class _FiLMBlock(nn.Module):
    """Pre-norm residual block whose normalized input is scaled and shifted by the noise embedding."""

    def __init__(self, width: int, dropout: float) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.film = nn.Linear(width, 2 * width)
        self.ff = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Dropout(dropout), nn.Linear(width, width))
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)

    def forward(self, h: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(emb).chunk(2, dim=-1)
        return h + self.ff(self.norm(h) * (1 + scale) + shift)


class ResidualMLP(nn.Module):
    """``E(x[B,T,D], obs[B,To,O], state[B,2D], c_noise[B]) -> params[B,P]``."""

    def __init__(self, shapes: NetShapes, width: int, depth: int, sigma_embedding: int, dropout: float) -> None:
        super().__init__()
        self.shapes = shapes
        in_dim = shapes.pred_steps * shapes.dof + shapes.obs_steps * shapes.obs_dim + 2 * shapes.dof
        self.inp = nn.Linear(in_dim, width)
        self.sigma = SigmaEmbedding(sigma_embedding, width)
        self.blocks = nn.ModuleList(_FiLMBlock(width, dropout) for _ in range(depth))
        self.out_norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, shapes.num_params)
        nn.init.zeros_(self.head.bias)
        nn.init.normal_(self.head.weight, std=0.02)

    def forward(self, x: torch.Tensor, obs: torch.Tensor, state: torch.Tensor, c_noise: torch.Tensor) -> torch.Tensor:
        batch = x.shape[0]
        h = self.inp(torch.cat([x.reshape(batch, -1), obs.reshape(batch, -1), state], dim=-1))
        emb = self.sigma(c_noise)
        for block in self.blocks:
            h = block(h, emb)
        return self.head(self.out_norm(h))
