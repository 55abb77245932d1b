"""The decoder contract: :class:`Decoder`, the base class of every ``fodmp.decoders`` plugin, and the
:class:`TimeGrid` it decodes on. A decoder is a ``torch.nn.Module``, so this module imports torch.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import torch

from fodmp_cli.api.config import PluginConfig

__all__ = ["Decoder", "TimeGrid"]


@dataclass(frozen=True)
class TimeGrid:
    """The times at which a plan is decoded, relative to the moment it starts (t0 = 0).

    A plan predicts ``steps`` control steps of length ``dt`` seconds: its times are
    ``dt, 2 dt, ..., steps * dt`` (the state at t0 = 0 is the given boundary condition ``y0, dy0``).
    """

    dt: float
    steps: int

    def __post_init__(self) -> None:
        if self.dt <= 0 or self.steps < 1:
            raise ValueError(f"TimeGrid needs dt > 0 and steps >= 1, got dt={self.dt}, steps={self.steps}")

    @property
    def duration(self) -> float:
        return self.dt * self.steps

    def times(self, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> torch.Tensor:
        return self.dt * torch.arange(1, self.steps + 1, dtype=dtype, device=device)


class Decoder(ABC, torch.nn.Module):
    """A trajectory decoder: ``params[B, P] (+ y0, dy0) -> pos[B, T, D], vel[B, T, D]``.

    Subclasses precompute their bases once in ``__init__`` as registered buffers (so ``.to(device,
    dtype)`` moves them), and implement :meth:`decode` batched and differentiable, and :meth:`fit` as the
    least-squares inverse of :meth:`decode` for the given boundary conditions.
    """

    #: pydantic model of the decoder's own recipe fields (the ``decoder:`` section minus ``name``)
    Config: ClassVar[type[PluginConfig]] = PluginConfig
    #: whether decode() honours y0/dy0 exactly (pos(t0)=y0, vel(t0)=dy0). The chunk decoder does not.
    has_boundary_conditions: ClassVar[bool] = True

    def __init__(self, config: PluginConfig, grid: TimeGrid, dof: int) -> None:
        super().__init__()
        if dof < 1:
            raise ValueError(f"a decoder needs dof >= 1, got {dof}")
        self.config = config
        self.grid = grid
        self.dof = dof

    @classmethod
    @abstractmethod
    def params_per_dof(cls, config: PluginConfig, grid: TimeGrid) -> int:
        """Number of parameters for one degree of freedom."""

    @property
    def num_params(self) -> int:
        """Length P of the flat parameter vector for this decoder's dof."""
        return self.dof * self.params_per_dof(self.config, self.grid)

    @abstractmethod
    def decode(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Decode ``params[B, P]`` with initial state ``y0[B, D]``, ``dy0[B, D]`` (velocity per second).

        Returns positions and velocities ``[B, T, D]`` at ``grid.times()``.
        """

    @abstractmethod
    def fit(self, pos: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> torch.Tensor:
        """Least-squares parameters ``[B, P]`` whose decoded positions best match ``pos[B, T, D]``."""

    def check_inputs(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> None:
        """Raise a ValueError naming the wrong shape; decoders call this at the top of decode()."""
        if params.ndim != 2 or params.shape[1] != self.num_params:
            raise ValueError(f"params must be [B, {self.num_params}], got {list(params.shape)}")
        expected = [params.shape[0], self.dof]
        for label, tensor in (("y0", y0), ("dy0", dy0)):
            if list(tensor.shape) != expected:
                raise ValueError(f"{label} must be {expected}, got {list(tensor.shape)}")
