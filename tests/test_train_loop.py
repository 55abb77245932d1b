"""The training loop: optimisation, EMA, schedule, metrics, checkpoints, bit-exact resume (also after SIGKILL)."""

from __future__ import annotations

import fcntl
import itertools
import json
import math
import os
import pickle
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from torch import nn

from fixtures.toy_training import ToyTask, make_model, state_digest, toy_settings
from fodmp_cli.errors import StageError
from fodmp_cli.train.loop import (
    TrainResult,
    TrainSettings,
    ema_decay_at,
    load_weights,
    lr_at,
    resolve_device,
    train,
    update_ema,
)

TOY_SCRIPT = Path(__file__).parent / "fixtures" / "toy_training.py"


def run(
    run_dir: Path, task: ToyTask | None = None, resume: bool = False, hidden: int = 32, **overrides: object
) -> TrainResult:
    return train(
        make_model(hidden),
        task or ToyTask(),
        toy_settings(**overrides),
        run_dir,
        resume=resume,
        device="cpu",
        quiet=True,
    )


def rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def checkpoint_tensors(run_dir: Path, step: int) -> dict[str, torch.Tensor]:
    return load_file(str(run_dir / "checkpoints" / f"step_{step:08d}.safetensors"))


def assert_bitwise_equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert sorted(a) == sorted(b)
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"tensors differ: {different}"


def crashed_run(run_dir: Path) -> Path:
    """A 40-step run that dies at step 25, after its step-20 checkpoint."""
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(run_dir, ToyTask(crash_at_step=25))
    return run_dir


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, TrainResult]:
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    return run_dir, run(run_dir)


def test_trains_and_writes_metrics_checkpoints_and_model_files(straight: tuple[Path, TrainResult]) -> None:
    run_dir, result = straight
    log = rows(run_dir)
    assert [r["step"] for r in log] == list(range(5, 41, 5))
    assert log[-1]["loss"] < 0.5 * log[0]["loss"]
    assert result.final_loss == log[-1]["loss"]
    for key in ("lr", "grad_norm", "steps_per_second", "samples_per_second", "scale"):
        assert all(math.isfinite(r[key]) for r in log), key
    assert result.steps == 40 and result.world_size == 1 and result.resumed_from is None
    assert result.samples_per_second > 0

    ema_file = load_file(str(run_dir / "model.safetensors"))
    assert_bitwise_equal(ema_file, {k: v for k, v in result.ema.state_dict().items()})
    assert_bitwise_equal(load_weights(run_dir / "model_raw.safetensors"), result.model.state_dict())
    assert not torch.equal(ema_file["0.weight"], result.model.state_dict()["0.weight"])
    # the last two checkpoints, tensors and JSON only, and the pointer to the newest
    names = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert names == [
        "latest.json",
        "step_00000030.json",
        "step_00000030.safetensors",
        "step_00000040.json",
        "step_00000040.safetensors",
    ]
    assert json.loads((run_dir / "checkpoints" / "latest.json").read_text())["step"] == 40
    meta = json.loads((run_dir / "checkpoints" / "step_00000040.json").read_text())
    assert meta["step"] == 40 and meta["world_size"] == 1 and meta["settings"]["steps"] == 40
    assert set(meta["emas"]) == {"ema", "target"}
    tensors = checkpoint_tensors(run_dir, 40)
    assert tensors["rng.0.torch_cpu"].dtype == torch.uint8
    assert tensors["rng.0.batch_generator"].dtype == torch.uint8
    assert {
        "optim.0.weight.exp_avg",
        "optim.0.weight.exp_avg_sq",
        "optim.0.weight.step",
        "ema.target.0.weight",
        "ema.ema.0.weight",
        "model.0.weight",
    } <= set(tensors)


def test_lr_schedule_warms_up_linearly_then_decays_by_cosine_to_zero() -> None:
    settings = toy_settings(steps=100, warmup_steps=10, lr=1.0)
    lrs = [lr_at(s, settings) for s in range(100)]
    assert lrs[:10] == pytest.approx([(s + 1) / 10 for s in range(10)])
    assert lrs[10] == 1.0
    assert lr_at(55, settings) == pytest.approx(0.5)
    assert all(a >= b for a, b in itertools.pairwise(lrs[10:]))
    assert 0 < lrs[-1] < 1e-3
    assert lr_at(0, toy_settings(warmup_steps=0, lr=0.1)) == 0.1


