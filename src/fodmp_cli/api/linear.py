"""The decoder SDK's linear-basis machinery: a decoder that is linear in its parameters and its boundary conditions.

Per degree of freedom such a decoder computes, at every decode time ``t``,

    pos(t) = pos_w(t) @ w + pos_y0(t) * y0 + pos_dy0(t) * dy0
    vel(t) = vel_w(t) @ w + vel_y0(t) * y0 + vel_dy0(t) * dy0          (per second)

so everything that depends on neither ``w`` nor the boundary conditions is computed once, in float64,
when the decoder is built. ``decode`` is then one concatenation and two matrix products: the per-DoF
maps are expanded into block matrices over all DoFs. That wastes ``dof``-fold flops on zeros but needs
no transposes; measured here (7 DoF, float32, one thread) it took ~7-12 us at batch 1 where a batched
per-DoF product took ~15-20 us, and at batch 256 it was as fast at 16 steps and ~1.5x slower at 100
steps (~460 vs ~300 us). Batch-1 latency is what a robot waits for, so the block form it is.

ProDMP and B-spline decoders build on :class:`LinearBasisDecoder`; a new linear decoder implements
:meth:`LinearBasisDecoder.basis_at` and its config, and gets decode, decode_at and fit from here.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import torch

from fodmp_cli.api.config import PluginConfig
from fodmp_cli.api.decoders import Decoder, TimeGrid


@dataclass(frozen=True)
class LinearTrajectoryBasis:
    """Per-DoF coefficients at ``T`` times: ``pos_w``/``vel_w`` are ``[T, K]``, the others ``[T]``."""

    pos_w: torch.Tensor
    pos_y0: torch.Tensor
    pos_dy0: torch.Tensor
    vel_w: torch.Tensor
    vel_y0: torch.Tensor
    vel_dy0: torch.Tensor

    def to(self, like: torch.Tensor) -> LinearTrajectoryBasis:
        """The same coefficients in the dtype and on the device of ``like``."""
        return LinearTrajectoryBasis(*(getattr(self, f).to(like) for f in self.__dataclass_fields__))

    def apply(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``params[B, D*K]`` (DoF-major), ``y0, dy0 [B, D]`` -> ``pos, vel [B, T, D]``."""
        weights = params.reshape(params.shape[0], y0.shape[1], -1)
        y0, dy0 = y0[:, None, :], dy0[:, None, :]
        pos = torch.einsum("tk,bdk->btd", self.pos_w, weights)
        pos = pos + self.pos_y0[None, :, None] * y0 + self.pos_dy0[None, :, None] * dy0
        vel = torch.einsum("tk,bdk->btd", self.vel_w, weights)
        vel = vel + self.vel_y0[None, :, None] * y0 + self.vel_dy0[None, :, None] * dy0
        return pos, vel


def dof_block_map(w: torch.Tensor, y0_coef: torch.Tensor, dy0_coef: torch.Tensor, dof: int) -> torch.Tensor:
    """The matrix ``M [D*K + 2D, T*D]`` with ``[params, y0, dy0] @ M`` = the flat time-major trajectory."""
    steps, k = w.shape
    eye = torch.eye(dof, dtype=w.dtype)
    weight_rows = torch.einsum("tk,de->dkte", w, eye).reshape(dof * k, steps * dof)
    y0_rows = torch.einsum("t,de->dte", y0_coef, eye).reshape(dof, steps * dof)
    dy0_rows = torch.einsum("t,de->dte", dy0_coef, eye).reshape(dof, steps * dof)
    return torch.cat([weight_rows, y0_rows, dy0_rows], dim=0)


def as_decode_times(times: torch.Tensor | Sequence[float]) -> torch.Tensor:
    """Validate times in seconds since t0 = 0 and return them as a float64 CPU vector."""
    if isinstance(times, torch.Tensor):
        times = times.detach().to(device="cpu", dtype=torch.float64).reshape(-1)
    else:  # not through torch's default dtype: a list of floats keeps its float64 values
        times = torch.tensor(times, dtype=torch.float64).reshape(-1)
    if times.numel() == 0:
        raise ValueError("times must contain at least one time")
    if not torch.isfinite(times).all() or (times < 0).any():
        raise ValueError(f"times must be finite and >= 0 (seconds since the plan start), got {times.tolist()}")
    return times


def cast_basis(master: torch.Tensor, dtype: torch.dtype, device: torch.device | str = "cpu") -> torch.Tensor:
    """``master`` in ``dtype`` on ``device``, with values that would be subnormal there set to zero.

    Far from their centres the bases hold values like 1e-40 that are subnormal in float32, and x86 CPUs
    multiply subnormals up to a hundred times slower: a few of them made a whole decode 50x slower.
    Zeroing them changes a decoded value by at most ``finfo(dtype).tiny`` per parameter.
    """
    value = master.to(dtype=dtype)
    value = torch.where(value.abs() < torch.finfo(dtype).tiny, torch.zeros_like(value), value)
    return value.to(device=device)


