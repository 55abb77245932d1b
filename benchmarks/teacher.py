"""Teacher quality and training throughput: MPD (prodmp) and DP (chunk) teachers on the same data and seeds.

    python benchmarks/teacher.py --recipes recipes/metaworld-push.yaml --episodes 50 \
        --out benchmarks/results/teacher.json
    python benchmarks/teacher.py --throughput-only --recipes recipes/metaworld-push.yaml

Throughput is optimizer samples/s of `fodmp train-teacher` for a short run with 1 process and with
`torchrun --nproc-per-node 2` (gloo on CPU), on an already collected dataset.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fodmp_cli.recipe import load_recipe
from fodmp_cli.stages.collect import collect
from fodmp_cli.stages.evaluate import evaluate
from fodmp_cli.stages.runner import run_stage
from fodmp_cli.stages.stamps import stage_keys
from fodmp_cli.stages.teacher import train_teacher


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def throughput(recipe_path: str, data: Path, steps: int, procs: int) -> float:
    out = Path(tempfile.mkdtemp(prefix="fodmp-throughput-"))
    fodmp = [sys.executable, "-m", "fodmp_cli"]
    if procs > 1:
        fodmp = [
            sys.executable,
            "-m",
            "torch.distributed.run",
            f"--nproc-per-node={procs}",
            "--master-addr=127.0.0.1",
            f"--master-port={free_port()}",
            "-m",
            "fodmp_cli",
        ]
    cmd = [
        *fodmp,
        "train-teacher",
        recipe_path,
        "--data",
        str(data),
        "--out",
        str(out / "run"),
        "--steps",
        str(steps),
        "--quiet",
        "--json",
        "--set",
        f"teacher.checkpoint_every={steps}",
    ]
    env = dict(os.environ, OMP_NUM_THREADS=str(max(1, (os.cpu_count() or 2) // procs)))
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800, check=True)
    return float(json.loads(result.stdout)["samples_per_second"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipes", nargs="+", required=True)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--decoders", nargs="+", default=["prodmp", "chunk"])
    parser.add_argument("--throughput-steps", type=int, default=200)
    parser.add_argument("--throughput-only", action="store_true")
    parser.add_argument("--set", action="append")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/teacher.json"))
    args = parser.parse_args()
    rows, speeds = [], {}
    for path in args.recipes:
        base = load_recipe(path, args.set or [])
        data_path = base.path(base.data.path)
        run_stage(
            "collect",
            data_path,
            stage_keys(base)["collect"],
            True,
            lambda resume, r=base: collect(r, resume=resume, quiet=True),
            adopt_unstamped=True,
        )
        speeds[base.name] = {f"{p}_process": throughput(path, data_path, args.throughput_steps, p) for p in (1, 2)}
        if args.throughput_only:
            continue
        for decoder in args.decoders:
            recipe = load_recipe(
                path, [*(args.set or []), f"decoder.name={decoder}", f"teacher.run_dir=runs/{{name}}/teacher-{decoder}"]
            )
            run_dir = recipe.path(recipe.teacher.run_dir)
            t0 = time.time()
            summary, how = run_stage(
                "train-teacher",
                run_dir,
                stage_keys(recipe)["train-teacher"],
                True,
                lambda resume, r=recipe: train_teacher(r, resume=resume, quiet=True),
            )
            report = evaluate(
                run_dir,
                episodes=args.episodes,
                seed=recipe.eval.seed,
                workers=1,
                quiet=True,
                recipe_act=recipe.horizon.act,
            )
            rows.append(
                {
                    "recipe": recipe.name,
                    "method": report["method"],
                    "success_rate": report["success_rate"],
                    "success_ci95": report["success_ci95"],
                    "mean_score": report["mean_score"],
                    "episodes": report["episodes"],
                    "demos": recipe.data.episodes,
                    "train_steps": summary.get("steps"),
                    "train_seconds": summary.get("seconds"),
                    "stage": how,
                    "wall_seconds_this_call": time.time() - t0,
                    "latency_ms": report["latency_ms"],
                    "network_calls_per_plan": report["network_calls_per_plan"],
                    "act_steps": report["act_steps"],
                    "act_steps_override": report["act_steps_override"],  # a reused teacher trained under another act
                }
            )
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    result = {"rows": rows, "throughput_samples_per_second": speeds}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
