"""The chunk decoder: parameters are the time-major action sequence; velocities are finite differences."""

from __future__ import annotations

import torch

from fodmp_chunk import ChunkConfig, ChunkDecoder
from fodmp_cli.api import TimeGrid


def test_params_are_the_time_major_sequence_and_velocity_differences_start_at_y0() -> None:
    grid = TimeGrid(dt=0.5, steps=3)
    decoder = ChunkDecoder(ChunkConfig(), grid, dof=2)
    assert decoder.num_params == 6 and not decoder.has_boundary_conditions
    params = torch.tensor([[1.0, 10.0, 2.0, 20.0, 4.0, 40.0]])  # t1 (x, y), t2 (x, y), t3 (x, y)
    y0, dy0 = torch.tensor([[0.0, 5.0]]), torch.tensor([[7.0, 7.0]])
    pos, vel = decoder.decode(params, y0, dy0)
    assert pos.tolist() == [[[1.0, 10.0], [2.0, 20.0], [4.0, 40.0]]]
    assert vel.tolist() == [[[2.0, 10.0], [2.0, 20.0], [4.0, 40.0]]]  # (pos_k - pos_{k-1}) / dt; dy0 unused
    assert torch.equal(decoder.fit(pos, y0, dy0), params)
