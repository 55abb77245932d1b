"""``fodmp eval``: closed-loop rollouts of a policy file, with metrics that can be trusted.

Every report states the success definition, episode count, a Wilson 95% interval, the seed list, the
model's hash and the sampler's network calls per plan; latency is per plan at batch 1 after warm-up
(network plus decode), measured around the call that produces the plan.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fodmp_cli import registry
from fodmp_cli.artifacts import atomic_write_json, check_output_path, file_sha256
from fodmp_cli.data.plan_inputs import save_plan_inputs
from fodmp_cli.data.render import FrameRecorder, write_video
from fodmp_cli.errors import StageError, UserError
from fodmp_cli.latency import LatencyModel, lead_file_suffix, lead_ticks, parse_lead_state, parse_lead_ticks
from fodmp_cli.progress import ProgressBar
from fodmp_cli.reports import override_report_name
from fodmp_cli.runtime.episode import run_episode
from fodmp_cli.runtime.executor import PlanExecutor
from fodmp_cli.runtime.metrics import percentile_summary, wilson_interval
from fodmp_cli.runtime.plan_source import InProcessPlanSource, RealTimeChunkingSource
from fodmp_cli.runtime.policy import (
    Policy,
    resolve_act_steps,
    sampler_network_calls,
    sampler_with_steps,
)
from fodmp_cli.runtime.policy_file import read_policy_metadata, resolve_policy_path
from fodmp_cli.threads import set_threads

WARMUP_PLANS = 5


#: plans timed before the rollouts to resolve a ``measured*K`` latency (after the warm-up)
CALIBRATION_PLANS = 20


@dataclass(frozen=True)
class Execution:
    """How the rollouts execute plans in simulated time: the latency model, the lead rule and real-time chunking;
    crosses to the workers as JSON."""

    latency: LatencyModel = field(default_factory=lambda: LatencyModel("lockstep"))
    lead: int | Literal["auto"] = "auto"
    rtc: bool = False
    lead_state: Literal["current", "predicted"] = "current"

    def as_json(self) -> dict[str, Any]:
        return {"latency": asdict(self.latency), "lead": self.lead, "rtc": self.rtc, "lead_state": self.lead_state}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Execution:
        return cls(LatencyModel(**data["latency"]), data["lead"], bool(data["rtc"]), data["lead_state"])

    def report_name(self, sampler_steps: int | None, act_steps: int | None) -> str:
        """Eval's default report name under these settings (the lead rule named where it is not the default)."""
        name = override_report_name(sampler_steps, act_steps, self.latency.file_tag(), self.rtc)
        if self.latency.kind == "lockstep":  # no lead in lockstep: every rule executes the same
            return name
        return name.removesuffix(".json") + lead_file_suffix(self.lead, self.lead_state, self.rtc) + ".json"


def _warm_up(policy: Policy, plugin: Any, env: Any, seed: int, timed: int = 0) -> list[float]:
    """Plan ``WARMUP_PLANS`` times from the first observation of ``seed`` (first calls pay for allocation and kernel
    selection; they are not what a robot sees), then ``timed`` more: their compute times (ms)."""
    obs, info = env.reset(seed=seed)
    record = plugin.record(obs, info)
    spec = plugin.spec()
    window = np.stack([np.asarray(record[spec.obs_key], dtype=np.float64).reshape(-1)] * policy.obs_steps)
    y0, dy0 = (np.asarray(a, dtype=np.float64) for a in plugin.measured_trajectory_state(record))
    for _ in range(WARMUP_PLANS):
        policy.plan(window, y0, dy0)
    return [policy.plan(window, y0, dy0).compute_ms for _ in range(timed)]


def _policy_and_env(
    policy_path: str, sampler_steps: int | None, act_steps: int | None, threads: int | None
) -> tuple[Policy, Any, Any]:
    if threads is not None:
        # Batch-1 plans of small networks are fastest, and steadiest under load, on one thread.
        set_threads(threads)
    warnings.filterwarnings("ignore", category=UserWarning)
    policy = Policy.from_file(Path(policy_path), sampler_steps=sampler_steps, act_steps=act_steps)
    env_meta = policy.meta["env"]
    plugin_cls = registry.load_env(env_meta["name"])
    plugin = plugin_cls(plugin_cls.Config.model_validate(env_meta["config"]))
    return policy, plugin, plugin.make_env()


def _calibrate(policy_path: str, seed: int, sampler_steps: int | None, threads: int | None) -> str:
    """Worker body: the policy's median plan time (ms) after warm-up, as JSON."""
    policy, plugin, env = _policy_and_env(policy_path, sampler_steps, None, threads)
    try:
        times = _warm_up(policy, plugin, env, seed, timed=CALIBRATION_PLANS)
    finally:
        env.close()
    return json.dumps(float(np.median(times)))


