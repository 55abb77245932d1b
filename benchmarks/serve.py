"""Policy-node latency and throughput on loopback: ``fodmp serve`` in one process, robot clients in others.

Open loop: each client sends plan requests at a fixed rate (10, 50, 100 per second by default) without
waiting for replies, with 1 and 4 client processes; request-to-reply p50/p99 per configuration, beside the
model compute time the server reports in each reply (``compute_ms``: network + decode at batch 1).
Saturation: closed-loop clients (each keeps ``inflight`` requests outstanding) measure plans/s.

    python benchmarks/serve.py [--model RUN_DIR_OR_FILE] [--seconds 5] --out benchmarks/results/serve.json

Without ``--model`` the tiny MetaWorld reach student is trained first (~20 s). Goals from the issue:
p99 request-to-reply <= model compute (p50) + 2 ms, and >= 500 plans/s for the CPU student.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from fodmp_cli.runtime.metrics import percentile_summary

REPO = Path(__file__).resolve().parents[1]
KEY = "bench/policy"


# ---------------------------------------------------------------------------------------------- client


def client_main(args: argparse.Namespace) -> None:
    """One robot-like client process: prints a JSON object with every latency it measured."""
    import zenoh

    from fodmp_cli.serve import wire

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([args.endpoint]))
    session = zenoh.open(config)
    try:
        info = None
        for _ in range(100):
            replies = [r for r in session.get(f"{KEY}/info", timeout=1.0) if r.ok is not None]
            if replies:
                info = json.loads(replies[0].ok.payload.to_bytes())
                break
            time.sleep(0.05)
        assert info is not None, "no server"
        steps, obs_dim = info["obs_shape"]
        dof = info["dof"]
        rng = np.random.default_rng(args.client_seed)
        payloads = [
            wire.encode_plan_request(
                wire.PlanRequest(
                    i,
                    0.0,
                    rng.normal(size=(steps, obs_dim)).astype(np.float32),
                    rng.normal(size=dof).astype(np.float32),
                    rng.normal(size=dof).astype(np.float32),
                    seed=i,
                )
            )
            for i in range(64)
        ]
        querier = session.declare_querier(f"{KEY}/plan", timeout=5.0)
        lock = threading.Lock()
        latencies: list[float] = []
        computes: list[float] = []
        errors = [0]
        outstanding = threading.Semaphore(args.inflight if args.mode == "closed" else 10_000)
        measuring = [False]

        def send(i: int) -> None:
            outstanding.acquire()  # closed loop: wait for a free slot before the clock starts
            sent = time.perf_counter()
            got = [False]

            def on_reply(reply: Any) -> None:
                arrived = time.perf_counter()
                got[0] = True
                if reply.ok is None:
                    errors[0] += 1
                    return
                decoded = wire.decode_reply(reply.ok.payload.to_bytes())
                if measuring[0]:
                    with lock:
                        latencies.append((arrived - sent) * 1000.0)
                        computes.append(decoded.compute_ms)

            def on_done() -> None:
                if not got[0]:
                    errors[0] += 1
                outstanding.release()

            querier.get(zenoh.handlers.Callback(on_reply, on_done, indirect=False), payload=payloads[i % 64])

        for i in range(30):  # warm-up: connections, allocations, the server's caches
            send(i)
        time.sleep(max(0.0, args.start_at - time.time()))
        measuring[0] = True
        start = time.perf_counter()
        i = 0
        if args.mode == "open":
            period = 1.0 / args.rate
            while (due := start + i * period) < start + args.seconds:
                now = time.perf_counter()
                if due > now:
                    time.sleep(due - now)
                send(i)
                i += 1
        else:
            while time.perf_counter() < start + args.seconds:
                send(i)  # blocks while `inflight` requests are outstanding
                i += 1
        elapsed = time.perf_counter() - start
        for _ in range(args.inflight if args.mode == "closed" else 0):
            outstanding.acquire(timeout=10)
        time.sleep(0.2)
        measuring[0] = False
        print(
            json.dumps(
                {"sent": i, "elapsed": elapsed, "latency_ms": latencies, "compute_ms": computes, "errors": errors[0]}
            )
        )
    finally:
        session.close()


# ---------------------------------------------------------------------------------------------- driver


def tiny_student(root: Path) -> Path:
    recipe = str(REPO / "recipes" / "metaworld-reach-tiny.yaml")
    for stage in (
        ["collect", recipe],
        ["train-teacher", recipe, "--set", "teacher.steps=10"],
        ["distill", recipe, "--set", "distill.steps=10"],
    ):
        subprocess.run(
            [sys.executable, "-m", "fodmp_cli", *stage, "--quiet"], cwd=root, check=True, stdout=subprocess.DEVNULL
        )
    return root / "runs" / "metaworld-reach-tiny" / "student" / "policy.safetensors"


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def run_clients(
    endpoint: str, clients: int, mode: str, seconds: float, rate: float = 0.0, inflight: int = 1
) -> dict[str, Any]:
    start_at = time.time() + 3.0  # every client warmed up and connected before the clock starts
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--client",
                "--endpoint",
                endpoint,
                "--mode",
                mode,
                "--rate",
                str(rate),
                "--seconds",
                str(seconds),
                "--inflight",
                str(inflight),
                "--start-at",
                str(start_at),
                "--client-seed",
                str(k),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        for k in range(clients)
    ]
    results = []
    for proc in procs:
        out, _ = proc.communicate(timeout=seconds + 120)
        if proc.returncode:
            raise RuntimeError(f"client failed with exit code {proc.returncode}")
        results.append(json.loads(out))
    latency = [x for r in results for x in r["latency_ms"]]
    compute = [x for r in results for x in r["compute_ms"]]
    overhead = [a - b for r in results for a, b in zip(r["latency_ms"], r["compute_ms"], strict=True)]
    elapsed = max(r["elapsed"] for r in results)
    row = {
        "clients": clients,
        "mode": mode,
        "replies": len(latency),
        "errors": sum(r["errors"] for r in results),
        "replies_per_s": len(latency) / elapsed,
        "latency_ms": percentile_summary(latency),
        "compute_ms": percentile_summary(compute),
        "overhead_ms": percentile_summary(overhead),
    }
    if mode == "open":
        row.update(rate_per_client=rate, offered_per_s=rate * clients)
        row["p99_within_compute_plus_2ms"] = bool(row["latency_ms"]["p99"] <= row["compute_ms"]["p50"] + 2.0)
    else:
        row["inflight_per_client"] = inflight
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None, help="run directory or policy/model file")
    parser.add_argument("--seconds", type=float, default=5.0, help="measurement time per configuration")
    parser.add_argument("--rates", default="10,50,100", help="open-loop requests/s per client")
    parser.add_argument("--clients", default="1,4", help="client process counts")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "serve.json")
    parser.add_argument("--client", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--mode", default="open", help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, default=10.0, help=argparse.SUPPRESS)
    parser.add_argument("--inflight", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--start-at", type=float, default=0.0, help=argparse.SUPPRESS)
    parser.add_argument("--client-seed", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.client:
        client_main(args)
        return

    scratch = tempfile.TemporaryDirectory(prefix="fodmp-bench-serve-")
    model = args.model or tiny_student(Path(scratch.name))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fodmp_cli",
            "serve",
            str(model),
            "--zenoh",
            "--listen",
            endpoint,
            "--key",
            KEY,
            "--log-every",
            "1000000",
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert server.stderr is not None
        for line in server.stderr:
            if "listening on" in line:
                break
        else:
            raise RuntimeError("fodmp serve did not start")
        threading.Thread(target=server.stderr.read, daemon=True).start()  # keep its pipe drained
        load_before = os.getloadavg()
        open_loop = [
            run_clients(endpoint, clients, "open", args.seconds, rate=float(rate))
            for clients in (int(c) for c in args.clients.split(","))
            for rate in args.rates.split(",")
        ]
        saturation = [
            run_clients(endpoint, clients, "closed", args.seconds, inflight=inflight)
            for clients, inflight in ((1, 1), (4, 1), (1, 8))
        ]
        load_after = os.getloadavg()
    finally:
        server.terminate()
        server.wait(timeout=20)
        scratch.cleanup()
    best = max(row["replies_per_s"] for row in saturation)
    compute_p50 = float(np.median([row["compute_ms"]["p50"] for row in open_loop]))
    result = {
        "benchmark": "serve",
        "model": str(model),
        "transport": f"zenoh peer, loopback {endpoint}, one server process (1 torch thread, one plan worker)",
        "cpus": os.cpu_count(),
        "load_average_before_after": [load_before, load_after],
        "seconds_per_configuration": args.seconds,
        "open_loop": open_loop,
        "saturation": saturation,
        "goals": {
            "p99_within_compute_plus_2ms": {
                "target": "request-to-reply p99 <= model compute p50 + 2 ms",
                "model_compute_p50_ms": compute_p50,
                "met_in": [
                    f"{r['clients']}x{r['rate_per_client']:g}/s" for r in open_loop if r["p99_within_compute_plus_2ms"]
                ],
                "missed_in": [
                    f"{r['clients']}x{r['rate_per_client']:g}/s"
                    for r in open_loop
                    if not r["p99_within_compute_plus_2ms"]
                ],
            },
            "plans_per_s_at_saturation": {"target": 500, "best": best, "met": best >= 500},
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
