"""Noise-level embedding shared by the networks."""

from __future__ import annotations

import math

import torch
from torch import nn

from fodmp_cli.models.nets.init import constant_buffer


class SigmaEmbedding(nn.Module):
    """Sinusoidal features of the preconditioned noise level ``c_noise`` followed by a small MLP."""

    def __init__(self, features: int, width: int) -> None:
        super().__init__()
        if features % 2:
            raise ValueError(f"sigma embedding size must be even, got {features}")
        half = features // 2
        # Frequencies span 1 .. 1000 like transformer position encodings; c_noise = log(sigma)/4 is O(1).
        steps = torch.arange(half, dtype=torch.float32, device="cpu")  # no meta op: see nets/init.py
        freqs = torch.exp(-math.log(1000.0) * steps / max(half - 1, 1))
        self.register_buffer("freqs", constant_buffer(freqs * 1000.0), persistent=False)
        self.mlp = nn.Sequential(nn.Linear(features, width), nn.GELU(), nn.Linear(width, width))

    def forward(self, c_noise: torch.Tensor) -> torch.Tensor:
        angles = c_noise.reshape(-1, 1).to(self.freqs.dtype) * self.freqs
        return self.mlp(torch.cat([angles.sin(), angles.cos()], dim=-1).to(self.mlp[0].weight.dtype))
