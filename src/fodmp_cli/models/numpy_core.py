"""The residual MLP's planning core in numpy: what a fused plan (``runtime/fused.py``) runs between its affine maps.

Why numpy and not torch: at batch 1 the core is a chain of some sixteen small calls (per block a LayerNorm, two
GEMVs, a GELU and an add), and in a closed loop each plan starts after a simulator step has pushed the caches
out. There a torch call costs several microseconds of dispatch before any arithmetic (in a probe, an add of 384
numbers: 6.4 us after an 8 MB buffer was written, 0.9 us warm; numpy's: 1.7 and 0.4 us), while the GEMVs
themselves run at least as fast in numpy's BLAS as in torch's. In MetaWorld's eval loop this took the 384-wide
peg and reach students' plans from 0.44-0.45 to 0.32-0.35 ms and MPD's from 4.2-4.6 to 3.7-3.8 ms
(``benchmarks/eval_latency.py``; docs/results.md, "Planning in numpy").

The arithmetic is torch's, in float32: LayerNorm over the last axis with the biased variance and ``eps`` inside
the root, the exact (erf) GELU, residual adds. Plans agree with torch's to float32 rounding
(``tests/test_runtime/fused.py``). The GEMVs run on numpy's BLAS threads: :func:`fodmp_cli.threads.set_threads` sets
them with torch's.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.special import erf

from fodmp_cli.models.nets.mlp import PlanningWeights

_SQRT_HALF = np.float32(np.sqrt(0.5))


def float32_copy(tensor: torch.Tensor, transpose: bool = False) -> np.ndarray:
    """``tensor`` as a C-contiguous float32 array of its own, transposed where asked. A copy always (``numpy()`` of
    a float32 tensor is a view of it): a plan keeps the numbers as they were when built, whatever later happens to
    the tensor."""
    array = tensor.detach().to(torch.float32).numpy()
    return np.array(array.T if transpose else array, dtype=np.float32, order="C", copy=True)


class SharedArrays:
    """float32 numpy copies of torch tensors, one per tensor: a teacher's noise levels share the network's Linear
    weights, and so share their copies (ten copies of a 6 MB network would each be streamed from memory)."""

    def __init__(self) -> None:
        self._arrays: dict[tuple[int, bool], tuple[torch.Tensor, np.ndarray]] = {}

    def __call__(self, tensor: torch.Tensor, transpose: bool = False) -> np.ndarray:
        """:func:`float32_copy` of ``tensor``, made once (``x @ w.T`` with ``w`` stored transposed is the fastest
        GEMV numpy's BLAS runs at batch 1)."""
        key = (id(tensor), transpose)
        if key not in self._arrays:
            # The tensor is kept with its copy so that its id cannot be reused by another tensor meanwhile.
            self._arrays[key] = (tensor, float32_copy(tensor, transpose))
        return self._arrays[key][1]


def _layer_norm(h: np.ndarray, weight: np.ndarray, bias: np.ndarray, eps: np.float32) -> np.ndarray:
    """torch's ``F.layer_norm`` over the last axis (biased variance). ``np.add.reduce`` rather than ``mean``:
    ``ndarray.mean`` is a Python function whose overhead is most of a 384-number mean."""
    inverse_width = np.float32(1.0 / h.shape[-1])
    centred = h - np.add.reduce(h, axis=-1, keepdims=True) * inverse_width
    variance = np.add.reduce(centred * centred, axis=-1, keepdims=True) * inverse_width
    centred *= 1.0 / np.sqrt(variance + eps)
    centred *= weight
    centred += bias
    return centred


class NumpyCore:
    """``PlanningWeights.core`` in numpy: ``h[B, W]`` float32 -> the core's output ``[B, W]``."""

    def __init__(self, weights: PlanningWeights, arrays: SharedArrays) -> None:
        self.blocks = [
            (arrays(ln_w), arrays(ln_b), arrays(w1, True), arrays(b1), arrays(w2, True), arrays(b2))
            for ln_w, ln_b, w1, b1, w2, b2 in weights.blocks
        ]
        self.out_norm = (arrays(weights.out_norm[0]), arrays(weights.out_norm[1]))
        self.eps = np.float32(weights.eps)

    def __call__(self, h: np.ndarray) -> np.ndarray:
        eps = self.eps
        for ln_w, ln_b, w1, b1, w2, b2 in self.blocks:
            a = _layer_norm(h, ln_w, ln_b, eps) @ w1
            a += b1
            gelu = erf(a * _SQRT_HALF)  # exact GELU, torch's default: a * (1 + erf(a / sqrt 2)) / 2
            gelu += 1.0
            gelu *= a
            gelu *= 0.5
            h = h + gelu @ w2  # a new array: the caller's h is never written
            h += b2
        return _layer_norm(h, *self.out_norm, eps)
