"""Decode latency of the prodmp and bspline decoders against mp-pytorch 0.1.4 on the same inputs.

For 7 DoF, 16 and 100 time steps, batch 1 and 256, in float32 under ``torch.no_grad()`` (inference):
the median wall time of one decode after warm-up (best of a few rounds), ours and mp-pytorch's (``update_inputs`` +
``get_traj_pos`` + ``get_traj_vel``, with its tables built beforehand, as ours are). mp-pytorch has no
B-spline primitive; the bspline rows report ours, with mp-pytorch's ProMP (also linear in its weights,
but without boundary conditions) as a labelled reference only.

    python benchmarks/decoders.py --repeats 200 --rounds 3 --threads 1

Prints one JSON object and writes it to ``--out`` (default ``benchmarks/results/decoders.json``).
On a machine shared with other work, ``--threads 1`` gives steadier figures: two BLAS threads
competing with outside load can stall on each other for milliseconds.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path

import torch

from fodmp_cli.api import Decoder, TimeGrid
from fodmp_cli.registry import load_decoder

DOF = 7
NUM_BASIS = 10
GRIDS = {16: TimeGrid(dt=0.1, steps=16), 100: TimeGrid(dt=0.01, steps=100)}
BATCHES = (1, 256)
DTYPE = torch.float32
WARMUP = 5
MIN_SAMPLES = 15


def interleaved_median_us(
    calls: dict[str, Callable[[], object]], repeats: int, rounds: int, budget_s: float
) -> tuple[dict[str, float], int]:
    """Per callable, the lowest over ``rounds`` of the median microseconds per call in a round.

    Calls are timed in alternation so that a machine shared with other work slows all of them alike,
    and the best round's median discards rounds spoiled by a burst of outside load. A round stops early,
    after at least MIN_SAMPLES calls each, once it has used ``budget_s / rounds`` seconds.
    """
    for _ in range(WARMUP):
        for call in calls.values():
            call()
    best = {label: float("inf") for label in calls}
    timed = 0
    for _ in range(rounds):
        samples: dict[str, list[float]] = {label: [] for label in calls}
        began = time.perf_counter()
        for done in range(repeats):
            if done >= MIN_SAMPLES and time.perf_counter() - began > budget_s / rounds:
                break
            for label, call in calls.items():
                start = time.perf_counter()
                call()
                samples[label].append(time.perf_counter() - start)
        timed += len(samples[next(iter(calls))])
        for label, values in samples.items():
            best[label] = min(best[label], statistics.median(values) * 1e6)
    return {label: round(value, 1) for label, value in best.items()}, timed


def mp_pytorch_call(mp_type: str, grid: TimeGrid, params, y0, dy0) -> Callable[[], object]:
    from mp_pytorch.mp import MPFactory  # a test extra; imported only when benchmarking against it

    mp_args = dict(num_basis=NUM_BASIS, basis_bandwidth_factor=3.0, num_basis_outside=0, weights_scale=1.0)
    if mp_type == "prodmp":
        mp_args.update(alpha=25.0, alpha_phase=2.0, dt=0.01, goal_scale=1.0, relative_goal=True)
        mp_args.update(auto_scale_basis=False, disable_goal=False)
    mp = MPFactory.init_mp(mp_type=mp_type, num_dof=DOF, tau=grid.duration, dtype=DTYPE, mp_args=mp_args)
    batch = params.shape[0]
    times = grid.times(DTYPE).expand(batch, -1)
    init_time = torch.zeros(batch, dtype=DTYPE)

    def call() -> object:
        mp.update_inputs(times=times, params=params, init_time=init_time, init_pos=y0, init_vel=dy0)
        return mp.get_traj_pos(), mp.get_traj_vel()

    return call


def case(name: str, grid: TimeGrid, batch: int, repeats: int, rounds: int, budget_s: float) -> dict[str, object]:
    cls = load_decoder(name)
    decoder: Decoder = cls(cls.Config(num_basis=NUM_BASIS), grid, DOF).to(DTYPE)
    gen = torch.Generator().manual_seed(0)
    params = torch.randn(batch, decoder.num_params, generator=gen, dtype=DTYPE)
    y0, dy0 = torch.randn(batch, DOF, generator=gen, dtype=DTYPE), torch.randn(batch, DOF, generator=gen, dtype=DTYPE)
    calls: dict[str, Callable[[], object]] = {"ours_us": lambda: decoder.decode(params, y0, dy0)}
    if name == "prodmp":
        calls["mp_pytorch_us"] = mp_pytorch_call("prodmp", grid, params, y0, dy0)
    else:  # ProMP takes the weights without the goal column
        weights = params.reshape(batch, DOF, -1)[..., :NUM_BASIS].reshape(batch, -1).contiguous()
        calls["reference_promp_us"] = mp_pytorch_call("promp", grid, weights, y0, dy0)
    with torch.no_grad():
        row: dict[str, object] = {"decoder": name, "steps": grid.steps, "batch": batch}
        medians, row["samples"] = interleaved_median_us(calls, repeats, rounds, budget_s)
        row.update(medians)
    if name == "prodmp":
        row["speedup"] = round(row["mp_pytorch_us"] / row["ours_us"], 1)
    else:
        row["mp_pytorch_us"] = None
    return row


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as tmp:
        tmp.write(text)
    os.replace(tmp.name, path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per round (after warm-up)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds per case; the best round's median counts")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "decoders.json")
    parser.add_argument("--budget-s", type=float, default=9.0, help="seconds of timing per case, at most")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    rows = [
        case(name, grid, batch, args.repeats, args.rounds, args.budget_s)
        for name in ("prodmp", "bspline")
        for grid in GRIDS.values()
        for batch in BATCHES
    ]
    result = {
        "benchmark": "decoders",
        "dtype": str(DTYPE).removeprefix("torch."),
        "grad": "torch.no_grad()",
        "dof": DOF,
        "num_basis": NUM_BASIS,
        "repeats": args.repeats,
        "statistic": "microseconds per decode (pos and vel): the lowest round median after warm-up; "
        "samples: timed calls of each, all rounds",
        "rounds": args.rounds,
        "torch": torch.__version__,
        "mp_pytorch": version("mp_pytorch"),
        "load_average_after": os.getloadavg(),
        "torch_threads": torch.get_num_threads(),
        "machine": platform.processor() or platform.machine(),
        "note": "mp-pytorch 0.1.4 offers no B-spline primitive: bspline rows have no mp-pytorch figure; "
        "reference_promp_us is its ProMP (a different trajectory model) for scale only",
        "cases": rows,
    }
    text = json.dumps(result, indent=2)
    write_atomic(args.out, text + "\n")
    print(text)


if __name__ == "__main__":
    main()