class LinearBasisDecoder(Decoder):
    """A decoder given by a :class:`LinearTrajectoryBasis`; subclasses implement :meth:`basis_at`.

    The bases are kept as float64 masters on the CPU and as buffers (non-persistent: they follow from
    the config, so checkpoints of a network holding the decoder do not carry them). The buffers start in
    torch's default dtype; ``.to(dtype, device)`` re-derives them from the float64 masters, so
    ``decoder.double()`` is accurate to float64 even when the decoder was built under float32.
    Inputs of another dtype or device than the buffers are decoded in the inputs' dtype and device.
    """

    _BUFFER_NAMES = ("pos_map", "vel_map", "fit_pinv", "fit_y0", "fit_dy0")
    pos_map: torch.Tensor
    vel_map: torch.Tensor
    fit_pinv: torch.Tensor
    fit_y0: torch.Tensor
    fit_dy0: torch.Tensor

    def __init__(self, config: PluginConfig, grid: TimeGrid, dof: int) -> None:
        super().__init__(config, grid, dof)
        basis = self.basis_at(grid.times(torch.float64))
        # Minimum-norm least squares: with fewer decode times than parameters the pseudo-inverse still
        # returns parameters that reproduce any decodable trajectory exactly.
        masters = {
            "pos_map": dof_block_map(basis.pos_w, basis.pos_y0, basis.pos_dy0, dof),
            "vel_map": dof_block_map(basis.vel_w, basis.vel_y0, basis.vel_dy0, dof),
            "fit_pinv": torch.linalg.pinv(basis.pos_w),
            "fit_y0": basis.pos_y0,
            "fit_dy0": basis.pos_dy0,
        }
        self._float64_masters = masters
        self._converted: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}
        for name, value in masters.items():
            self.register_buffer(name, cast_basis(value, torch.get_default_dtype()), persistent=False)

    @abstractmethod
    def basis_at(self, times: torch.Tensor) -> LinearTrajectoryBasis:
        """Float64 coefficients at ``times`` (float64 seconds since t0 = 0, shape ``[T]``)."""

    def _apply(self, fn: Callable[[torch.Tensor], torch.Tensor], recurse: bool = True) -> LinearBasisDecoder:
        super()._apply(fn, recurse)
        for name, master in self._float64_masters.items():
            moved = getattr(self, name)
            setattr(self, name, cast_basis(master, moved.dtype, moved.device))
        self._converted.clear()
        return self

    def _buffers_like(self, ref: torch.Tensor) -> Mapping[str, torch.Tensor]:
        buffers = self._buffers  # the module's own dict, read-only here: no nn.Module.__getattr__ on every plan
        if ref.dtype == buffers["pos_map"].dtype and ref.device == buffers["pos_map"].device:
            return buffers  # type: ignore[return-value]  # it holds every one of _BUFFER_NAMES
        key = (ref.dtype, ref.device)
        if key not in self._converted:
            self._converted[key] = {n: cast_basis(m, ref.dtype, ref.device) for n, m in self._float64_masters.items()}
        return self._converted[key]

    @staticmethod
    def _require_floating(label: str, tensor: torch.Tensor) -> None:
        if not tensor.is_floating_point():
            raise ValueError(f"{label} must be a floating-point tensor, got {tensor.dtype}")

    def decode(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self.check_inputs(params, y0, dy0)
        self._require_floating("params", params)
        buffers = self._buffers_like(params)
        flat = torch.cat([params, y0.to(params), dy0.to(params)], dim=1)
        shape = (params.shape[0], self.grid.steps, self.dof)
        return (flat @ buffers["pos_map"]).view(shape), (flat @ buffers["vel_map"]).view(shape)

    def decode_at(
        self,
        params: torch.Tensor,
        y0: torch.Tensor,
        dy0: torch.Tensor,
        times: torch.Tensor | Sequence[float],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Decode at arbitrary ``times`` (seconds since t0 = 0, ``[T']``) -> ``pos, vel [B, T', D]``.

        The bases are computed for these times on each call (float64, then cast to ``params``' dtype):
        meant for a robot evaluating a plan at its own rate, not for the training loop.
        """
        self.check_inputs(params, y0, dy0)
        self._require_floating("params", params)
        basis = self.basis_at(as_decode_times(times)).to(params)
        return basis.apply(params, y0.to(params), dy0.to(params))

    def fit(self, pos: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> torch.Tensor:
        if pos.ndim != 3 or list(pos.shape[1:]) != [self.grid.steps, self.dof]:
            raise ValueError(f"pos must be [B, {self.grid.steps}, {self.dof}], got {list(pos.shape)}")
        self._require_floating("pos", pos)
        expected = [pos.shape[0], self.dof]
        for label, tensor in (("y0", y0), ("dy0", dy0)):
            if list(tensor.shape) != expected:
                raise ValueError(f"{label} must be {expected}, got {list(tensor.shape)}")
        buffers = self._buffers_like(pos)
        y0, dy0 = y0.to(pos)[:, None, :], dy0.to(pos)[:, None, :]
        residual = pos - buffers["fit_y0"][None, :, None] * y0 - buffers["fit_dy0"][None, :, None] * dy0
        weights = torch.einsum("kt,btd->bdk", buffers["fit_pinv"], residual)
        return weights.reshape(pos.shape[0], -1)
