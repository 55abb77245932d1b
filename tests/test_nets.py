"""Parameter networks: shapes, gradients, noise conditioning, and the transformer's causal structure."""

from __future__ import annotations

import pytest
import torch

from fodmp_cli.models.nets import NetShapes, build_network

SHAPES = NetShapes(pred_steps=6, dof=3, obs_steps=2, obs_dim=5, num_params=20)
SIZES = {"width": 32, "depth": 2, "heads": 4, "ff_mult": 2, "sigma_embedding": 16, "dropout": 0.0}


def inputs(batch: int = 4) -> tuple[torch.Tensor, ...]:
    gen = torch.Generator().manual_seed(0)
    return (
        torch.randn(batch, 6, 3, generator=gen),
        torch.randn(batch, 2, 5, generator=gen),
        torch.randn(batch, 6, generator=gen),
        torch.randn(batch, generator=gen),
    )


@pytest.mark.parametrize("kind", ["mlp", "transformer"])
def test_output_shape_and_gradients_reach_every_input(kind: str) -> None:
    torch.manual_seed(0)
    net = build_network(kind, SHAPES, **SIZES)
    x, obs, state, c_noise = inputs()
    for t in (x, obs, state):
        t.requires_grad_(True)
    out = net(x, obs, state, c_noise)
    assert out.shape == (4, 20)
    out.square().sum().backward()
    for name, t in (("x", x), ("obs", obs), ("state", state)):
        assert t.grad is not None and float(t.grad.abs().sum()) > 0, name
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)


@pytest.mark.parametrize("kind", ["mlp", "transformer"])
def test_noise_level_changes_the_output(kind: str) -> None:
    torch.manual_seed(0)
    net = build_network(kind, SHAPES, **SIZES)
    # FiLM layers start at zero: perturb them so the test checks the wiring, not the initialisation.
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    x, obs, state, _ = inputs()
    a = net(x, obs, state, torch.full((4,), -1.0))
    b = net(x, obs, state, torch.full((4,), 0.5))
    assert not torch.allclose(a, b)


def test_transformer_trajectory_tokens_are_causal() -> None:
    """Token t of the decoder sees trajectory tokens <= t only; the head reads the last token."""
    torch.manual_seed(0)
    net = build_network("transformer", SHAPES, **SIZES).eval()
    x, obs, state, c_noise = inputs(1)
    captured = {}
    net.decoder.register_forward_hook(lambda m, i, o: captured.__setitem__("h", o))
    net(x, obs, state, c_noise)
    first = captured["h"][0, 0].clone()
    x2 = x.clone()
    x2[0, 3:] += 1.0  # change later tokens only
    net(x2, obs, state, c_noise)
    assert torch.allclose(captured["h"][0, 0], first, atol=1e-6)
    assert not torch.allclose(captured["h"][0, -1], first)


def test_bad_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="divisible"):
        build_network("transformer", SHAPES, **{**SIZES, "heads": 5})
    with pytest.raises(ValueError, match="unknown network kind"):
        build_network("cnn", SHAPES, **SIZES)


def test_mlp_folded_noise_conditioning_matches_training_forward_and_follows_weight_changes() -> None:
    torch.manual_seed(0)
    net = build_network("mlp", SHAPES, **SIZES).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    x, obs, state, c_noise = inputs()
    uniform = torch.full_like(c_noise, float(c_noise[0]))
    for levels in (c_noise, uniform):  # per-sample levels, and one level for the whole batch (planning)
        with torch.no_grad():
            reference = net(x, obs, state, levels)  # the unfolded training-time forward
        with torch.inference_mode():
            first = net(x, obs, state, levels)
            second = net(x, obs, state, levels)  # served from the cache
        # Folding FiLM into the LayerNorm affine only reorders float32 arithmetic.
        torch.testing.assert_close(first, reference, rtol=1e-5, atol=1e-6)
        assert torch.equal(second, first)
    # e.g. an EMA update: of the FiLM and LayerNorm weights folded into the cache, and of the others it holds too
    held = (
        net.blocks[0].film.weight,
        net.blocks[1].norm.weight,
        net.blocks[0].ff[0].weight,
        net.head.bias,
        net.inp.weight,
    )
    for changed_param in held:
        with torch.no_grad():
            # Not a uniform shift, which the LayerNorms would cancel.
            changed_param.add_(torch.linspace(0, 1, changed_param.numel()).view_as(changed_param))
            changed = net(x, obs, state, c_noise)
        with torch.inference_mode():
            torch.testing.assert_close(net(x, obs, state, c_noise), changed, rtol=1e-5, atol=1e-6)
        assert not torch.allclose(changed, reference, atol=1e-3)
        reference = changed


def test_mlp_conditioning_cache_follows_replaced_weights_and_loads_under_inference_mode() -> None:
    torch.manual_seed(0)
    x, obs, state, c_noise = inputs()
    donor = build_network("mlp", SHAPES, **SIZES).eval()
    with torch.no_grad():
        for p in donor.parameters():
            p.add_(0.1 * torch.randn_like(p))
        expected = donor(x, obs, state, c_noise)
    for load in ("assign", "attribute", "inference_mode"):
        if load == "inference_mode":
            with torch.inference_mode():  # weights made here are inference tensors (no version counter)
                net = build_network("mlp", SHAPES, **SIZES).eval()
                net(x, obs, state, c_noise)  # fills the cache
                net.load_state_dict(donor.state_dict())
                torch.testing.assert_close(net(x, obs, state, c_noise), expected, rtol=1e-5, atol=1e-6)
            continue
        net = build_network("mlp", SHAPES, **SIZES).eval()
        with torch.inference_mode():
            net(x, obs, state, c_noise)
        if load == "assign":
            net.load_state_dict(donor.state_dict(), assign=True)
        else:
            for mine, theirs in zip(net.modules(), donor.modules(), strict=True):
                for name, _ in list(mine.named_parameters(recurse=False)):
                    setattr(mine, name, torch.nn.Parameter(getattr(theirs, name).detach().clone()))
        with torch.inference_mode():
            torch.testing.assert_close(net(x, obs, state, c_noise), expected, rtol=1e-5, atol=1e-6)


def test_mlp_conditioning_cache_follows_each_weight_replaced_alone() -> None:
    """The cache holds every weight of a planning forward, so replacing any single one must be a miss."""
    torch.manual_seed(0)
    x, obs, state, c_noise = inputs()
    net = build_network("mlp", SHAPES, **SIZES).eval()
    modules = {"inp": net.inp, "ff": net.blocks[0].ff[0], "head": net.head, "film": net.blocks[1].film}
    for label, module in modules.items():
        with torch.inference_mode():
            before = net(x, obs, state, c_noise)  # fills the cache
        weight = module.weight.detach()
        module.weight = torch.nn.Parameter(weight + torch.linspace(0, 1, weight.numel()).view_as(weight))
        with torch.no_grad():
            reference = net(x, obs, state, c_noise)  # the unfolded forward: no cache
        with torch.inference_mode():
            planned = net(x, obs, state, c_noise)
        assert not torch.allclose(reference, before, atol=1e-3), label
        # Folding reorders float32 arithmetic; a stale cache would be off by the change itself (> 1e-3).
        torch.testing.assert_close(planned, reference, rtol=1e-4, atol=1e-5, msg=label)