def _rollouts(
    policy_path: str,
    seeds: list[int],
    max_steps: int | None,
    threads: int | None,
    sampler_steps: int | None = None,
    record_inputs: bool = False,
    act_steps: int | None = None,
    execution: Mapping[str, Any] | None = None,
    videos: Mapping[str, str] | None = None,
) -> str:
    """Worker body: JSON in, JSON out (no pickled objects of ours cross process boundaries). ``videos`` maps episode
    seeds (as text) to the GIF or MP4 paths their rollouts are recorded to."""
    policy, plugin, env = _policy_and_env(policy_path, sampler_steps, act_steps, threads)
    run = Execution.from_json(execution) if execution is not None else Execution()
    limit = max_steps or plugin.spec().max_episode_steps
    executor = PlanExecutor(
        plugin,
        obs_steps=policy.obs_steps,
        act_steps=policy.act_steps,
        pred_steps=policy.pred_steps,
        dt=policy.dt,
        initial_state=policy.meta["action_mapping"]["initial_state"],
        lead_state=run.lead_state,
    )
    try:
        timed = _warm_up(
            policy, plugin, env, seeds[0], timed=CALIBRATION_PLANS if run.latency.kind == "measured" else 0
        )
        # The delay a plan is expected to take, for the lead rule: a measured latency's median of timed plans.
        expected = run.latency.delay_s(float(np.median(timed)) if timed else 0.0)
        lead = lead_ticks(run.lead, expected, policy.dt)
        source: InProcessPlanSource
        if run.rtc:
            source = RealTimeChunkingSource(policy, run.latency, frozen_ticks=lead, record_inputs=record_inputs)
        else:
            source = InProcessPlanSource(policy, run.latency, lead_ticks=lead, record_inputs=record_inputs)
        results = []
        for seed in seeds:
            video = (videos or {}).get(str(seed))
            if video is None:
                result = run_episode(env, plugin, executor, source, seed, limit)
            else:
                result = _recorded_episode(plugin, executor, source, seed, limit, Path(video))
            results.append({**result, "planner": policy.planner, "lead_ticks": lead})
    finally:
        env.close()
    return json.dumps(results)


def _recorded_episode(
    plugin: Any, executor: PlanExecutor, source: InProcessPlanSource, seed: int, limit: int, video: Path
) -> dict[str, Any]:
    """One episode on an env that renders every step, written to ``video`` at the env's control rate."""
    env = FrameRecorder(plugin.make_env(render_mode="rgb_array"))
    try:
        result = run_episode(env, plugin, executor, source, seed, limit)
    finally:
        env.close()
    try:
        write_video(env.frames, video, fps=1.0 / executor.dt)
    except (OSError, ValueError) as exc:  # a video that cannot be written must not cost the evaluation
        raise StageError(f"{video}: cannot write the episode's video ({exc})") from None
    return {**result, "video": str(video)}


