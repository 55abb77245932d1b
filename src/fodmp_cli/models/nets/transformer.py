"""The MPD-style transformer: condition tokens (observations, noise level, initial state) and a causal
decoder over trajectory tokens, whose last token feeds the parameter head."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from fodmp_cli.models.nets.embedding import SigmaEmbedding
from fodmp_cli.models.nets.init import constant_buffer, normal_

if TYPE_CHECKING:
    from fodmp_cli.models.nets import NetShapes


class TrajectoryTransformer(nn.Module):
    def __init__(
        self, shapes: NetShapes, width: int, depth: int, heads: int, ff_mult: int, sigma_embedding: int, dropout: float
    ) -> None:
        super().__init__()
        if width % heads:
            raise ValueError(f"transformer width {width} must be divisible by heads {heads}")
        self.shapes = shapes
        self.obs_in = nn.Linear(shapes.obs_dim, width)
        self.state_in = nn.Linear(2 * shapes.dof, width)
        self.traj_in = nn.Linear(shapes.dof, width)
        self.sigma = SigmaEmbedding(sigma_embedding, width)
        n_cond = shapes.obs_steps + 2
        self.cond_pos = nn.Parameter(torch.zeros(1, n_cond, width))
        self.traj_pos = nn.Parameter(torch.zeros(1, shapes.pred_steps, width))
        layer = nn.TransformerDecoderLayer(
            d_model=width,
            nhead=heads,
            dim_feedforward=ff_mult * width,
            dropout=dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.decoder = nn.TransformerDecoder(layer, num_layers=depth)
        self.out_norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, shapes.num_params, bias=False)
        mask = torch.triu(torch.full((shapes.pred_steps, shapes.pred_steps), float("-inf"), device="cpu"), diagonal=1)
        self.register_buffer("causal_mask", constant_buffer(mask), persistent=False)
        self.apply(self._init)

    @staticmethod
    def _init(module: nn.Module) -> None:
        # MPD initialises linear layers with std 0.02 (GPT-style).
        if isinstance(module, nn.Linear):
            normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor, obs: torch.Tensor, state: torch.Tensor, c_noise: torch.Tensor) -> torch.Tensor:
        cond = (
            torch.cat([self.obs_in(obs), self.sigma(c_noise).unsqueeze(1), self.state_in(state).unsqueeze(1)], dim=1)
            + self.cond_pos
        )
        tokens = self.traj_in(x) + self.traj_pos
        h = self.decoder(tokens, cond, tgt_mask=self.causal_mask)
        return self.head(self.out_norm(h[:, -1]))
