"""`torchrun --nproc-per-node 2 fodmp train-teacher` on CPU (gloo): one policy, identical weights on both ranks."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

from safetensors.torch import load_file

from conftest import REPO
from fodmp_cli.cli import main

RECIPE = str(REPO / "recipes" / "metaworld-reach-tiny.yaml")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_data_parallel_teacher(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["collect", RECIPE, "--out", "data.zarr", "--quiet"]) == 0
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if Path("/sys/class/net/lo").exists():
        env["GLOO_SOCKET_IFNAME"] = "lo"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node=2",
        "--master-addr=127.0.0.1",
        f"--master-port={free_port()}",
        "-m",
        "fodmp_cli",
        "train-teacher",
        RECIPE,
        "--data",
        "data.zarr",
        "--out",
        "ddp",
        "--steps",
        "12",
        "--quiet",
        "--json",
        "--set",
        "teacher.checkpoint_every=6",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads(result.stdout)  # only rank 0 prints
    assert summary["world_size"] == 2 and summary["steps"] == 12
    policy = load_file("ddp/policy.safetensors")
    ema = load_file("ddp/model.safetensors")
    assert any(k.startswith("model.net.") for k in policy)
    for name, tensor in ema.items():
        assert (policy[f"model.{name}"] == tensor).all()
    assert main(["eval", "ddp", "--episodes", "1", "--quiet"]) == 0