def test_logged_lr_follows_the_schedule(straight: tuple[Path, TrainResult]) -> None:
    run_dir, _ = straight
    settings = toy_settings()
    assert [r["lr"] for r in rows(run_dir)] == [lr_at(r["step"] - 1, settings) for r in rows(run_dir)]


class OneParameterTask:
    """Fits w in y = w x to w* = 2 and records (w, ema, target) as each step's loss sees them."""

    def __init__(self) -> None:
        self.seen: list[tuple[float, float, float]] = []

    def sample_batch(self, generator, batch_size, device):
        return {"x": torch.rand(batch_size, 1, generator=generator, dtype=torch.float64)}

    def loss(self, model, batch, emas, generator):
        self.seen.append((model.weight.item(), emas["ema"].weight.item(), emas["target"].weight.item()))
        assert not emas["ema"].weight.requires_grad
        return torch.mean((model(batch["x"]) - 2.0 * batch["x"]) ** 2), {}

    def validation_loss(self, model, generator, device):
        return None


def test_ema_update_math_on_a_one_parameter_model(tmp_path: Path) -> None:
    model = nn.Linear(1, 1, bias=False).double()
    with torch.no_grad():
        model.weight.fill_(0.5)
    task = OneParameterTask()
    settings = TrainSettings(
        steps=30,
        batch_size=8,
        lr=0.05,
        betas=(0.9, 0.999),
        weight_decay=0.0,
        warmup_steps=0,
        grad_clip=math.inf,
        ema_decay=0.9,
        checkpoint_every=100,
        extra_emas={"target": 0.5},
    )
    result = train(model, task, settings, tmp_path / "run", device="cpu", quiet=True)
    weights = [w for w, _, _ in task.seen] + [result.model.weight.item()]
    ema = [e for _, e, _ in task.seen] + [result.ema.weight.item()]
    final = load_file(str(tmp_path / "run" / "checkpoints" / "step_00000030.safetensors"))
    target = [t for _, _, t in task.seen] + [final["ema.target.weight"].item()]
    assert ema[0] == target[0] == weights[0] == 0.5  # every EMA starts as a copy of the model
    assert weights[-1] != weights[0]
    for t in range(30):
        decay = min(0.9, (1 + t) / (10 + t))
        assert ema[t + 1] == pytest.approx(decay * ema[t] + (1 - decay) * weights[t + 1], rel=1e-12, abs=1e-15)
        assert target[t + 1] == pytest.approx(0.5 * target[t] + 0.5 * weights[t + 1], rel=1e-12, abs=1e-15)
    assert ema_decay_at(0.999, 0) == pytest.approx(0.1)
    assert ema_decay_at(0.999, 10**6) == 0.999


def test_update_ema_copies_buffers() -> None:
    model, ema = nn.BatchNorm1d(3), nn.BatchNorm1d(3)
    model(torch.randn(16, 3))
    update_ema(ema, model, 0.5)
    assert torch.equal(ema.running_mean, model.running_mean)
    assert ema.num_batches_tracked.item() == 1


@pytest.mark.parametrize("log_every", [5, 7])  # 7: checkpoints fall inside a logging window
def test_resume_after_a_crash_is_bitwise_identical_to_an_uninterrupted_run(tmp_path: Path, log_every: int) -> None:
    straight_dir = tmp_path / "straight"
    straight_result = run(straight_dir, log_every=log_every)
    run_dir = tmp_path / "run"
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(run_dir, ToyTask(crash_at_step=25), log_every=log_every)
    assert json.loads((run_dir / "checkpoints" / "latest.json").read_text())["step"] == 20
    assert rows(run_dir)[-1]["step"] > 20  # logged past the checkpoint: must be dropped on resume

    result = run(run_dir, resume=True, log_every=log_every)

    assert result.resumed_from == 20 and result.steps == 40
    # model, every EMA, AdamW moments and step counts, and every RNG stream: all bit for bit
    assert_bitwise_equal(checkpoint_tensors(run_dir, 40), checkpoint_tensors(straight_dir, 40))
    assert_bitwise_equal(result.model.state_dict(), straight_result.model.state_dict())
    assert_bitwise_equal(result.ema.state_dict(), straight_result.ema.state_dict())
    timing = {"steps_per_second", "samples_per_second", "wall_time"}
    resumed = [{k: v for k, v in r.items() if k not in timing} for r in rows(run_dir)]
    assert resumed == [{k: v for k, v in r.items() if k not in timing} for r in rows(straight_dir)]


