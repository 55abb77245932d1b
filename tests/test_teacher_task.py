"""The teacher's training task: what a batch holds, with and without observation jitter."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from fodmp_cli.data.windows import Windows
from fodmp_cli.train.teacher_task import DenoisingTask


def _windows(n: int, seed: int) -> Windows:
    g = torch.Generator().manual_seed(seed)
    return Windows(
        obs=torch.randn(n, 2, 5, generator=g),
        traj=torch.randn(n, 4, 2, generator=g),
        y0=torch.randn(n, 2, generator=g),
        dy0=torch.randn(n, 2, generator=g),
        episode=torch.zeros(n, dtype=torch.long),
    )


def _task(obs_noise: float) -> DenoisingTask:
    data = SimpleNamespace(train=_windows(64, 0), val=_windows(16, 1))
    return DenoisingTask(data, sigma_mean=-1.2, sigma_std=1.2, obs_noise=obs_noise)  # type: ignore[arg-type]


def _batch(task: DenoisingTask, seed: int = 7, size: int = 4096) -> dict[str, torch.Tensor]:
    return task.sample_batch(torch.Generator().manual_seed(seed), size, torch.device("cpu"))


def test_without_jitter_a_batch_is_the_recorded_windows() -> None:
    task = _task(0.0)
    batch = _batch(task)
    index = torch.randint(64, (4096,), generator=torch.Generator().manual_seed(7))
    for key, value in task.data.train.select(index).items():
        assert torch.equal(batch[key], value), key


def test_jitter_moves_only_the_observations_by_the_recipe_std() -> None:
    plain, jittered = _batch(_task(0.0)), _batch(_task(0.1))
    for key in ("traj", "y0", "dy0"):
        assert torch.equal(plain[key], jittered[key]), key
    offset = jittered["obs"] - plain["obs"]
    assert abs(offset.std().item() - 0.1) < 0.005
    assert abs(offset.mean().item()) < 0.005


def test_jitter_is_drawn_from_the_loops_generator() -> None:
    # The jitter is the loop generator's next draw after the window indices: a resumed run restores that generator
    # and so sees the same batches; a jitter from any other source would differ from this reconstruction.
    task = _task(0.1)
    generator = torch.Generator().manual_seed(3)
    batch = task.sample_batch(generator, 256, torch.device("cpu"))
    replay = torch.Generator().manual_seed(3)
    index = torch.randint(64, (256,), generator=replay)
    expected = task.data.train.obs[index] + 0.1 * torch.randn(batch["obs"].shape, generator=replay)
    assert torch.equal(batch["obs"], expected)
    # ... and the generator moves on: the next batch's jitter is its next draw, not the first one again.
    following = task.sample_batch(generator, 256, torch.device("cpu"))
    index_next = torch.randint(64, (256,), generator=replay)
    jitter_next = 0.1 * torch.randn(batch["obs"].shape, generator=replay)
    assert torch.equal(following["obs"], task.data.train.obs[index_next] + jitter_next)
    assert not torch.equal(
        following["obs"] - task.data.train.obs[index_next], batch["obs"] - task.data.train.obs[index]
    )


def test_validation_reads_the_recorded_observations() -> None:
    seen: list[torch.Tensor] = []

    class Recorder(torch.nn.Module):
        precond = SimpleNamespace(loss_weight=lambda sigma: torch.ones_like(sigma))

        def forward(self, noisy, obs, y0, dy0, sigma):
            seen.append(obs)
            return noisy

    for noise in (0.0, 0.5):
        task = _task(noise)
        task.validation_loss(Recorder(), torch.Generator(), torch.device("cpu"))
    assert torch.equal(seen[0], seen[1])
    assert torch.equal(torch.sort(seen[0].flatten())[0], torch.sort(task.data.val.obs.flatten())[0])
