"""Residual MLP parameter network: the CPU default.

At batch 1 a forward is a chain of small kernels, so planning latency is as much the number of kernel
launches as the flops: while planning (inference mode) the noise-conditioning half of the network is
evaluated once per noise level and folded into the LayerNorm affine of each block (see
:meth:`ResidualMLP.noise_conditioning`), which leaves one LayerNorm, two Linears, a GELU and an add per block.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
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

    def folded_affine(self, film: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(weight, bias)`` with ``LN(h) * (1 + scale) + shift == layer_norm(h) * weight + bias``."""
        scale, shift = film.chunk(2, dim=-1)
        return self.norm.weight * (1 + scale), self.norm.bias * (1 + scale) + shift

    def forward_folded(self, h: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """Inference-time :meth:`forward` with the FiLM folded into the LayerNorm: ``weight/bias`` are ``[W]``
        (one noise level for the whole batch, one fused kernel) or ``[B, W]``. Functional calls, no dropout:
        at batch 1 each module call's Python overhead is a sizeable part of a 512-wide layer's time."""
        if weight.ndim == 1:
            normed = F.layer_norm(h, self.norm.normalized_shape, weight, bias, self.norm.eps)
        else:
            normed = torch.addcmul(bias, F.layer_norm(h, self.norm.normalized_shape, eps=self.norm.eps), weight)
        first, last = self.ff[0], self.ff[3]
        return h + F.linear(F.gelu(F.linear(normed, first.weight, first.bias)), last.weight, last.bias)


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
        self._film_cache: dict[tuple, list[tuple[torch.Tensor, torch.Tensor]]] = {}

    def _conditioning_key(self) -> tuple:
        """Identity, storage and version of every weight the folded conditioning depends on, looked up afresh:
        a replaced Parameter (``load_state_dict(assign=True)``, attribute assignment) or an in-place update
        (optimizer, EMA, ``load_state_dict``) changes the key. Weights made under inference mode carry no
        version counter; loading into them clears the cache instead (``_load_from_state_dict``)."""
        params = [*self.sigma.parameters()]
        for block in self.blocks:
            params += [block.film.weight, block.film.bias, block.norm.weight, block.norm.bias]
        return tuple((id(p), p.data_ptr(), -1 if p.is_inference() else p._version) for p in params)

    def _load_from_state_dict(self, *args: object, **kwargs: object) -> None:
        self._film_cache.clear()
        super()._load_from_state_dict(*args, **kwargs)  # type: ignore[arg-type]

    def noise_conditioning(self, c_noise: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per-block folded LayerNorm ``(weight, bias)`` for noise levels ``c_noise[B]``, cached while planning.

        The FiLM layers are half the network's weights but a function of the noise level alone, so planning
        evaluates them once per level (a one-step student always plans at sigma_max, a teacher at its few).
        Only under inference mode, never in training or EMA/target evaluation under no_grad; a weight change is a
        cache miss (see :meth:`_conditioning_key`).
        """
        key = (
            self._conditioning_key(),
            c_noise.shape[0],
            c_noise.dtype,
            c_noise.device,
            c_noise.cpu().numpy().tobytes(),
        )
        cached = self._film_cache.get(key)
        if cached is None:
            if len(self._film_cache) >= 64:  # noise levels of a sampler are few; never grow without bound
                self._film_cache.clear()
            emb = self.sigma(c_noise)
            uniform = bool((c_noise == c_noise.reshape(-1)[:1]).all())  # one level for the whole batch
            cached = []
            for block in self.blocks:
                weight, bias = block.folded_affine(block.film(emb[:1] if uniform else emb))
                cached.append((weight[0], bias[0]) if uniform else (weight, bias))
            self._film_cache[key] = cached
        return cached

    def train(self, mode: bool = True) -> ResidualMLP:
        self._film_cache.clear()  # weights are about to change
        return super().train(mode)

    def forward(self, x: torch.Tensor, obs: torch.Tensor, state: torch.Tensor, c_noise: torch.Tensor) -> torch.Tensor:
        batch = x.shape[0]
        h = self.inp(torch.cat([x.reshape(batch, -1), obs.reshape(batch, -1), state], dim=-1))
        if self.training or not torch.is_inference_mode_enabled():
            emb = self.sigma(c_noise)
            for block in self.blocks:
                h = block(h, block.film(emb))
            return self.head(self.out_norm(h))
        for block, (weight, bias) in zip(self.blocks, self.noise_conditioning(c_noise), strict=True):
            h = block.forward_folded(h, weight, bias)
        norm = self.out_norm
        h = F.layer_norm(h, norm.normalized_shape, norm.weight, norm.bias, norm.eps)
        return F.linear(h, self.head.weight, self.head.bias)
