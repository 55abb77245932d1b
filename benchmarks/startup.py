"""Start-up time of the fodmp command line: each command's wall time, run N times in fresh processes.

Each command runs ``--repeats`` times as ``python -m fodmp_cli.cli ...`` in a subprocess (stdout and stderr
discarded), in turns, so a slow stretch of the machine is shared rather than landing on one command; the median
and the spread are printed and written as JSON. Also records whether each command's process imported torch (a
second run with ``-X importtime`` per command), since torch's import is most of what a command pays at start-up.

    python benchmarks/startup.py --dataset runs/metaworld-reach-tiny/data.zarr \
        --model runs/metaworld-reach-tiny/student/policy.safetensors --repeats 5 --out /tmp/startup.json

Commands that need a file (``dataset info``, ``inspect``) are skipped when it is not given or not there.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RECIPE = ROOT / "recipes" / "metaworld-reach-tiny.yaml"


def commands(recipe: Path, dataset: Path | None, model: Path | None) -> tuple[dict[str, list[str]], list[str]]:
    """The commands to time, by label, and notes on those skipped."""
    wanted: dict[str, list[str] | None] = {
        "--help": ["--help"],
        "plugins": ["plugins"],
        "validate": ["validate", str(recipe)],
        "dataset info": None if dataset is None else ["dataset", "info", str(dataset)],
        "inspect": None if model is None else ["inspect", str(model)],
        "report --help": ["report", "--help"],
    }
    skipped = []
    chosen = {}
    for label, argv in wanted.items():
        missing = next((Path(a) for a in (argv or [])[1:] if a.endswith((".zarr", ".safetensors", ".yaml"))), None)
        if argv is None:
            skipped.append(f"{label}: no file given")
        elif missing is not None and not missing.exists():
            skipped.append(f"{label}: {missing} does not exist")
        else:
            chosen[label] = argv
    return chosen, skipped


def run_once(argv: list[str], env: dict[str, str]) -> tuple[float, int]:
    started = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "fodmp_cli.cli", *argv],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=False,
    )
    return time.perf_counter() - started, done.returncode


def imports_torch(argv: list[str], env: dict[str, str]) -> bool:
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "fodmp_cli.cli", *argv],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        check=False,
    )
    return any(line.rsplit("|", 1)[-1].strip() == "torch" for line in done.stderr.splitlines())


def measure(chosen: dict[str, list[str]], repeats: int) -> dict[str, dict]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    times: dict[str, list[float]] = {label: [] for label in chosen}
    codes: dict[str, set[int]] = {label: set() for label in chosen}
    for _ in range(repeats):
        for label, argv in chosen.items():
            seconds, code = run_once(argv, env)
            times[label].append(seconds)
            codes[label].add(code)
    return {
        label: {
            "argv": chosen[label],
            "median_s": statistics.median(times[label]),
            "min_s": min(times[label]),
            "max_s": max(times[label]),
            "runs_s": times[label],
            "exit_codes": sorted(codes[label]),
            "imports_torch": imports_torch(chosen[label], env),
        }
        for label in chosen
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--recipe", type=Path, default=DEFAULT_RECIPE, help="recipe for validate")
    parser.add_argument("--dataset", type=Path, help="a zarr dataset for dataset info")
    parser.add_argument("--model", type=Path, help="a policy or model .safetensors file for inspect")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "startup.json")
    args = parser.parse_args()
    chosen, skipped = commands(args.recipe, args.dataset, args.model)
    results = measure(chosen, args.repeats)
    document = {
        "python": sys.version.split()[0],
        "cpus": os.cpu_count(),
        "load_average_at_end": list(os.getloadavg()),
        "repeats": args.repeats,
        "commands": results,
        "skipped": skipped,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=2) + "\n")
    print(json.dumps(document, indent=2))
    print("\n| command | median s | min s | max s | imports torch |\n|---|---|---|---|---|")
    for label, row in results.items():
        torch_flag = "yes" if row["imports_torch"] else "no"
        print(f"| {label} | {row['median_s']:.2f} | {row['min_s']:.2f} | {row['max_s']:.2f} | {torch_flag} |")
    for note in skipped:
        print(f"skipped {note}")


if __name__ == "__main__":
    main()
