"""Throughput of the training loop (samples/s, global) on the tests' toy task: 1 process vs 2 under torchrun.

    python benchmarks/train_throughput.py [--steps 300] [--configs 32x32,256x256]

Each configuration ``BATCHxHIDDEN`` runs the toy MLP regression of ``tests/fixtures/toy_training.py`` as
(a) one process with one thread, (b) one process with two threads, (c) two torchrun processes (gloo) with
one thread each. The figure is the loop's own ``samples_per_second`` (global batch * steps / wall time of
the steps, the final checkpoint included). Prints one JSON object and writes it to
``benchmarks/results/train_throughput.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
TOY = ROOT / "tests" / "fixtures" / "toy_training.py"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(batch: int, hidden: int, steps: int, processes: int, threads: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        args = [
            str(TOY),
            "--run-dir",
            f"{tmp}/run",
            "--digest-dir",
            f"{tmp}/digest",
            "--steps",
            str(steps),
            "--batch-size",
            str(batch),
            "--hidden",
            str(hidden),
            "--checkpoint-every",
            str(steps),
            "--log-every",
            "50",
            "--threads",
            str(threads),
        ]
        env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
        if processes == 1:
            cmd = [sys.executable, *args]
        else:
            env["GLOO_SOCKET_IFNAME"] = "lo"
            cmd = [
                sys.executable,
                "-m",
                "torch.distributed.run",
                "--nproc-per-node",
                str(processes),
                "--master-addr",
                "127.0.0.1",
                "--master-port",
                str(_free_port()),
                *args,
            ]
        subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=600)
        return json.loads(Path(tmp, "digest", "rank0.json").read_text())["samples_per_second"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--configs", default="32x32,256x256", help="comma-separated BATCHxHIDDEN")
    args = parser.parse_args()
    results = []
    for config in args.configs.split(","):
        batch, hidden = (int(v) for v in config.split("x"))
        for processes, threads in ((1, 1), (1, 2), (2, 1)):
            results.append(
                {
                    "batch_size": batch,
                    "hidden": hidden,
                    "processes": processes,
                    "threads_per_process": threads,
                    "samples_per_second": round(measure(batch, hidden, args.steps, processes, threads), 1),
                }
            )
    report = {
        "benchmark": "train_throughput",
        "steps": args.steps,
        "torch": torch.__version__,
        "cpu_count": os.cpu_count(),
        "results": results,
    }
    out = ROOT / "benchmarks" / "results" / "train_throughput.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
