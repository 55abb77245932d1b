"""Push-T expert quality and speed: success over seeded episodes, time spent planning, env speed.

    python benchmarks/pusht_expert.py --episodes 100 --seed 0 [--out benchmarks/results/pusht_expert.json]

Episode ``i`` uses seed ``seed + i`` (Diffusion Policy's reset distribution for that seed) and runs
through the plugin's own env (300 steps, ending at success as the original does). Prints one JSON
object and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from fodmp_cli.registry import load_env


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def _smoothness(actions: np.ndarray) -> tuple[float, float, int]:
    """Largest per-step target change, largest change of that change (px), and direction reversals."""
    if len(actions) < 3:
        return 0.0, 0.0, 0
    step = np.diff(actions, axis=0)
    length = np.linalg.norm(step, axis=1)
    accel = np.linalg.norm(np.diff(step, axis=0), axis=1)
    moving = (length[1:] > 2.0) & (length[:-1] > 2.0)
    cosine = (step[1:] * step[:-1]).sum(axis=1) / np.maximum(length[1:] * length[:-1], 1e-9)
    return float(length.max()), float(accel.max()), int(((cosine < -0.5) & moving).sum())


def run_episodes(episodes: int, seed: int) -> dict[str, object]:
    cls = load_env("pusht")
    plugin = cls(cls.Config(obs_mode="keypoints"))
    env, expert = plugin.make_env(), plugin.make_expert()
    per_episode = []
    for i in range(episodes):
        episode_seed = seed + i
        obs, info = env.reset(seed=episode_seed)
        expert.reset(env, episode_seed)
        expert_s, expert_cpu_s, steps, success_step, best = 0.0, 0.0, 0, -1, plugin.score(info)
        actions = [np.asarray(info["agent_pos"], dtype=np.float64)]
        done = False
        while not done:
            t0, c0 = time.perf_counter(), time.process_time()
            action = expert.act(obs, info, env)
            expert_s += time.perf_counter() - t0
            expert_cpu_s += time.process_time() - c0
            actions.append(np.asarray(action, dtype=np.float64))
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            best = max(best, plugin.score(info))
            if success_step < 0 and plugin.is_success(info):
                success_step = steps
            done = terminated or truncated
        max_step, max_accel, reversals = _smoothness(np.array(actions))
        per_episode.append(
            {
                "seed": episode_seed,
                "success": success_step > 0,
                "steps_to_success": success_step if success_step > 0 else None,
                "score": best,
                "final_coverage": float(info["coverage"]),
                "expert_s": expert_s,
                "expert_cpu_s": expert_cpu_s,
                "max_target_step_px": max_step,
                "max_target_accel_px": max_accel,
                "reversals": reversals,
            }
        )
        print(
            f"episode {i + 1}/{episodes} seed {episode_seed}: success={success_step > 0} "
            f"steps={steps} expert {expert_s:.2f}s",
            file=sys.stderr,
            flush=True,
        )
    env.close()
    successes = sum(e["success"] for e in per_episode)
    low, high = wilson(successes, episodes)
    expert_times = [e["expert_s"] for e in per_episode]
    expert_cpu = [e["expert_cpu_s"] for e in per_episode]
    success_steps = [e["steps_to_success"] for e in per_episode if e["success"]]
    return {
        "episodes": episodes,
        "seeds": [seed, seed + episodes - 1],
        "success_definition": "coverage > 0.95 at any step within 300 steps",
        "success_rate": successes / episodes,
        "success_wilson95": [low, high],
        "score_mean_max_reward": float(np.mean([e["score"] for e in per_episode])),
        "steps_to_success_mean": float(np.mean(success_steps)) if success_steps else None,
        "steps_to_success_max": max(success_steps) if success_steps else None,
        "expert_s_per_episode": {
            "mean": statistics.fmean(expert_times),
            "median": statistics.median(expert_times),
            "max": max(expert_times),
        },
        # CPU seconds of this process: the honest figure when other jobs share the machine's cores
        "expert_cpu_s_per_episode": {
            "mean": statistics.fmean(expert_cpu),
            "median": statistics.median(expert_cpu),
            "max": max(expert_cpu),
        },
        "max_target_step_px": max(e["max_target_step_px"] for e in per_episode),
        "max_target_accel_px": max(e["max_target_accel_px"] for e in per_episode),
        "reversals_per_episode_mean": float(np.mean([e["reversals"] for e in per_episode])),
        "failed_seeds": [e["seed"] for e in per_episode if not e["success"]],
        "per_episode": per_episode,
    }


def env_steps_per_second(steps: int = 3000, seed: int = 0) -> dict[str, float]:
    """Random-action env steps per second through the plugin's env (info and coverage included),
    by wall clock and by this process's CPU time."""
    cls = load_env("pusht")
    env = cls(cls.Config(obs_mode="keypoints", max_episode_steps=10**9)).make_env()
    rng = np.random.default_rng(seed)
    actions = rng.uniform(0.0, 512.0, size=(steps, 2))
    env.reset(seed=seed)
    t0, c0 = time.perf_counter(), time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return {"wall": steps / wall, "cpu": steps / max(cpu, 1e-9)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "pusht_expert.json")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    result = {
        "benchmark": "pusht_expert",
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
        **run_episodes(args.episodes, args.seed),
        "env_steps_per_s_random_actions": env_steps_per_second(),
        "load_average_1min_at_end": os.getloadavg()[0],
    }
    text = json.dumps(result, indent=2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(args.out.suffix + ".tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(args.out)
    print(text)


if __name__ == "__main__":
    main()
