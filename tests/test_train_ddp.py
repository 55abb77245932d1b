"""Data-parallel training under torchrun: 2 CPU processes (gloo, loopback only)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from safetensors.torch import load_file

from fixtures.toy_training import tensors_digest

TOY_SCRIPT = Path(__file__).parent / "fixtures" / "toy_training.py"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(run_dir: Path, digest_dir: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    # faulthandler: should a rank still die of a signal, its Python stack is in the failure's stderr
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONFAULTHANDLER": "1"}
    if Path("/sys/class/net/lo").exists():
        env["GLOO_SOCKET_IFNAME"] = "lo"  # keep gloo's sockets on loopback whatever the hostname resolves to
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-addr",
        "127.0.0.1",
        "--master-port",
        str(free_port()),
        str(TOY_SCRIPT),
        "--run-dir",
        str(run_dir),
        "--steps",
        "40",
        "--digest-dir",
        str(digest_dir),
        "--log-every",
        "7",
        *extra,
    ]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)


def metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def digests(directory: Path) -> list[dict]:
    return [json.loads((directory / f"rank{r}.json").read_text()) for r in range(2)]


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict]]:
    root = tmp_path_factory.mktemp("ddp")
    proc = torchrun(root / "run", root / "digest")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root / "run", digests(root / "digest")


def test_two_processes_train_identical_replicas_and_rank0_writes_one_set_of_files(
    ddp_run: tuple[Path, list[dict]],
) -> None:
    run_dir, (rank0, rank1) = ddp_run
    assert rank0["world_size"] == rank1["world_size"] == 2
    assert rank0["model_sha256"] == rank1["model_sha256"]
    assert rank0["ema_sha256"] == rank1["ema_sha256"]
    assert rank0["final_loss"] == rank1["final_loss"]  # the logged loss is the mean over ranks
    assert tensors_digest(load_file(str(run_dir / "model.safetensors"))) == rank0["ema_sha256"]
    assert tensors_digest(load_file(str(run_dir / "model_raw.safetensors"))) == rank0["model_sha256"]

    ckpt = run_dir / "checkpoints"
    assert sorted(p.name for p in ckpt.iterdir()) == [
        "latest.json",
        "step_00000030.json",
        "step_00000030.safetensors",
        "step_00000040.json",
        "step_00000040.safetensors",
    ]
    meta = json.loads((ckpt / "step_00000040.json").read_text())
    assert meta["world_size"] == 2 and len(meta["ranks"]) == 2
    tensors = load_file(str(ckpt / "step_00000040.safetensors"))
    # each rank's own streams were gathered: seeded seed + rank, so they differ
    assert not (tensors["rng.0.batch_generator"] == tensors["rng.1.batch_generator"]).all()
    assert not (tensors["rng.0.torch_cpu"] == tensors["rng.1.torch_cpu"]).all()

    rows = metrics(run_dir)
    assert [r["step"] for r in rows] == [7, 14, 21, 28, 35, 40]
    assert rows[-1]["loss"] < 0.5 * rows[0]["loss"]
    assert rows[-1]["samples_per_second"] == pytest.approx(rows[-1]["steps_per_second"] * 32)  # global batch


def test_two_process_resume_after_a_crash_matches_the_uninterrupted_run(
    tmp_path: Path, ddp_run: tuple[Path, list[dict]]
) -> None:
    run_dir = tmp_path / "run"
    crashed = torchrun(run_dir, tmp_path / "unused", "--crash-at-step", "25")
    assert crashed.returncode != 0
    assert json.loads((run_dir / "checkpoints" / "latest.json").read_text())["step"] == 20

    resumed = torchrun(run_dir, tmp_path / "digest", "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    for got, want in zip(digests(tmp_path / "digest"), ddp_run[1], strict=True):
        assert got["resumed_from"] == 20
        assert got["model_sha256"] == want["model_sha256"]
        assert got["ema_sha256"] == want["ema_sha256"]
    # the step-20 checkpoint fell inside a logging window: every rank's partial sums were restored
    losses = [(r["step"], r["loss"], r["grad_norm"]) for r in metrics(run_dir)]
    assert losses == [(r["step"], r["loss"], r["grad_norm"]) for r in metrics(ddp_run[0])]