def resolve_execution(
    policy_path: Path,
    meta: Mapping[str, Any],
    latency: str | LatencyModel,
    lead: int | str,
    rtc: bool,
    seed: int,
    sampler_steps: int | None,
    lead_state: str = "current",
) -> tuple[Execution, float | None]:
    """The execution settings checked against the policy, with a ``measured*K`` latency resolved to the fixed one
    it stands for (timed in a process of its own, as a worker plans): ``(execution, median plan ms or None)``."""
    model = LatencyModel.parse(latency)
    lead_setting = parse_lead_ticks(lead)
    state = parse_lead_state(lead_state)
    if rtc and meta["kind"] != "teacher":
        raise UserError(
            f"--rtc (real-time chunking) guides a teacher's multi-step sampler; {policy_path} is a {meta['kind']}"
        )
    if rtc and model.kind == "lockstep":
        raise UserError("--rtc executes chunks while the next one is computed: give it a --latency other than 0")
    calibrated = None
    if model.kind == "scaled":
        ctx = mp.get_context("spawn")
        with ctx.Pool(1) as pool:
            calibrated = json.loads(pool.apply(_calibrate, (str(policy_path), seed, sampler_steps, 1)))
        model = model.resolved(calibrated)
    return Execution(model, lead_setting, rtc, state), calibrated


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
    latency: str | LatencyModel = "0",
    lead: int | str = "auto",
    rtc: bool = False,
    video: int = 0,
    lead_state: str = "current",
) -> dict[str, Any]:
    """Roll the policy out on ``episodes`` seeds from ``seed``; ``sampler_steps`` overrides its sampler's step
    count and ``act_steps`` (or a recipe's ``recipe_act``, see :func:`~fodmp_cli.runtime.policy.resolve_act_steps`)
    how many steps of each plan run before a replan (the report then goes to ``RUN_DIR/eval-steps{N}.json``,
    ``eval-act{A}.json`` or ``eval-steps{N}-act{A}.json``, never over the stage's ``eval.json``); ``record_inputs``
    writes every plan's inputs there (see :mod:`fodmp_cli.data.plan_inputs`). ``latency``, ``lead``, ``lead_state``
    and ``rtc`` execute plans in simulated time (:mod:`fodmp_cli.latency`; the report's name then says so, e.g.
    ``eval-lat120ms.json``, ``eval-lat120ms-lead0.json``). ``video`` records the first that many episodes as
    GIFs beside the report (or in ``videos/`` of the working directory for a policy file evaluated without
    ``out``)."""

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
        check_output_path(record_inputs, "--record-inputs", "file")
    execution, calibrated = resolve_execution(policy_path, meta, latency, lead, rtc, seed, sampler_steps, lead_state)
    started = time.time()
    recording = record_inputs is not None
    chunks = [seeds[i::workers] for i in range(workers) if seeds[i::workers]]

    default_name = execution.report_name(sampler_steps, act_steps)
    out_path = out if out is not None else (target / default_name if target.is_dir() else None)
    video_dir = out_path.parent / "videos" if out_path is not None else Path("videos")
    stem = out_path.stem if out_path is not None else default_name.removesuffix(".json")
    videos = {str(s): str(video_dir / f"{stem}-seed{s}.gif") for s in seeds[: max(video, 0)]}
    # Every output is refused here, before the rollouts, when it could never be written at the end.
    if out_path is not None:
        check_output_path(out_path, "--out", "file")
    if videos:
        check_output_path(video_dir, "--video", "directory")

    def rollout_args(chunk: list[int]) -> tuple[Any, ...]:
        mine = {s: p for s, p in videos.items() if int(s) in chunk}
        return (str(policy_path), chunk, max_steps, 1, sampler_steps, recording, act_steps, execution.as_json(), mine)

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
    first_trace = results[0]["trace"]
    for r in results:
        r.pop("trace")
    results[0]["trace"] = first_trace
    report = summarize(
        meta, results, policy_path, time.time() - started, sampler_override=sampler_steps, act_override=act_steps
    )
    report["simulated_latency"] = latency_summary(execution, results, calibrated)
    report["trace"] = {"seed": results[0]["seed"], **results[0]["trace"]}  # the first episode's motion
    if videos:
        report["videos"] = [r["video"] for r in results if "video" in r]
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


def latency_summary(execution: Execution, results: list[dict[str, Any]], calibrated_ms: float | None) -> dict[str, Any]:
    """What simulated time did to the plans: the latency model, the lead, the delays applied, late and discarded
    plans, held ticks."""
    discarded: dict[str, int] = {}
    for r in results:
        for reason, count in r.get("discarded_plans", {}).items():
            discarded[reason] = discarded.get(reason, 0) + count
    return {
        "model": execution.latency.describe(),
        "deterministic": execution.latency.deterministic,
        "calibrated_plan_ms": calibrated_ms,  # measured*K: the median plan time K scales
        "lead_setting": execution.lead,
        "lead_state": execution.lead_state,
        "lead_ticks": sorted({int(r.get("lead_ticks", 0)) for r in results}),
        "rtc": execution.rtc,
        "applied_delay_ms": percentile_summary([d for r in results for d in r.get("delay_ms", [])]),
        "plans": sum(len(r.get("delay_ms", [])) for r in results),
        "late_plans": sum(int(r.get("late_plans", 0)) for r in results),
        "discarded_plans": discarded,
        "held_ticks": sum(int(r.get("held_ticks", 0)) for r in results),
        "ticks": sum(int(r["steps"]) for r in results),
        "definitions": {
            "applied_delay_ms": "simulated time from a plan's request to when it became available",
            "late_plans": "plans available only after the tick they were to take over at: entered at a later point",
            "discarded_plans": "plans not newer than the one in force (stale) or whose horizon had passed (expired)",
            "held_ticks": "ticks no plan covered: the last commanded position held at zero velocity",
        },
    }


def group_summary(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]] | None:
    """Success per episode group (the env's ``episode_group``, e.g. a throw's difficulty), or None without
    groups."""
    groups: dict[str, list[bool]] = {}
    for r in results:
        if r.get("group") is not None:
            groups.setdefault(str(r["group"]), []).append(bool(r["success"]))
    if not groups:
        return None
    summary = {}
    for name, outcomes in sorted(groups.items()):
        low, high = wilson_interval(sum(outcomes), len(outcomes))
        summary[name] = {
            "episodes": len(outcomes),
            "successes": sum(outcomes),
            "success_rate": sum(outcomes) / len(outcomes),
            "success_ci95": [low, high],
        }
    return summary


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
        **({"success_by_group": groups} if (groups := group_summary(results)) is not None else {}),
    }
