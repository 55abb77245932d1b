"""Catch expert quality, the slack each level leaves, and env speed.

    python benchmarks/catch_expert.py [--episodes 100] [--mixed 150] [--seed 0] [--delays 20,60,100,140,180]
        [--no-tolerance] [--out benchmarks/results/catch-expert.json]

For each level (easy, medium, hard) the expert runs ``--episodes`` throws, seeds ``seed .. seed + N - 1``
with ``difficulty`` set to the level, through the plugin's own env (``fodmp/Catch-v0``, 100 steps, ending
at the catch). Reported per level:

* success with a Wilson 95 % interval, mean episode score, failure kinds, steps to the catch;
* the slack of the throws drawn (``info["throw"]``): ``slack``, REFERENCE section 11's flight time
  minus the rest-to-rest move time to the interception point, and ``reach_slack``, the flight time
  minus the time to get the ball inside the net's capture radius without stopping;
* the expert's *latency tolerance* per throw: the largest delay (a whole number of 20 ms control
  steps, found by bisection) of the ball estimate the expert can be given and still catch; this is
  the slack a slow policy actually has (``--no-tolerance`` skips it);
* success when the expert sees the ball estimate ``--delays`` ms late (rounded to control steps), and
  the success of a net that never moves (what a level gives away for free).

``--mixed`` more episodes run on ``difficulty: mixed`` (what recipes/catch.yaml collects from), seeds
from ``seed``. Env speed: ``env.step`` alone (timed inside the expert episodes) and whole episodes with
the expert, by wall clock. Prints one JSON object and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from fodmp_catch import LEVEL_NAMES, CatchConfig, CatchPlugin
from fodmp_catch.config import LEVELS

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "catch-expert.json"
MAX_DELAY_STEPS = 50  # 1 s: beyond every throw's slack


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


class Runner:
    """One env and expert for a config; runs episodes with an optional delay of the ball estimate."""

    def __init__(self, config: CatchConfig) -> None:
        self.plugin = CatchPlugin(config)
        self.env = self.plugin.make_env()
        self.expert = self.plugin.make_expert()
        self.step_s = 0.0
        self.expert_s = 0.0
        self.steps = 0

    def episode(self, seed: int, delay_steps: int = 0, timed: bool = False) -> dict[str, Any]:
        obs, info = self.env.reset(seed=seed)
        self.expert.reset(self.env, seed)
        history = collections.deque([obs.copy()] * (delay_steps + 1), maxlen=delay_steps + 1)
        best, steps, terminated, truncated = self.plugin.score(info), 0, False, False
        while not (terminated or truncated):
            seen = obs
            if delay_steps:
                seen = obs.copy()
                seen[0:6], seen[12] = history[0][0:6], history[0][12]
            t0 = time.perf_counter()
            action = self.expert.act(seen, info, self.env)
            t1 = time.perf_counter()
            obs, _, terminated, truncated, info = self.env.step(action)
            t2 = time.perf_counter()
            if timed:
                self.expert_s += t1 - t0
                self.step_s += t2 - t1
                self.steps += 1
            history.append(obs)
            best = max(best, self.plugin.score(info))
            steps += 1
        return {
            "seed": seed,
            "success": bool(info["is_success"]),
            "failure": info["failure"] if not info["is_success"] else None,
            "truncated": bool(truncated and not info["is_success"]),
            "score": best,
            "steps": steps,
            "throw": info["throw"],
        }

    def still_net(self, seed: int) -> bool:
        """Whether a net that never moves catches the throw (how much the level asks of a policy at all)."""
        _, info = self.env.reset(seed=seed)
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, info = self.env.step(np.zeros(3))
        return bool(info["is_success"])

    def tolerance_steps(self, seed: int) -> int:
        """Largest delay (control steps) of the ball estimate with which the expert still catches; -1 if
        it misses even without delay. Bisection: assumes more delay never helps."""
        if not self.episode(seed)["success"]:
            return -1
        low, high = 0, MAX_DELAY_STEPS + 1  # low catches; high is taken to miss
        while high - low > 1:
            middle = (low + high) // 2
            if self.episode(seed, middle)["success"]:
                low = middle
            else:
                high = middle
        return low

    def close(self) -> None:
        self.env.close()


def _distribution(values: list[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=np.float64)
    percentiles = np.percentile(array, [0, 10, 25, 50, 75, 90, 100])
    keys = ("min", "p10", "p25", "median", "p75", "p90", "max")
    return {"mean": float(array.mean()), **{k: float(v) for k, v in zip(keys, percentiles, strict=True)}}


def level_report(
    level: str, episodes: int, seed: int, delays_ms: list[int], tolerance: bool, runner: Runner
) -> dict[str, Any]:
    dt = runner.plugin.config.control_dt
    started = time.perf_counter()
    results = [runner.episode(seed + i, timed=True) for i in range(episodes)]
    wall = time.perf_counter() - started
    successes = sum(r["success"] for r in results)
    failures = collections.Counter(
        ("truncated" if r["truncated"] else r["failure"]) for r in results if not r["success"]
    )
    report: dict[str, Any] = {
        "level": level,
        "offset_range_m": list(LEVELS[level].offset) if level in LEVELS else None,
        "flight_time_range_s": list(LEVELS[level].flight_time) if level in LEVELS else None,
        "episodes": episodes,
        "seeds": [seed, seed + episodes - 1],
        "success_rate": successes / episodes,
        "success_wilson95": list(wilson(successes, episodes)),
        "score_mean": float(np.mean([r["score"] for r in results])),
        "failures": dict(failures),
        "failed_seeds": [r["seed"] for r in results if not r["success"]],
        "steps_to_catch_mean": float(np.mean([r["steps"] for r in results if r["success"]])) if successes else None,
        "still_net_success_rate": sum(runner.still_net(seed + i) for i in range(episodes)) / episodes,
        "slack_s": _distribution([r["throw"]["slack"] for r in results]),
        "reach_slack_s": _distribution([r["throw"]["reach_slack"] for r in results]),
        "wall_s": wall,
    }
    if delays_ms:
        sweep = {}
        for delay in delays_ms:
            steps = round(delay / 1000 / dt)
            caught = sum(runner.episode(seed + i, steps)["success"] for i in range(episodes))
            sweep[f"{round(steps * dt * 1000)}ms"] = {
                "success_rate": caught / episodes,
                "success_wilson95": list(wilson(caught, episodes)),
            }
        report["success_with_ball_estimate_delayed"] = sweep
    if tolerance:
        tolerated = [runner.tolerance_steps(seed + i) for i in range(episodes)]
        caught = [t for t in tolerated if t >= 0]
        report["latency_tolerance_s"] = _distribution([t * dt for t in caught]) if caught else None
        report["latency_tolerance_note"] = (
            "per caught throw: the largest whole number of control steps the ball estimate can be delayed by "
            "with the expert still catching (bisection, capped at 1 s)"
        )
        slack = np.array([r["throw"]["reach_slack"] for r, t in zip(results, tolerated, strict=True) if t >= 0])
        if len(caught) > 2 and np.std(caught) > 0 and np.std(slack) > 0:
            report["latency_tolerance_vs_reach_slack_corr"] = float(np.corrcoef(slack, caught)[0, 1])
    print(
        f"{level:>6}: success {successes}/{episodes} ({successes / episodes:.0%}, 95% CI "
        f"{report['success_wilson95'][0]:.0%}-{report['success_wilson95'][1]:.0%}), score {report['score_mean']:.3f}, "
        f"slack median {report['slack_s']['median'] * 1000:.0f} ms, reach slack median "
        f"{report['reach_slack_s']['median'] * 1000:.0f} ms"
        + (
            f", tolerance median {report['latency_tolerance_s']['median'] * 1000:.0f} ms"
            if tolerance and report.get("latency_tolerance_s")
            else ""
        ),
        file=sys.stderr,
        flush=True,
    )
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="throws per level")
    parser.add_argument("--mixed", type=int, default=150, help="throws on difficulty mixed (0: skip)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--delays", default="20,60,100,140,180", help="ms, comma separated ('' for none)")
    parser.add_argument("--no-tolerance", action="store_true", help="skip the per-throw latency tolerance")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    if args.episodes < 1 or args.mixed < 0:
        parser.error("--episodes must be at least 1 and --mixed at least 0")
    try:
        delays = [int(d) for d in args.delays.split(",") if d.strip()]
    except ValueError:
        parser.error(f"--delays must be comma-separated whole milliseconds, got {args.delays!r}")
    levels: dict[str, Any] = {}
    step_s = expert_s = 0.0
    steps = 0
    episode_wall = 0.0
    for level in LEVEL_NAMES:
        runner = Runner(CatchConfig(difficulty=level))
        levels[level] = level_report(level, args.episodes, args.seed, delays, not args.no_tolerance, runner)
        step_s, expert_s, steps = step_s + runner.step_s, expert_s + runner.expert_s, steps + runner.steps
        episode_wall += levels[level]["wall_s"]
        runner.close()
    result: dict[str, Any] = {
        "benchmark": "catch_expert",
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
        "config": CatchConfig().model_dump(mode="json"),
        "success_definition": CatchPlugin(CatchConfig()).spec().metadata["success_definition"],
        "goals": {"easy": 0.95, "hard": 0.85},
        "levels": levels,
    }
    if args.mixed:
        runner = Runner(CatchConfig(difficulty="mixed"))
        result["mixed"] = level_report("mixed", args.mixed, args.seed, [], False, runner)
        runner.close()
    result["env_speed"] = {
        "env_step_per_s": steps / step_s,
        "expert_act_per_s": steps / expert_s,
        "episode_steps_per_s_with_expert": steps / episode_wall,
        "steps_timed": steps,
        "note": "wall clock on a shared machine; env.step = 10 MuJoCo substeps of 2 ms plus the limiter",
    }
    result["load_average_1min_at_end"] = os.getloadavg()[0]
    text = json.dumps(result, indent=2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(args.out.suffix + ".tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(args.out)
    print(text)


if __name__ == "__main__":
    main()
