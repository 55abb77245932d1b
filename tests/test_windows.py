"""Training windows, initial conditions and normalization round trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fodmp_cli.data.normalizer import Normalizer
from fodmp_cli.data.windows import EpisodeArrays, build_windows, initial_conditions, split_episodes


def make_episode(length: int, offset: float = 0.0) -> EpisodeArrays:
    steps = np.arange(length, dtype=np.float64)
    return EpisodeArrays(
        obs=np.stack([steps + offset, -steps], axis=1),
        traj=np.stack([10 * steps + offset, steps**2], axis=1),
        init_pos=np.array([-5.0 + offset, 0.5]),
        init_vel=np.array([0.0, 0.0]),
    )


def test_windows_follow_the_timing_convention_and_pad_at_edges() -> None:
    ep = make_episode(6)
    w = build_windows([ep], obs_steps=2, pred_steps=4, dt=0.1)
    assert len(w) == 6
    assert w.obs.shape == (6, 2, 2) and w.traj.shape == (6, 4, 2)
    # step 0: obs history pads with the first observation; y0 is the measured start
    assert torch.equal(w.obs[0, :, 0], torch.tensor([0.0, 0.0]))
    assert torch.equal(w.y0[0], torch.tensor([-5.0, 0.5]))
    assert torch.equal(w.dy0[0], torch.tensor([0.0, 0.0]))
    # step 3: obs 2..3, targets traj[3..6] padded with the last step, y0 = traj[2], dy0 from traj[2]-traj[1]
    assert torch.equal(w.obs[3, :, 0], torch.tensor([2.0, 3.0]))
    assert torch.equal(w.traj[3, :, 0], torch.tensor([30.0, 40.0, 50.0, 50.0]))
    assert torch.equal(w.y0[3], torch.tensor([20.0, 4.0]))
    assert torch.allclose(w.dy0[3], torch.tensor([100.0, 30.0]))
    # step 1: the previous command's predecessor is the measured start
    assert torch.allclose(w.dy0[1], torch.tensor([(0.0 + 5.0) / 0.1, (0.0 - 0.5) / 0.1]))


def test_initial_conditions_match_windows() -> None:
    ep = make_episode(5)
    y0, dy0 = initial_conditions(ep.traj, ep.init_pos, ep.init_vel, dt=0.5)
    assert np.array_equal(y0[1:], ep.traj[:-1])
    assert np.allclose(dy0[2:], (ep.traj[1:-1] - ep.traj[:-2]) / 0.5)


def test_windows_span_episodes_without_mixing() -> None:
    w = build_windows([make_episode(3), make_episode(4, offset=100.0)], obs_steps=3, pred_steps=2, dt=0.1)
    assert len(w) == 7
    assert w.episode.tolist() == [0, 0, 0, 1, 1, 1, 1]
    # first window of the second episode pads with its own first observation, not the first episode's last
    assert torch.equal(w.obs[3, :, 0], torch.tensor([100.0, 100.0, 100.0]))
    assert torch.equal(w.traj[2, :, 0], torch.tensor([20.0, 20.0]))


def test_bad_episode_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="equal length"):
        EpisodeArrays(obs=np.zeros((3, 2)), traj=np.zeros((4, 2)), init_pos=np.zeros(2), init_vel=np.zeros(2))
    with pytest.raises(ValueError, match="no episodes"):
        build_windows([], 2, 4, 0.1)


def test_split_by_episode_is_seeded_and_disjoint() -> None:
    train, val = split_episodes(20, 0.2, seed=3)
    assert len(val) == 4 and not set(train) & set(val) and sorted(train + val) == list(range(20))
    assert split_episodes(20, 0.2, seed=3) == (train, val)
    assert split_episodes(1, 0.5, seed=0) == ([0], [])


def test_normalizer_round_trip_and_range() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(size=(500, 3)) * [1.0, 10.0, 0.01] + [0.0, 5.0, -3.0]
    norm = Normalizer.fit({"traj": data})
    x = torch.from_numpy(data)
    z = norm.normalize("traj", x)
    assert float(z.min()) >= -1 - 1e-12 and float(z.max()) <= 1 + 1e-12
    assert torch.allclose(z.min(dim=0).values, -torch.ones(3, dtype=torch.float64))
    assert torch.allclose(norm.unnormalize("traj", z), x)
    rate = torch.ones(3, dtype=torch.float64)
    assert torch.allclose(norm.unscale_rate("traj", norm.scale_rate("traj", rate)), rate)


def test_constant_dimension_is_centred_not_divided_by_zero() -> None:
    data = np.stack([np.linspace(0, 1, 10), np.full(10, 7.0)], axis=1)
    norm = Normalizer.fit({"obs": data})
    z = norm.normalize("obs", torch.from_numpy(data))
    assert torch.all(torch.isfinite(z))
    assert torch.all(z[:, 1] == 0)


def test_normalizer_state_round_trip_and_key_mismatch_is_an_error() -> None:
    norm = Normalizer.fit({"obs": np.arange(6.0).reshape(3, 2), "traj": np.arange(9.0).reshape(3, 3)})
    tensors = norm.state_tensors()
    again = Normalizer.from_state_tensors(tensors, ["obs", "traj"])
    x = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    assert torch.equal(again.normalize("traj", x), norm.normalize("traj", x))
    with pytest.raises(ValueError, match="do not match"):
        Normalizer.from_state_tensors(tensors, ["obs", "action"])
    with pytest.raises(KeyError, match="no field 'action'"):
        norm.normalize("action", x)
    with pytest.raises(ValueError, match="columns"):
        norm.normalize("obs", x)
    with pytest.raises(ValueError, match="NaN"):
        Normalizer.fit({"obs": np.array([[np.nan, 1.0]])})
