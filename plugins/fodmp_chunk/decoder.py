"""``ChunkDecoder``: params are the action sequence; see the package docstring."""

from __future__ import annotations

import torch

from fodmp_cli.api import Decoder, PluginConfig, TimeGrid

from .config import ChunkConfig


class ChunkDecoder(Decoder):
    Config = ChunkConfig
    has_boundary_conditions = False

    @classmethod
    def params_per_dof(cls, config: PluginConfig, grid: TimeGrid) -> int:
        return grid.steps

    def decode(self, params: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self.check_inputs(params, y0, dy0)
        pos = params.reshape(params.shape[0], self.grid.steps, self.dof)
        previous = torch.cat([y0.unsqueeze(1).to(pos.dtype), pos[:, :-1]], dim=1)
        vel = (pos - previous) / self.grid.dt
        return pos, vel

    def fit(self, pos: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor) -> torch.Tensor:
        expected = [pos.shape[0], self.grid.steps, self.dof]
        if list(pos.shape) != expected:
            raise ValueError(f"pos must be {expected}, got {list(pos.shape)}")
        return pos.reshape(pos.shape[0], -1).clone()
