"""Memory of a policy node under a long stream of malformed requests: ``fodmp serve`` in a subprocess on loopback,
rounds of bad frames (each kind the wire format refuses, plus random and mutated ones, plus some good requests),
the node's resident memory (``VmRSS``) after each round.

    python benchmarks/serve_soak.py [--model FILE] [--rounds 12] [--per-round 400] \
        --out benchmarks/results/serve-soak.json

Memory is bounded when, after the first rounds have paid for the allocator's pools and caches, more rounds add
nothing that grows with the number of requests: ``growth_after_warmup_mib`` (last round minus the round after
warm-up) stays within a few MiB however many rounds run. Without ``--model`` the tiny MetaWorld reach student is
trained first (~20 s).
"""

from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))  # siblings: serve.py, wire_client.py
from serve import free_port, tiny_student
from wire_client import client_config, frame

KEY = "soak/policy"
WARMUP_ROUNDS = 2


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def malformed(rng: np.random.Generator, obs_shape: tuple[int, int], dof: int) -> list[bytes]:
    """One of each kind of bad request, and a few good ones; random parts differ from call to call."""
    good = {"type": "plan_request", "request_id": int(rng.integers(2**40)), "client_time": 1.0}
    arrays = [("obs", rng.normal(size=obs_shape)), ("y0", rng.normal(size=dof)), ("dy0", rng.normal(size=dof))]
    valid = frame(good, arrays)
    flipped = bytearray(valid)
    for i in rng.integers(len(valid), size=6):
        flipped[i] = int(rng.integers(256))
    return [
        frame('{"x":' + "[" * 60000, []),
        frame(f'{{"type":"plan_request","request_id":{"9" * 5000},"client_time":1,"arrays":[]}}', []),
        frame({**good, "seed": 7.0}, arrays),
        frame(good, arrays, version=2),
        frame(good, [("obs", np.full(obs_shape, np.nan)), *arrays[1:]]),
        frame(good, [("obs", np.full(obs_shape, 3e38)), *arrays[1:]]),
        frame(good, [("obs", rng.normal(size=(obs_shape[0] + 1, obs_shape[1]))), *arrays[1:]]),
        valid + b"\x00" * (1 << 20),
        rng.bytes(int(rng.integers(1, 4000))),
        b"FDMP" + rng.bytes(int(rng.integers(0, 4000))),
        bytes(flipped),
        valid,
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, help="policy file (default: train the tiny reach student)")
    parser.add_argument("--rounds", type=int, default=12)
    parser.add_argument("--per-round", type=int, default=400, help="requests per round")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    import zenoh  # here, not at the top: --help needs no transport

    scratch = tempfile.TemporaryDirectory(prefix="fodmp-soak-")
    model = args.model or tiny_student(Path(scratch.name))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    command = [sys.executable, "-m", "fodmp_cli", "serve", str(model), "--zenoh", "--listen", endpoint, "--key", KEY]
    proc = subprocess.Popen(
        [*command, "--log-every", "1000000"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    ready = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if "listening on" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    result: dict[str, Any] = {"model": str(model), "rounds": args.rounds, "per_round": args.per_round}
    try:
        if not ready.wait(120):
            raise RuntimeError("fodmp serve did not start")
        with zenoh.open(client_config(endpoint)) as session:
            info = json.loads(next(iter(session.get(f"{KEY}/info", timeout=10))).ok.payload.to_bytes())
            obs_shape, dof = tuple(info["obs_shape"]), int(info["dof"])
            rng = np.random.default_rng(0)
            codes: dict[str, int] = {}
            unanswered = 0
            rss = [rss_mib(proc.pid)]
            started = time.monotonic()
            for _ in range(args.rounds):
                sent = 0
                while sent < args.per_round:
                    for payload in malformed(rng, obs_shape, dof):
                        replies = list(session.get(f"{KEY}/plan", payload=payload, timeout=10))
                        if len(replies) != 1:
                            unanswered += 1
                            continue
                        reply = replies[0]
                        body = reply.ok.payload.to_bytes() if reply.ok is not None else reply.err.payload.to_bytes()
                        n = struct.unpack_from("<I", body, 8)[0]
                        header = json.loads(body[12 : 12 + n])
                        code = header.get("code") or header["type"]
                        codes[code] = codes.get(code, 0) + 1
                        sent += 1
                rss.append(rss_mib(proc.pid))
            seconds = time.monotonic() - started
        result.update(
            requests=sum(codes.values()) + unanswered,
            unanswered=unanswered,
            codes=dict(sorted(codes.items())),
            seconds=round(seconds, 1),
            node_alive=proc.poll() is None,
            rss_mib_after_start=round(rss[0], 1),
            rss_mib_per_round=[round(r, 1) for r in rss[1:]],
            growth_mib=round(rss[-1] - rss[0], 1),
            growth_after_warmup_mib=round(rss[-1] - rss[min(WARMUP_ROUNDS, len(rss) - 1)], 1),
        )
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        scratch.cleanup()
    text = json.dumps(result, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
