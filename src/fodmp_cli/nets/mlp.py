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

    def forward(self, h: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """``film`` is ``self.film(emb)``, computed by the caller so it can be reused across calls."""
        scale, shift = film.chunk(2, dim=-1)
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
        self._film_cache: dict[tuple, list[torch.Tensor]] = {}
        self._conditioning_params = [*self.sigma.parameters(), *(p for b in self.blocks for p in b.film.parameters())]

    def noise_conditioning(self, c_noise: torch.Tensor) -> list[torch.Tensor]:
        """Per-block FiLM inputs for noise levels ``c_noise[B]``: half the network's weights, but a function
        of the noise level alone, so inference caches them (a one-step student always plans at sigma_max)."""
        # Only under inference mode (planning), never during training or EMA/target evaluation under no_grad;
        # parameter versions in the key make any in-place weight change (load_state_dict, EMA) a cache miss.
        if self.training or not torch.is_inference_mode_enabled():
            emb = self.sigma(c_noise)
            return [block.film(emb) for block in self.blocks]
        versions = tuple(p._version for p in self._conditioning_params)
        key = (versions, c_noise.shape[0], c_noise.dtype, c_noise.device, c_noise.cpu().numpy().tobytes())
        cached = self._film_cache.get(key)
        if cached is None:
            if len(self._film_cache) >= 64:  # noise levels of a sampler are few; never grow without bound
                self._film_cache.clear()
            emb = self.sigma(c_noise)
            cached = self._film_cache[key] = [block.film(emb) for block in self.blocks]
        return cached

    def train(self, mode: bool = True) -> ResidualMLP:
        self._film_cache.clear()  # weights are about to change
        return super().train(mode)

    def forward(self, x: torch.Tensor, obs: torch.Tensor, state: torch.Tensor, c_noise: torch.Tensor) -> torch.Tensor:
        batch = x.shape[0]
        h = self.inp(torch.cat([x.reshape(batch, -1), obs.reshape(batch, -1), state], dim=-1))
        for block, film in zip(self.blocks, self.noise_conditioning(c_noise), strict=True):
            h = block(h, film)
        return self.head(self.out_norm(h))
