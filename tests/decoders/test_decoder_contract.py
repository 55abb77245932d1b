"""The Decoder contract, checked for every built-in decoder found through its entry point."""

from __future__ import annotations

import copy

import pytest
import torch
from pydantic import ValidationError

from fodmp_cli.api import Decoder, TimeGrid
from fodmp_cli.registry import load_decoder

F64 = torch.float64
DECODERS = ["prodmp", "bspline", "chunk"]
GRID = TimeGrid(dt=0.1, steps=16)  # more times than any decoder's parameters per DoF, so fit is unique


def build(name: str, grid: TimeGrid = GRID, dof: int = 3, **fields) -> Decoder:
    cls = load_decoder(name)
    return cls(cls.Config(**fields), grid, dof)


def inputs(decoder: Decoder, batch: int = 4, dtype: torch.dtype = F64, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    params = torch.randn(batch, decoder.num_params, generator=gen, dtype=F64)
    y0 = torch.randn(batch, decoder.dof, generator=gen, dtype=F64)
    dy0 = torch.randn(batch, decoder.dof, generator=gen, dtype=F64)
    return params.to(dtype), y0.to(dtype), dy0.to(dtype)


@pytest.mark.parametrize("name", DECODERS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_decode_shapes_and_dtype(name: str, dtype: torch.dtype) -> None:
    decoder = build(name).to(dtype)
    params, y0, dy0 = inputs(decoder, batch=5, dtype=dtype)
    pos, vel = decoder.decode(params, y0, dy0)
    for out in (pos, vel):
        assert out.shape == (5, GRID.steps, 3)
        assert out.dtype == dtype
        assert out.is_contiguous()
        assert torch.isfinite(out).all()


@pytest.mark.parametrize("name", DECODERS)
def test_float32_agrees_with_float64(name: str) -> None:
    params, y0, dy0 = inputs(build(name))
    pos64, vel64 = build(name).double().decode(params, y0, dy0)
    pos32, vel32 = build(name).float().decode(params.float(), y0.float(), dy0.float())
    torch.testing.assert_close(pos32.double(), pos64, atol=1e-4 * pos64.abs().max().item(), rtol=1e-4)
    torch.testing.assert_close(vel32.double(), vel64, atol=1e-4 * vel64.abs().max().item(), rtol=1e-4)


@pytest.mark.parametrize("name", DECODERS)
def test_inputs_of_another_dtype_are_decoded_in_their_dtype(name: str) -> None:
    params, y0, dy0 = inputs(build(name))
    float32_decoder, float64_decoder = build(name).float(), build(name).double()
    pos, vel = float32_decoder.decode(params, y0, dy0)
    want_pos, want_vel = float64_decoder.decode(params, y0, dy0)
    assert pos.dtype == F64
    torch.testing.assert_close(pos, want_pos, atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(vel, want_vel, atol=1e-12, rtol=1e-12)


@pytest.mark.parametrize("name", ["prodmp", "bspline"])
def test_to_float64_rederives_the_bases_at_full_precision(name: str) -> None:
    decoder = build(name)  # built under torch's default float32
    assert decoder.pos_map.dtype == torch.get_default_dtype()
    decoder = decoder.double()
    masters = decoder._float64_masters
    for buffer_name in decoder._BUFFER_NAMES:
        assert torch.equal(getattr(decoder, buffer_name), masters[buffer_name])
    # the bases follow from the config: a network holding the decoder does not checkpoint them
    assert decoder.state_dict() == {}


@pytest.mark.parametrize("name", DECODERS)
@pytest.mark.parametrize("grid", [GRID, TimeGrid(dt=0.05, steps=6)], ids=["overdetermined", "few-times"])
def test_fit_inverts_decode(name: str, grid: TimeGrid) -> None:
    decoder = build(name, grid=grid).double()
    params, y0, dy0 = inputs(decoder)
    pos, vel = decoder.decode(params, y0, dy0)
    fitted = decoder.fit(pos, y0, dy0)
    assert fitted.shape == params.shape
    refit_pos, refit_vel = decoder.decode(fitted, y0, dy0)
    torch.testing.assert_close(refit_pos, pos, atol=1e-9 * max(1.0, pos.abs().max().item()), rtol=0)
    per_dof = decoder.params_per_dof(decoder.config, grid)
    if grid.steps >= per_dof:  # unique least-squares solution: the parameters themselves come back
        torch.testing.assert_close(fitted, params, atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(refit_vel, vel, atol=1e-9 * max(1.0, vel.abs().max().item()), rtol=0)


@pytest.mark.parametrize("name", DECODERS)
def test_fit_is_least_squares(name: str) -> None:
    """Noisy targets: the fit's residual is orthogonal to every parameter direction (normal equations)."""
    decoder = build(name).double()
    params, y0, dy0 = inputs(decoder)
    pos, _ = decoder.decode(params, y0, dy0)
    noisy = pos + 0.1 * torch.randn(pos.shape, generator=torch.Generator().manual_seed(9), dtype=F64)
    fitted = decoder.fit(noisy, y0, dy0).requires_grad_(True)
    loss = 0.5 * (decoder.decode(fitted, y0, dy0)[0] - noisy).pow(2).sum()
    (grad,) = torch.autograd.grad(loss, fitted)
    assert grad.abs().max() < 1e-8


@pytest.mark.parametrize("name", DECODERS)
def test_gradients_flow(name: str) -> None:
    decoder = build(name, grid=TimeGrid(dt=0.1, steps=5), dof=2, **({"num_basis": 3} if name != "chunk" else {}))
    decoder = decoder.double()
    params, y0, dy0 = (t.requires_grad_(True) for t in inputs(decoder, batch=2))
    assert torch.autograd.gradcheck(decoder.decode, (params, y0, dy0))
    pos = decoder.decode(params, y0, dy0)[0].detach()
    assert torch.autograd.gradcheck(decoder.fit, (pos.requires_grad_(True), y0, dy0))


@pytest.mark.parametrize("name", ["prodmp", "bspline"])
def test_decode_at_gradients_flow(name: str) -> None:
    decoder = build(name, grid=TimeGrid(dt=0.1, steps=5), dof=2, num_basis=3).double()
    params, y0, dy0 = (t.requires_grad_(True) for t in inputs(decoder, batch=1))
    assert torch.autograd.gradcheck(lambda p, y, v: decoder.decode_at(p, y, v, [0.0, 0.23, 0.5]), (params, y0, dy0))


@pytest.mark.parametrize("name", DECODERS)
def test_wrong_shapes_raise_value_error(name: str) -> None:
    decoder = build(name)
    params, y0, dy0 = inputs(decoder, dtype=torch.float32)
    with pytest.raises(ValueError, match="params must be"):
        decoder.decode(params[:, :-1], y0, dy0)
    with pytest.raises(ValueError, match="params must be"):
        decoder.decode(params[0], y0, dy0)
    with pytest.raises(ValueError, match="y0 must be"):
        decoder.decode(params, y0[:, :2], dy0)
    with pytest.raises(ValueError, match="dy0 must be"):
        decoder.decode(params, y0, dy0[:3])
    pos, _ = decoder.decode(params, y0, dy0)
    with pytest.raises(ValueError, match="pos must be"):
        decoder.fit(pos[:, :-1], y0, dy0)
    if name != "chunk":
        with pytest.raises(ValueError, match="y0 must be"):
            decoder.fit(pos, y0[:2], dy0)
        with pytest.raises(ValueError, match="floating-point"):
            decoder.decode(params.long(), y0, dy0)
        with pytest.raises(ValueError, match="times must be"):
            decoder.decode_at(params, y0, dy0, [0.1, -0.2])


@pytest.mark.parametrize("name", DECODERS)
def test_config_rejects_unknown_fields(name: str) -> None:
    with pytest.raises(ValidationError, match="no_such_field"):
        load_decoder(name).Config(no_such_field=1)


@pytest.mark.parametrize("name", ["prodmp", "bspline"])
def test_has_boundary_conditions(name: str) -> None:
    decoder = build(name).double()
    assert decoder.has_boundary_conditions
    params, y0, dy0 = inputs(decoder)
    pos, vel = decoder.decode_at(params, y0, dy0, torch.zeros(1))
    torch.testing.assert_close(pos[:, 0], y0, atol=1e-9, rtol=0)
    torch.testing.assert_close(vel[:, 0], dy0, atol=1e-9, rtol=0)


@pytest.mark.parametrize("name", DECODERS)
def test_deepcopy_keeps_decoding_the_same(name: str) -> None:
    """EMA and target networks are deep copies of a network that may hold the decoder."""
    decoder = build(name).double()
    twin = copy.deepcopy(decoder).float()
    params, y0, dy0 = inputs(decoder)
    torch.testing.assert_close(twin.decode(params, y0, dy0), decoder.decode(params, y0, dy0))
    assert decoder.decode(params.float(), y0.float(), dy0.float())[0].dtype == torch.float32