def test_validation_is_logged_and_does_not_change_training(tmp_path: Path, straight: tuple[Path, TrainResult]) -> None:
    result = run(tmp_path / "run", val_every=10)
    val = [(r["step"], r["val_loss"]) for r in rows(tmp_path / "run") if "val_loss" in r]
    assert [s for s, _ in val] == [10, 20, 30, 40]
    assert val[-1][1] < val[0][1]
    assert state_digest(result.model) == state_digest(straight[1].model)


def _pointer_to_missing(ckpt: Path) -> None:
    (ckpt / "latest.json").write_text(json.dumps({"format_version": 1, "step": 30, "meta": "step_00000030.json"}))
    (ckpt / ".step_00000030.safetensors.x1y2.tmp").write_bytes(b"\x00" * 100)


def _torn_pointer(ckpt: Path) -> None:
    (ckpt / "latest.json").write_text('{"format_version": 1, "st')


def _torn_newest_tensors(ckpt: Path) -> None:
    path = ckpt / "step_00000020.safetensors"
    path.write_bytes(path.read_bytes()[:1000])


def _uncommitted_torn_meta(ckpt: Path) -> None:
    shutil.copy(ckpt / "step_00000020.safetensors", ckpt / "step_00000030.safetensors")
    (ckpt / "step_00000030.json").write_text('{"step": 30, "tensors_fi')


@pytest.mark.parametrize(
    ("damage", "expected_start"),
    [
        (_pointer_to_missing, 20),
        (_torn_pointer, 20),
        (_torn_newest_tensors, 10),
        (_uncommitted_torn_meta, 20),
    ],
)
def test_torn_writes_fall_back_to_the_last_complete_checkpoint(
    tmp_path: Path, straight: tuple[Path, TrainResult], damage, expected_start: int
) -> None:
    run_dir = crashed_run(tmp_path / "run")
    damage(run_dir / "checkpoints")
    result = run(run_dir, resume=True)
    assert result.resumed_from == expected_start
    assert state_digest(result.model) == state_digest(straight[1].model)
    assert state_digest(result.ema) == state_digest(straight[1].ema)
    assert not list((run_dir / "checkpoints").glob(".*.tmp"))


def test_existing_run_is_refused_without_resume(tmp_path: Path, straight: tuple[Path, TrainResult]) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(straight[0], run_dir)
    with pytest.raises(ValueError, match="pass --resume"):
        run(run_dir)


def test_resume_with_a_different_model_shape_names_the_mismatch(
    tmp_path: Path, straight: tuple[Path, TrainResult]
) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(straight[0], run_dir)
    with pytest.raises(
        ValueError,
        match=r"does not fit this model: '0.weight' is \[32, 8\] float32 in the "
        r"checkpoint but \[16, 8\]",
    ):
        run(run_dir, resume=True, hidden=16)
    with pytest.raises(ValueError, match=r"holds EMAs \['ema', 'target'\], the settings ask for \['ema'\]"):
        run(run_dir, resume=True, extra_emas={})
    meta_path = run_dir / "checkpoints" / "step_00000040.json"
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "world_size": 2}))
    with pytest.raises(ValueError, match=r"written by 2 process\(es\), this run has 1"):
        run(run_dir, resume=True)


def test_resume_of_a_complete_run_rewrites_the_model_files(tmp_path: Path, straight: tuple[Path, TrainResult]) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(straight[0], run_dir)
    (run_dir / "model.safetensors").unlink()
    result = run(run_dir, resume=True)
    assert result.resumed_from == 40 and result.steps == 40
    assert result.final_loss == straight[1].final_loss
    assert_bitwise_equal(load_weights(run_dir / "model.safetensors"), straight[1].ema.state_dict())


def test_resume_without_checkpoints_starts_fresh_and_says_so(
    tmp_path: Path, straight: tuple[Path, TrainResult], capsys: pytest.CaptureFixture[str]
) -> None:
    result = train(make_model(), ToyTask(), toy_settings(), tmp_path / "run", resume=True, device="cpu")
    assert "no complete checkpoint" in capsys.readouterr().err
    assert result.resumed_from is None
    assert state_digest(result.model) == state_digest(straight[1].model)


