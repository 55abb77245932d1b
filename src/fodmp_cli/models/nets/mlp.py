"""Residual MLP parameter network: the CPU default.

At batch 1 a forward is a chain of small kernels, so planning latency is as much the number of kernel
launches as the flops: while planning (inference mode) the noise-conditioning half of the network is
evaluated once per noise level and folded into the LayerNorm affine of each block (see
:meth:`ResidualMLP.noise_conditioning`), which leaves one LayerNorm, two Linears, a GELU and an add per block,
called as functions on cached tensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import nn

from fodmp_cli.models.nets.embedding import SigmaEmbedding
from fodmp_cli.models.nets.init import normal_

if TYPE_CHECKING:
    from fodmp_cli.models.nets import NetShapes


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


@dataclass
class PlanningWeights:
    """A planning forward's weights at one set of noise levels: the FiLM folded into each block's LayerNorm affine,
    ``(ln_weight, ln_bias, ff1_weight, ff1_bias, ff2_weight, ff2_bias)`` per block; the affine is ``[W]`` (one
    level for the whole batch, one fused LayerNorm kernel) or ``[B, W]``."""

    inp: tuple[torch.Tensor, torch.Tensor]
    blocks: list[tuple[torch.Tensor, ...]]
    out_norm: tuple[torch.Tensor, torch.Tensor]
    head: tuple[torch.Tensor, torch.Tensor]
    width: tuple[int, ...]
    eps: float

    def forward(self, flat: torch.Tensor) -> torch.Tensor:
        """The network on its flattened input, in functional calls: at batch 1 each module call's Python overhead
        is a sizeable part of a 512-wide layer's time. No dropout (inference only)."""
        return F.linear(self.core(F.linear(flat, *self.inp)), *self.head)

    def core(self, h: torch.Tensor) -> torch.Tensor:
        """Between the input Linear and the head: the residual blocks and the output LayerNorm (the network's
        nonlinear part; ``runtime/fused.py`` folds everything around it into affine maps)."""
        width, eps = self.width, self.eps
        for ln_weight, ln_bias, w1, b1, w2, b2 in self.blocks:
            if ln_weight.ndim == 1:
                normed = F.layer_norm(h, width, ln_weight, ln_bias, eps)
            else:
                normed = torch.addcmul(ln_bias, F.layer_norm(h, width, eps=eps), ln_weight)
            h = h + F.linear(F.gelu(F.linear(normed, w1, b1)), w2, b2)
        return F.layer_norm(h, width, *self.out_norm, eps)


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
        normal_(self.head.weight, std=0.02)
        self._film_cache: dict[tuple, PlanningWeights] = {}

    def _planning_modules(self) -> list[nn.Module]:
        """Every module whose weights planning reads, looked up afresh through ``_modules`` (plain dict lookups: a
        replaced submodule is seen too, without ``nn.Module.__getattr__``'s cost on every plan)."""
        sigma = self.sigma._modules["mlp"]._modules
        found = [self._modules["inp"], sigma["0"], sigma["2"]]
        for block in self.blocks._modules.values():
            parts, ff = block._modules, block._modules["ff"]._modules
            found += [parts["norm"], parts["film"], ff["0"], ff["3"]]
        return [*found, self._modules["out_norm"], self._modules["head"]]

    def _conditioning_key(self, modules: list[nn.Module]) -> tuple:
        """Identity, storage and version of every weight planning reads: a replaced Parameter
        (``load_state_dict(assign=True)``, attribute assignment) or an in-place update (optimizer, EMA,
        ``load_state_dict``) changes the key. Weights made under inference mode carry no version counter; loading
        into them clears the cache instead (``_load_from_state_dict``)."""
        params = [p for module in modules for p in module._parameters.values()]
        try:
            version = sum(p._version for p in params)  # versions only grow: any in-place update raises the sum
        except RuntimeError:  # inference tensors have no version counter: the others' versions still count
            version = tuple(-1 if p.is_inference() else p._version for p in params)
        return tuple(map(id, params)), tuple(map(torch.Tensor.data_ptr, params)), version

    def _load_from_state_dict(self, *args: object, **kwargs: object) -> None:
        self._film_cache.clear()
        super()._load_from_state_dict(*args, **kwargs)  # type: ignore[arg-type]

    def noise_conditioning(self, c_noise: torch.Tensor) -> PlanningWeights:
        """The network's weights for planning at noise levels ``c_noise[B]``, cached while planning.

        The FiLM layers are half the network's weights but a function of the noise level alone, so planning
        evaluates them once per level (a one-step student always plans at sigma_max, a teacher at its few) and
        folds them into each block's LayerNorm affine. The entry also holds the other weights as plain tensors, so
        a planning forward is functional calls only. Only under inference mode, never in training or EMA/target
        evaluation under no_grad; a weight change is a cache miss (see :meth:`_conditioning_key`).
        """
        modules = self._planning_modules()
        key = (
            self._conditioning_key(modules),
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
            blocks = []
            for block in self.blocks:
                weight, bias = block.folded_affine(block.film(emb[:1] if uniform else emb))
                first, last = block.ff[0], block.ff[3]
                folded = (weight[0], bias[0]) if uniform else (weight, bias)
                blocks.append((*folded, first.weight, first.bias, last.weight, last.bias))
            cached = PlanningWeights(
                inp=(self.inp.weight, self.inp.bias),
                blocks=blocks,
                out_norm=(self.out_norm.weight, self.out_norm.bias),
                head=(self.head.weight, self.head.bias),
                width=self.out_norm.normalized_shape,
                eps=self.out_norm.eps,  # every LayerNorm here is nn.LayerNorm(width) with the default eps
            )
            self._film_cache[key] = cached
        return cached

    def train(self, mode: bool = True) -> ResidualMLP:
        self._film_cache.clear()  # weights are about to change
        return super().train(mode)

    def forward(self, x: torch.Tensor, obs: torch.Tensor, state: torch.Tensor, c_noise: torch.Tensor) -> torch.Tensor:
        batch = x.shape[0]
        flat = torch.cat([x.reshape(batch, -1), obs.reshape(batch, -1), state], dim=-1)
        if self.training or not torch.is_inference_mode_enabled():
            h = self.inp(flat)
            emb = self.sigma(c_noise)
            for block in self.blocks:
                h = block(h, block.film(emb))
            return self.head(self.out_norm(h))
        return self.noise_conditioning(c_noise).forward(flat)
