"""Per-dimension min/max normalization to [-1, 1], whose statistics travel inside the model file.

Two recurring bugs in peer projects shape this module: infinite or NaN scales from constant dimensions
(handled: a dimension whose range is below ``eps`` is only centred, not scaled) and silently unmatched
keys between training and deployment (loading demands exactly the keys and shapes it was saved with).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

_EPS = 1e-6


class Normalizer:
    """Affine maps ``x_n = (x - offset) / scale`` per named field, fitted on data ``[N, ..., C]``."""

    def __init__(self, offsets: Mapping[str, torch.Tensor], scales: Mapping[str, torch.Tensor]) -> None:
        if set(offsets) != set(scales):
            raise ValueError(f"normalizer offsets {sorted(offsets)} and scales {sorted(scales)} differ")
        self.offsets = {k: v.detach().to(torch.float64) for k, v in offsets.items()}
        self.scales = {k: v.detach().to(torch.float64) for k, v in scales.items()}
        self._cache: dict[tuple[str, torch.device, torch.dtype], tuple[torch.Tensor, torch.Tensor]] = {}
        for key, scale in self.scales.items():
            if not torch.all(torch.isfinite(scale)) or torch.any(scale <= 0):
                raise ValueError(f"normalizer scale for {key!r} must be finite and positive")

    @classmethod
    def fit(cls, data: Mapping[str, np.ndarray]) -> Normalizer:
        offsets, scales = {}, {}
        for key, values in data.items():
            arr = np.asarray(values, dtype=np.float64)
            flat = arr.reshape(-1, arr.shape[-1])
            if not np.all(np.isfinite(flat)):
                raise ValueError(f"cannot fit normalizer: {key!r} contains NaN or Inf")
            lo, hi = flat.min(axis=0), flat.max(axis=0)
            half = (hi - lo) / 2.0
            offsets[key] = torch.from_numpy((hi + lo) / 2.0)
            # A constant dimension keeps unit scale: centring it maps it to exactly 0 without dividing by ~0.
            scales[key] = torch.from_numpy(np.where(half < _EPS, 1.0, half))
        return cls(offsets, scales)

    @property
    def keys(self) -> list[str]:
        return sorted(self.offsets)

    def _get(self, key: str, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if key not in self.offsets:
            raise KeyError(f"normalizer has no field {key!r}; it knows {self.keys}")
        if like.shape[-1] != self.offsets[key].shape[-1]:
            raise ValueError(
                f"{key!r} has {like.shape[-1]} columns, the normalizer expects {self.offsets[key].shape[-1]}"
            )
        # Converted copies are cached: planning calls this on every request, on the hot path.
        cache_key = (key, like.device, like.dtype)
        cached = self._cache.get(cache_key)
        if cached is None:
            cached = self._cache[cache_key] = (
                self.offsets[key].to(like.device, like.dtype),
                self.scales[key].to(like.device, like.dtype),
            )
        return cached

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        offset, scale = self._get(key, x)
        return (x - offset) / scale

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        offset, scale = self._get(key, x)
        return x * scale + offset

    def scale_rate(self, key: str, rate: torch.Tensor) -> torch.Tensor:
        """Normalize a time derivative of field ``key`` (scale only, no offset)."""
        _, scale = self._get(key, rate)
        return rate / scale

    def unscale_rate(self, key: str, rate: torch.Tensor) -> torch.Tensor:
        _, scale = self._get(key, rate)
        return rate * scale

    def state_tensors(self, prefix: str = "normalizer.") -> dict[str, torch.Tensor]:
        out = {}
        for key in self.keys:
            out[f"{prefix}{key}.offset"] = self.offsets[key].contiguous()
            out[f"{prefix}{key}.scale"] = self.scales[key].contiguous()
        return out

    @classmethod
    def from_state_tensors(
        cls, tensors: Mapping[str, torch.Tensor], expected_keys: list[str], prefix: str = "normalizer."
    ) -> Normalizer:
        """Rebuild from saved tensors; a missing or unexpected field is a hard error, never a silent skip."""
        found = sorted({name[len(prefix) :].rsplit(".", 1)[0] for name in tensors if name.startswith(prefix)})
        if found != sorted(expected_keys):
            raise ValueError(f"normalizer fields in file {found} do not match the model's {sorted(expected_keys)}")
        offsets = {k: tensors[f"{prefix}{k}.offset"] for k in found}
        scales = {k: tensors[f"{prefix}{k}.scale"] for k in found}
        return cls(offsets, scales)