def test_resume_with_more_steps_continues_and_names_the_changed_setting(
    tmp_path: Path, straight: tuple[Path, TrainResult], capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(straight[0], run_dir)
    result = train(make_model(), ToyTask(), toy_settings(steps=50), run_dir, resume=True, device="cpu")
    assert "resuming with steps changed from 40 to 50" in capsys.readouterr().err
    assert result.resumed_from == 40 and result.steps == 50
    assert [r["step"] for r in rows(run_dir)][-3:] == [40, 45, 50]


def test_a_second_trainer_in_the_same_run_directory_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with open(run_dir / ".train.lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # another process's lock (flock locks are per open file)
        with pytest.raises(ValueError, match="in use by another training process"):
            run(run_dir)
    assert run(run_dir).steps == 40  # free again once the holder lets go


def test_no_pickle_is_used_while_training_and_resuming(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("pickle used")

    for module, name in [
        (torch, "save"),
        (torch, "load"),
        (pickle, "dump"),
        (pickle, "dumps"),
        (pickle, "load"),
        (pickle, "loads"),
        (pickle, "Pickler"),
        (pickle, "Unpickler"),
    ]:
        monkeypatch.setattr(module, name, forbidden)
    crashed_run(tmp_path / "run")
    assert run(tmp_path / "run", resume=True).steps == 40


class DivergingTask(ToyTask):
    def loss(self, model, batch, emas, generator):
        loss, metrics = super().loss(model, batch, emas, generator)
        return (loss * math.nan if self.batches > 12 else loss), metrics


def test_divergence_stops_with_a_stage_error_and_keeps_the_last_good_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(StageError, match=r"diverged before step 15.*step 10"):
        run(tmp_path / "run", DivergingTask(), checkpoint_every=5)
    assert json.loads((tmp_path / "run/checkpoints/latest.json").read_text())["step"] == 10


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("steps", 0, "steps must be at least 1"),
        ("ema_decay", 1.0, "ema_decay must be in"),
        ("extra_emas", {"ema": 0.9}, "extra_emas names"),
        ("extra_emas", {"target": 1.5}, r"extra_emas\['target'\]"),
        ("grad_clip", 0.0, "grad_clip must be positive"),
        ("val_every", 0, "val_every"),
    ],
)
def test_bad_settings_are_refused(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        toy_settings(**{field: value})


def test_resolve_device(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="expected auto, cpu, cuda or cuda:N"):
        resolve_device("tpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match="'cuda:1' was asked for, but"):
        resolve_device("cuda:1")


def test_load_weights_names_a_bad_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="weight file not found"):
        load_weights(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match=r"junk\.safetensors: not a readable safetensors file"):
        load_weights(tmp_path / "junk.safetensors")


def _toy(run_dir: Path, *extra: str, digest: Path) -> list[str]:
    return [
        sys.executable,
        str(TOY_SCRIPT),
        "--run-dir",
        str(run_dir),
        "--steps",
        "60",
        "--digest-dir",
        str(digest),
        *extra,
    ]


def test_sigkill_mid_run_then_resume_matches_an_uninterrupted_run(tmp_path: Path) -> None:
    reference = subprocess.Popen(_toy(tmp_path / "ref", digest=tmp_path / "ref_digest"))  # runs alongside
    killed_dir = tmp_path / "killed"
    proc = subprocess.Popen(_toy(killed_dir, "--step-delay", "0.05", digest=tmp_path / "unused"))
    try:
        pointer = killed_dir / "checkpoints" / "latest.json"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if json.loads(pointer.read_text())["step"] >= 20:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.01)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        assert reference.wait(timeout=120) == 0
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"

    subprocess.run(_toy(killed_dir, "--resume", digest=tmp_path / "resumed_digest"), check=True, timeout=120)
    ref = json.loads((tmp_path / "ref_digest" / "rank0.json").read_text())
    resumed = json.loads((tmp_path / "resumed_digest" / "rank0.json").read_text())
    assert 20 <= resumed["resumed_from"] < 60
    assert resumed["model_sha256"] == ref["model_sha256"]
    assert resumed["ema_sha256"] == ref["ema_sha256"]
    assert [r["step"] for r in rows(killed_dir)] == list(range(5, 61, 5))
