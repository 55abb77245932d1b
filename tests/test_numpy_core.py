"""The numpy planning core computes torch's core, shares the network's weights across levels, and sets threads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info, threadpool_limits

from fodmp_cli.errors import UserError
from fodmp_cli.models.nets import NetShapes, build_network
from fodmp_cli.models.numpy_core import NumpyCore, SharedArrays
from fodmp_cli.threads import set_threads

SHAPES = NetShapes(pred_steps=6, dof=3, obs_steps=2, obs_dim=5, num_params=20)


def trained_looking_mlp(width: int = 64, depth: int = 3) -> torch.nn.Module:
    """An MLP whose FiLM, LayerNorm and bias weights are not at their (zero or one) initial values."""
    torch.manual_seed(0)
    net = build_network("mlp", SHAPES, width=width, depth=depth, sigma_embedding=16, dropout=0.0).eval()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return net


@pytest.mark.parametrize("batch", [1, 5])
@pytest.mark.parametrize("level", [0.002, 1.3, 80.0])
def test_the_numpy_core_is_torchs_core(batch: int, level: float) -> None:
    net = trained_looking_mlp()
    weights = net.noise_conditioning(torch.tensor([level]))
    h = torch.randn(batch, 64) * 3 + 1  # the core's input is not normalized yet: an offset and a scale
    with torch.inference_mode():
        want = weights.core(h).numpy()
    h_numpy = h.numpy().copy()
    got = NumpyCore(weights, SharedArrays())(h_numpy)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(h_numpy, h.numpy())  # the caller's input is not written
    # It is the network, not a constant: another input gives another output (not a uniform shift, which the
    # LayerNorms cancel).
    moved = h_numpy + np.linspace(0, 1, 64, dtype=np.float32)
    assert np.abs(NumpyCore(weights, SharedArrays())(moved) - got).max() > 1e-3


def test_levels_share_the_networks_weights_and_keep_their_own_norms() -> None:
    net = trained_looking_mlp()
    arrays = SharedArrays()
    low, high = (NumpyCore(net.noise_conditioning(torch.tensor([s])), arrays) for s in (0.01, 10.0))
    for (ln_low, _, w1_low, _, w2_low, _), (ln_high, _, w1_high, _, w2_high, _) in zip(
        low.blocks, high.blocks, strict=True
    ):
        assert w1_low is w1_high and w2_low is w2_high  # one copy of the Linears for every level
        assert not np.array_equal(ln_low, ln_high)  # the FiLM folded into each level's LayerNorm
    # Stored transposed, as x @ w runs: the first block's first Linear.
    np.testing.assert_array_equal(low.blocks[0][2], net.blocks[0].ff[0].weight.detach().numpy().T)
    # Copies, every one: a later change to the network's weights in place leaves a built core as it was.
    h = np.linspace(-1, 1, 64, dtype=np.float32)[None]
    before = low(h)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(1.5).add_(0.1)
    np.testing.assert_array_equal(low(h), before)


def test_set_threads_sets_torchs_and_the_blas_threads() -> None:
    torch_before = torch.get_num_threads()
    blas = [info for info in threadpool_info() if info["user_api"] == "blas"]
    assert blas, "numpy's BLAS is not visible to threadpoolctl: set_threads could not limit it"
    try:
        for threads in (1, 2):
            set_threads(threads)
            assert torch.get_num_threads() == threads
            assert all(info["num_threads"] == threads for info in threadpool_info() if info["user_api"] == "blas")
    finally:  # each library's own count back, so that later tests run as they would alone
        torch.set_num_threads(torch_before)
        threadpool_limits({info["prefix"]: info["num_threads"] for info in blas})


def test_eval_rollouts_set_both_thread_pools(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """``fodmp eval``'s rollout worker sets its threads through set_threads (torch's and the BLAS's), first."""
    from fodmp_cli.stages import evaluate

    calls: list[int] = []
    monkeypatch.setattr(evaluate, "set_threads", calls.append)
    with pytest.raises(UserError):  # no policy file: the worker stops at loading it, after setting its threads
        evaluate._rollouts(str(tmp_path / "missing.safetensors"), [0], None, 1)
    assert calls == [1]
