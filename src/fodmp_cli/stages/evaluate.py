"""``fodmp eval``: closed-loop rollouts of a policy file, with metrics that can be trusted.

Every report states the success definition, episode count, a Wilson 95% interval, the seed list, the
model's hash and the sampler's network calls per plan; latency is per plan at batch 1 after warm-up
(network plus decode), measured around the call that produces the plan.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from fodmp_cli import registry
from fodmp_cli.artifacts import atomic_write_json, file_sha256
from fodmp_cli.data.plan_inputs import save_plan_inputs
from fodmp_cli.errors import UserError
from fodmp_cli.progress import ProgressBar
from fodmp_cli.reports import override_report_name
from fodmp_cli.runtime.episode import run_episode
from fodmp_cli.runtime.executor import PlanExecutor
from fodmp_cli.runtime.metrics import wilson_interval
from fodmp_cli.runtime.plan_source import InProcessPlanSource
from fodmp_cli.runtime.policy import (
    Policy,
    resolve_act_steps,
    sampler_network_calls,
    sampler_with_steps,
)
from fodmp_cli.runtime.policy_file import read_policy_metadata, resolve_policy_path
from fodmp_cli.threads import set_threads

WARMUP_PLANS = 5


def _rollouts(
    policy_path: str,
    seeds: list[int],
    max_steps: int | None,
    threads: int | None,
    sampler_steps: int | None = None,
    record_inputs: bool = False,
    act_steps: int | None = None,
) -> str:
    """Worker body: JSON in, JSON out (no pickled objects of ours cross process boundaries)."""
    if threads is not None:
        # Batch-1 plans of small networks are fastest, and steadiest under load, on one thread.
        set_threads(threads)
    warnings.filterwarnings("ignore", category=UserWarning)
    policy = Policy.from_file(Path(policy_path), sampler_steps=sampler_steps, act_steps=act_steps)
    env_meta = policy.meta["env"]
    plugin_cls = registry.load_env(env_meta["name"])
    plugin = plugin_cls(plugin_cls.Config.model_validate(env_meta["config"]))
    spec = plugin.spec()
    env = plugin.make_env()
    limit = max_steps or spec.max_episode_steps
    executor = PlanExecutor(
        plugin,
        obs_steps=policy.obs_steps,
        act_steps=policy.act_steps,
        pred_steps=policy.pred_steps,
        dt=policy.dt,
        initial_state=policy.meta["action_mapping"]["initial_state"],
    )
    source = InProcessPlanSource(policy, record_inputs=record_inputs)
    try:
        # Warm-up: first calls pay for allocation and kernel selection; they are not what a robot sees.
        obs, info = env.reset(seed=seeds[0])
        record = plugin.record(obs, info)
        window = np.stack([np.asarray(record[spec.obs_key], dtype=np.float64).reshape(-1)] * policy.obs_steps)
        y0, dy0 = (np.asarray(a, dtype=np.float64) for a in plugin.measured_trajectory_state(record))
        for _ in range(WARMUP_PLANS):
            policy.plan(window, y0, dy0)
        results = [run_episode(env, plugin, executor, source, seed, limit) for seed in seeds]
        for result in results:
            result["planner"] = policy.planner
    finally:
        env.close()
    return json.dumps(results)


def evaluate(
    target: Path,
    episodes: int,
    seed: int,
    workers: int = 1,
    max_steps: int | None = None,
    out: Path | None = None,
    quiet: bool = False,
    sampler_steps: int | None = None,
    record_inputs: Path | None = None,
    act_steps: int | None = None,
    recipe_act: int | None = None,
) -> dict[str, Any]:
    """Roll the policy out on ``episodes`` seeds from ``seed``; ``sampler_steps`` overrides its sampler's step
    count and ``act_steps`` (or a recipe's ``recipe_act``, see :func:`~fodmp_cli.runtime.policy.resolve_act_steps`)
    how many steps of each plan run before a replan (the report then goes to ``RUN_DIR/eval-steps{N}.json``,
    ``eval-act{A}.json`` or ``eval-steps{N}-act{A}.json``, never over the stage's ``eval.json``); ``record_inputs``
    writes every plan's inputs there (see :mod:`fodmp_cli.data.plan_inputs`)."""

    policy_path = resolve_policy_path(target)
    meta = read_policy_metadata(policy_path)
    meta = {**meta, "sampler": sampler_with_steps(meta, sampler_steps)}
    # An out-of-range count is refused here, before any rollout.
    _, act_steps = resolve_act_steps(meta["horizon"], act_steps, recipe_act)
    seeds = [seed + i for i in range(episodes)]
    overlap = sorted(set(seeds) & set(meta.get("dataset_seeds", [])))
    if overlap:
        raise UserError(f"eval seeds overlap the training episodes' seeds (e.g. {overlap[:3]}); choose another --seed")
    if record_inputs is not None:
        check_writable(record_inputs, "--record-inputs")
    started = time.time()
    recording = record_inputs is not None
    chunks = [seeds[i::workers] for i in range(workers) if seeds[i::workers]]

    def rollout_args(chunk: list[int]) -> tuple[Any, ...]:
        return (str(policy_path), chunk, max_steps, 1, sampler_steps, recording, act_steps)

    results: list[dict[str, Any]] = []
    with ProgressBar("eval", total=episodes, quiet=quiet) as bar:
        if len(chunks) == 1:
            for s in seeds:
                results.extend(json.loads(_rollouts(*rollout_args([s]))))
                bar.advance(1, status=f"success {sum(r['success'] for r in results)}/{len(results)}")
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(len(chunks)) as pool:
                pending = [pool.apply_async(_rollouts, rollout_args(c)) for c in chunks]
                for job in pending:
                    part = json.loads(job.get())
                    results.extend(part)
                    bar.advance(len(part), status=f"success {sum(r['success'] for r in results)}/{len(results)}")
    results.sort(key=lambda r: r["seed"])
    rows = [row for r in results for row in r.pop("plan_inputs", [])]
    report = summarize(
        meta, results, policy_path, time.time() - started, sampler_override=sampler_steps, act_override=act_steps
    )
    default_name = override_report_name(sampler_steps, act_steps)
    out_path = out if out is not None else (target / default_name if target.is_dir() else None)
    if out_path is not None:
        atomic_write_json(out_path, report)
        report["written_to"] = str(out_path)
    if record_inputs is not None:  # after the report, so a failure here never costs the rollouts' report
        env_meta = {"name": meta["env"]["name"], "config": meta["env"]["config"]}
        info = {"env": env_meta, "policy": str(policy_path), "seeds": [r["seed"] for r in results]}
        try:
            save_plan_inputs(record_inputs, rows, info)
        except OSError as exc:
            raise UserError(f"{record_inputs}: cannot write the plan inputs ({exc})") from None
        report["plan_inputs_written_to"] = str(record_inputs)
    return report


def check_writable(path: Path, option: str) -> None:
    """Refuse, before any rollout, an output file path (given as ``option``) that could not be written at the end."""
    if path.is_dir():
        raise UserError(f"{path}: is a directory, cannot write there ({option} takes a file path)")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not os.access(parent, os.W_OK):
        raise UserError(f"{path}: cannot write there ({parent} is not writable)")


def summarize(
    meta: dict[str, Any],
    results: list[dict[str, Any]],
    policy_path: Path,
    seconds: float,
    sampler_override: int | None = None,
    act_override: int | None = None,
) -> dict[str, Any]:
    n = len(results)
    successes = sum(r["success"] for r in results)
    plan_ms = np.array([ms for r in results for ms in r["plan_ms"]])
    low, high = wilson_interval(successes, n)
    smooth = {k: float(np.mean([r["smoothness"][k] for r in results])) for k in results[0]["smoothness"]}
    sampler = meta["sampler"]
    calls = sampler_network_calls(meta["kind"], sampler)
    return {
        "method": meta["method"],
        "kind": meta["kind"],
        "env": meta["env"]["name"],
        "env_config": meta["env"]["config"],
        "episodes": n,
        "success_rate": successes / n,
        "success_ci95": [low, high],
        "success_definition": meta.get("success_definition", "plugin is_success(info) at any step of the episode"),
        "mean_score": float(np.mean([r["score"] for r in results])),
        "score_definition": "mean over episodes of the max per-step score",
        "mean_episode_steps": float(np.mean([r["steps"] for r in results])),
        "episode_steps": [r["steps"] for r in results],
        "sampler_steps": int(sampler["steps"]),
        "network_calls_per_plan": calls,
        "sampler": sampler,
        "sampler_steps_override": sampler_override,  # None: the policy's own sampler
        "act_steps": resolve_act_steps(meta["horizon"], act_override)[0],
        "act_steps_override": act_override,  # None: the policy file's horizon.act
        "latency_ms": {
            "p50": float(np.percentile(plan_ms, 50)),
            "p99": float(np.percentile(plan_ms, 99)),
            "mean": float(plan_ms.mean()),
            "plans": len(plan_ms),
            "batch": 1,
            "includes": "network + decode, after warm-up",
            # fused: affine maps around the network's core (runtime/fused.py; MLP teachers and one-step students);
            # general: the sampler loop. Reports written before the fused planner existed have no such field.
            "planner": "/".join(sorted({str(r.get("planner", "general")) for r in results})),
        },
        "smoothness": smooth,
        "seeds": [r["seed"] for r in results],
        "successes_by_seed": {str(r["seed"]): r["success"] for r in results},
        # Per-seed scores let two reports on the same seeds be compared pairwise (benchmarks/paired.py).
        "scores_by_seed": {str(r["seed"]): float(r["score"]) for r in results},
        "model": str(policy_path),
        "model_sha256": file_sha256(policy_path),
        "seconds": seconds,
    }
