"""The decoder contract beyond what ``fodmp_cli.api.check_decoder`` checks (tests/test_contracts.py runs it over
every registered decoder): exact gradients, and the linear-basis machinery of the plugin SDK.

The decoders come from the registry, so a newly registered decoder is tested here without editing this file.
"""

from __future__ import annotations

import pytest
import torch

from fodmp_cli import registry
from fodmp_cli.api import Decoder, LinearBasisDecoder, TimeGrid

F64 = torch.float64
DECODERS = registry.names("decoder")
LINEAR = [name for name in DECODERS if issubclass(registry.load_decoder(name), LinearBasisDecoder)]
GRID = TimeGrid(dt=0.1, steps=16)


def build(name: str, grid: TimeGrid = GRID, dof: int = 3, **fields) -> Decoder:
    cls = registry.load_decoder(name)
    return cls(cls.Config(**fields), grid, dof)


def inputs(decoder: Decoder, batch: int = 4, dtype: torch.dtype = F64, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    params = torch.randn(batch, decoder.num_params, generator=gen, dtype=F64)
    y0 = torch.randn(batch, decoder.dof, generator=gen, dtype=F64)
    dy0 = torch.randn(batch, decoder.dof, generator=gen, dtype=F64)
    return params.to(dtype), y0.to(dtype), dy0.to(dtype)


def test_the_linear_decoders_are_found() -> None:
    assert {"prodmp", "bspline"} <= set(LINEAR) and "chunk" in DECODERS


@pytest.mark.parametrize("name", DECODERS)
def test_gradients_are_exact(name: str) -> None:
    decoder = build(name, grid=TimeGrid(dt=0.1, steps=5), dof=2).double()
    params, y0, dy0 = (t.requires_grad_(True) for t in inputs(decoder, batch=2))
    assert torch.autograd.gradcheck(decoder.decode, (params, y0, dy0))
    pos = decoder.decode(params, y0, dy0)[0].detach()
    assert torch.autograd.gradcheck(decoder.fit, (pos.requires_grad_(True), y0, dy0))


@pytest.mark.parametrize("name", LINEAR)
def test_to_float64_rederives_the_bases_at_full_precision(name: str) -> None:
    decoder = build(name)  # built under torch's default float32
    assert decoder.pos_map.dtype == torch.get_default_dtype()
    decoder = decoder.double()
    masters = decoder._float64_masters
    for buffer_name in decoder._BUFFER_NAMES:
        assert torch.equal(getattr(decoder, buffer_name), masters[buffer_name])
    # the bases follow from the config: a network holding the decoder does not checkpoint them
    assert decoder.state_dict() == {}


@pytest.mark.parametrize("name", LINEAR)
def test_inputs_of_another_dtype_are_decoded_in_their_dtype(name: str) -> None:
    params, y0, dy0 = inputs(build(name))
    pos, vel = build(name).float().decode(params, y0, dy0)
    want_pos, want_vel = build(name).double().decode(params, y0, dy0)
    assert pos.dtype == F64
    torch.testing.assert_close(pos, want_pos, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(vel, want_vel, atol=1e-12, rtol=1e-12)


@pytest.mark.parametrize("name", LINEAR)
@pytest.mark.parametrize("grid", [GRID, TimeGrid(dt=0.05, steps=6)], ids=["overdetermined", "few-times"])
def test_fit_returns_the_parameters_where_they_are_unique(name: str, grid: TimeGrid) -> None:
    decoder = build(name, grid=grid).double()
    params, y0, dy0 = inputs(decoder)
    pos, vel = decoder.decode(params, y0, dy0)
    fitted = decoder.fit(pos, y0, dy0)
    refit_pos, refit_vel = decoder.decode(fitted, y0, dy0)
    torch.testing.assert_close(refit_pos, pos, atol=1e-9 * max(1.0, pos.abs().max().item()), rtol=0)
    if grid.steps >= decoder.params_per_dof(decoder.config, grid):  # unique least-squares solution
        torch.testing.assert_close(fitted, params, atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(refit_vel, vel, atol=1e-9 * max(1.0, vel.abs().max().item()), rtol=0)


@pytest.mark.parametrize("name", LINEAR)
def test_decode_at_gradients_flow(name: str) -> None:
    decoder = build(name, grid=TimeGrid(dt=0.1, steps=5), dof=2, num_basis=3).double()
    params, y0, dy0 = (t.requires_grad_(True) for t in inputs(decoder, batch=1))
    assert torch.autograd.gradcheck(lambda p, y, v: decoder.decode_at(p, y, v, [0.0, 0.23, 0.5]), (params, y0, dy0))


@pytest.mark.parametrize("name", LINEAR)
def test_linear_decoders_refuse_what_they_cannot_decode(name: str) -> None:
    decoder = build(name)
    params, y0, dy0 = inputs(decoder, dtype=torch.float32)
    pos, _ = decoder.decode(params, y0, dy0)
    with pytest.raises(ValueError, match="pos must be"):
        decoder.fit(pos[:, :-1], y0, dy0)
    with pytest.raises(ValueError, match="y0 must be"):
        decoder.fit(pos, y0[:2], dy0)
    with pytest.raises(ValueError, match="floating-point"):
        decoder.decode(params.long(), y0, dy0)
    with pytest.raises(ValueError, match="times must be"):
        decoder.decode_at(params, y0, dy0, [0.1, -0.2])
