"""Evaluation in simulated time (``fodmp eval --latency``): the latency models, when a plan is requested and when it
takes over, held and late plans, real-time chunking, determinism, and refusals of bad input."""

from __future__ import annotations

import itertools
import json
import math
import re
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fodmp_cli.errors import UserError
from fodmp_cli.latency import LatencyModel, lead_ticks, parse_lead_ticks, ready_tick
from fodmp_cli.runtime.episode import run_episode
from fodmp_cli.runtime.executor import PlanExecutor
from fodmp_cli.runtime.plan_source import InProcessPlanSource, RealTimeChunkingSource, rtc_weights
from fodmp_cli.runtime.policy import Plan

sys.path.insert(0, str(Path(__file__).resolve().parent / "serve"))
from serve_support import tiny_student

DT = 0.1


class CountingPolicy:
    """Plans whose points name them: the k-th plan's point i is ``100 k + i + 1`` (1-D), computed in
    ``compute_ms``; records what each request asked for."""

    def __init__(self, pred: int = 8, act: int = 4, compute_ms: float = 1.0) -> None:
        self.pred_steps, self.act_steps, self.obs_steps, self.dt = pred, act, 1, DT
        self.compute_ms = compute_ms
        self.requests: list[dict[str, Any]] = []

    def reseed(self, seed: int) -> None:
        self.requests = []

    def plan(self, obs: np.ndarray, y0: np.ndarray, dy0: np.ndarray, guide: Any = None) -> Plan:
        self.requests.append({"y0": np.array(y0), "guide": guide})
        k = len(self.requests)
        pos = (100.0 * k + np.arange(1, self.pred_steps + 1))[:, None]
        times = DT * np.arange(1, self.pred_steps + 1)
        return Plan(pos[:, 0], times, pos, np.zeros_like(pos), y0, dy0, 0.0, self.compute_ms)


class LineEnv:
    """A 1-D point that goes where it is commanded; never succeeds, ends after ``steps``."""

    def reset(self, seed: int | None = None, options: Any = None) -> tuple[np.ndarray, dict]:
        self.x, self.t = 0.0, 0
        return np.array([self.x]), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.x, self.t = float(action[0]), self.t + 1
        return np.array([self.x]), 0.0, False, False, {}


class LinePlugin:
    def spec(self) -> Any:
        return type("Spec", (), {"obs_key": "obs"})()

    def record(self, obs: np.ndarray, info: Mapping[str, Any]) -> dict[str, np.ndarray]:
        return {"obs": np.asarray(obs, dtype=np.float64)}

    def measured_trajectory_state(self, record: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(record["obs"]), np.zeros(1)

    def action_from_plan(self, pos: np.ndarray, vel: np.ndarray, record: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.asarray(pos)

    def is_success(self, info: Mapping[str, Any]) -> bool:
        return False

    def score(self, info: Mapping[str, Any]) -> float:
        return 0.0

    def episode_group(self, info: Mapping[str, Any]) -> str | None:
        return None


def episode(
    policy: CountingPolicy,
    latency: str,
    lead: int | str = "auto",
    steps: int = 16,
    rtc: bool = False,
    lead_state: str = "current",
):
    model = LatencyModel.parse(latency)
    ticks = lead_ticks(parse_lead_ticks(lead), model.delay_s(policy.compute_ms), DT)
    executor = PlanExecutor(LinePlugin(), 1, policy.act_steps, policy.pred_steps, DT, "commanded", lead_state)
    if rtc:
        source: InProcessPlanSource = RealTimeChunkingSource(policy, model, frozen_ticks=ticks)  # type: ignore[arg-type]
    else:
        source = InProcessPlanSource(policy, model, lead_ticks=ticks)  # type: ignore[arg-type]
    result = run_episode(LineEnv(), LinePlugin(), executor, source, seed=0, max_steps=steps)
    return result, executor.trace, ticks


def test_latency_models_parse_and_describe() -> None:
    assert LatencyModel.parse("0").kind == "lockstep" and LatencyModel.parse("0ms").kind == "lockstep"
    assert LatencyModel.parse("120ms") == LatencyModel("fixed", seconds=0.12)
    assert LatencyModel.parse("0.12s") == LatencyModel("fixed", seconds=0.12)
    assert LatencyModel.parse("measured").kind == "measured" and not LatencyModel.parse("measured").deterministic
    scaled = LatencyModel.parse("measured*40")
    assert scaled.kind == "scaled" and scaled.scale == 40
    resolved = scaled.resolved(median_plan_ms=3.0)
    assert resolved.kind == "fixed" and math.isclose(resolved.seconds, 0.12) and resolved.deterministic
    assert resolved.describe() == "measured*40 = 120ms" and resolved.file_tag() == "latmeasuredx40"
    assert LatencyModel.parse("120ms").file_tag() == "lat120ms" and LatencyModel.parse("0").file_tag() == ""
    for text in ("measured", "169ms", "measured*2.5", "0"):  # the text form reads back as the same model
        assert LatencyModel.parse(LatencyModel.parse(text).describe()) == LatencyModel.parse(text)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("fast", "not a latency model; accepted: 0 (lockstep), measured, measured*K"),
        ("-5ms", "must be a finite, positive number"),
        ("nanms", "must be a finite, positive number"),
        ("infms", "must be a finite, positive number"),
        ("*40", "a scale needs 'measured' before it"),
        ("measured*0", "must be a finite, positive number"),
        ("measured*x", "is not a number"),
        ("120", "not a latency model"),
    ],
)
def test_bad_latencies_are_refused_with_the_accepted_forms(text: str, message: str) -> None:
    with pytest.raises(UserError, match=re.escape(message)):
        LatencyModel.parse(text)


def test_ready_tick_and_the_lead_rule() -> None:
    assert ready_tick(5, 0.0, DT) == 5 and ready_tick(5, 0.25, DT) == 8 and ready_tick(5, 0.3, DT) == 8
    assert ready_tick(5, 1e-4, DT) == 6  # any delay misses the tick it was requested at
    assert lead_ticks("auto", 0.0, DT) == 0 and lead_ticks("auto", 0.25, DT) == 3 and lead_ticks(2, 0.25, DT) == 2
    assert parse_lead_ticks("auto") == "auto" and parse_lead_ticks("4") == 4
    for bad in ("-1", "soon"):
        with pytest.raises(UserError, match="--lead-ticks"):
            parse_lead_ticks(bad)


def test_lockstep_executes_each_plan_from_its_first_point() -> None:
    result, trace, lead = episode(CountingPolicy(), "0")
    assert lead == 0 and result["held_ticks"] == 0 and result["late_plans"] == 0
    assert trace.sources[:9] == [(1, 0), (1, 1), (1, 2), (1, 3), (2, 0), (2, 1), (2, 2), (2, 3), (3, 0)]


def test_a_plan_requested_ahead_of_its_latency_takes_over_on_time_at_its_point_lead() -> None:
    """The default rule, 250 ms at 100 ms ticks: each plan is requested 3 ticks (auto) before the plan in force has
    run its 4 steps, from the state at the request, and takes over on time at its point 3, the time since its
    request; the robot holds until the first plan arrives."""
    policy = CountingPolicy()
    result, trace, lead = episode(policy, "250ms")
    assert lead == 3 and result["delay_ms"][0] == 250.0
    assert trace.sources[:3] == [None, None, None]  # the first plan is computing; nothing to execute yet
    assert trace.sources[3:12] == [(1, 3), (1, 4), (1, 5), (1, 6), (2, 3), (2, 4), (2, 5), (2, 6), (3, 3)]
    assert result["held_ticks"] == 3 and result["late_plans"] == 0 and trace.seams == [3, 7, 11, 15]
    # Plan 2 was requested at tick 4, when tick 3 had commanded plan 1's point 3: its y0 is that, the current state.
    assert policy.requests[1]["y0"][0] == 104.0 and policy.requests[2]["y0"][0] == 204.0


def test_with_a_fixed_latency_the_default_rule_executes_what_a_request_when_due_executes() -> None:
    """Requested ``lead`` ticks early from the current state, or when due with no lead: the same plans from the
    same states entered at the same points; only the bookkeeping differs (on time against late)."""
    for latency in ("40ms", "250ms", "360ms"):
        ahead, ahead_trace, _ = episode(CountingPolicy(pred=10), latency, steps=30)
        due, due_trace, _ = episode(CountingPolicy(pred=10), latency, lead=0, steps=30)
        assert ahead_trace.sources == due_trace.sources and ahead_trace.commanded == due_trace.commanded
        assert ahead["late_plans"] == 0 and due["late_plans"] == due["plans_used"]


def test_a_reply_earlier_than_the_lead_waits_for_the_old_plans_steps() -> None:
    """Lead 3 for a 150 ms plan (ready after 2 ticks): it waits a tick, the plan in force running its 4 steps, and
    is entered at its point 3 whatever the delay was; under "predicted" it would enter at its point 0."""
    result, trace, lead = episode(CountingPolicy(compute_ms=150.0), "150ms", lead=3)
    assert lead == 3 and result["late_plans"] == 0
    assert trace.sources[3:9] == [(1, 3), (1, 4), (1, 5), (1, 6), (2, 3), (2, 4)]
    _, predicted, _ = episode(CountingPolicy(compute_ms=150.0), "150ms", lead=3, lead_state="predicted")
    assert predicted.sources[3:9] == [(1, 0), (1, 1), (1, 2), (1, 3), (2, 0), (2, 1)]


def test_the_predicted_rule_takes_over_on_time_from_the_predicted_state() -> None:
    """250 ms at 100 ms ticks under --lead-state predicted: requested 3 ticks ahead (auto) for a plan starting at
    its takeover, ready at ceil(t + 2.5) = its start; every plan takes over at its first point where the last ran its
    4 steps, from the state predicted for then."""
    policy = CountingPolicy()
    result, trace, lead = episode(policy, "250ms", lead_state="predicted")
    assert lead == 3 and result["delay_ms"][0] == 250.0
    assert trace.sources[:3] == [None, None, None]  # the first plan is computing; nothing to execute yet
    assert trace.sources[3:12] == [(1, 0), (1, 1), (1, 2), (1, 3), (2, 0), (2, 1), (2, 2), (2, 3), (3, 0)]
    assert result["held_ticks"] == 3 and result["late_plans"] == 0 and trace.seams == [3, 7, 11, 15]
    # Plan 2 was requested at tick 4 for tick 7: its y0 is what tick 6 commands (plan 1's point 3), known in advance.
    assert policy.requests[1]["y0"][0] == 104.0


def test_without_a_lead_a_late_plan_is_entered_at_its_time_offset() -> None:
    result, trace, lead = episode(CountingPolicy(), "250ms", lead=0)
    assert lead == 0 and result["late_plans"] == result["plans_used"] > 0
    # Requested at tick 0 for tick 0, available at tick 3: entered at its point 3, the time elapsed since the request.
    assert trace.sources[:5] == [None, None, None, (1, 3), (1, 4)]


def test_a_plan_that_arrives_after_its_horizon_is_discarded_and_the_robot_holds() -> None:
    result, trace, _ = episode(CountingPolicy(pred=4, act=4), "650ms", lead=0, steps=20)
    assert result["discarded_plans"]["expired"] > 0 and result["plans_used"] == 0
    assert trace.sources == [None] * 20 and result["held_ticks"] == 20


def test_measured_latency_is_each_plans_own_compute_time() -> None:
    result, trace, lead = episode(CountingPolicy(compute_ms=150.0), "measured")
    assert lead == 2 and set(result["delay_ms"]) == {150.0}
    assert trace.sources[2:6] == [(1, 2), (1, 3), (1, 4), (1, 5)]


def test_real_time_chunking_freezes_the_steps_that_execute_during_the_delay() -> None:
    """A chunk is requested every act steps, indexed from its request; the d steps executed while it computes are
    the old chunk's, frozen in its guide, and it takes over at its point d."""
    policy = CountingPolicy(pred=8, act=4)
    result, trace, d = episode(policy, "250ms", rtc=True, steps=20)
    assert d == 3
    target, weights = policy.requests[1]["guide"]
    assert np.array_equal(weights, rtc_weights(8, 4, 3)) and list(weights[:3]) == [1.0, 1.0, 1.0]
    # Request 2 went out at tick 4 (plan 1 took over at tick 3, at its point 3): ticks 4, 5, 6 run plan 1's points
    # 4, 5, 6 while it computes, which its guide freezes; it takes over at tick 7 at its point 3.
    assert np.array_equal(target[:3, 0], [105.0, 106.0, 107.0])
    assert trace.sources[3:12] == [(1, 3), (1, 4), (1, 5), (1, 6), (2, 3), (2, 4), (2, 5), (2, 6), (3, 3)]
    assert result["late_plans"] == result["plans_used"]  # by design: each enters at its point d


def test_rtc_weights_follow_the_papers_soft_mask() -> None:
    weights = rtc_weights(horizon=16, executed=4, delay=3)
    assert list(weights[:3]) == [1.0] * 3 and list(weights[12:]) == [0.0] * 4
    assert all(1.0 > a > b > 0.0 for a, b in itertools.pairwise(weights[3:12]))
    c = 9 / 10  # (H - s - d) / (H - s - d + 1) at the first guided step
    assert math.isclose(weights[3], c * (math.exp(c) - 1) / (math.e - 1))


@pytest.fixture(scope="module")
def student(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_student(tmp_path_factory)


def test_fixed_and_scaled_latencies_are_deterministic_and_recorded(student: Path, tmp_path: Path) -> None:
    from fodmp_cli.stages.evaluate import evaluate

    runs = [
        evaluate(
            student, episodes=2, seed=1_000_000, max_steps=40, out=tmp_path / f"{i}.json", quiet=True, latency="60ms"
        )
        for i in range(2)
    ]
    first, again = runs
    for key in ("successes_by_seed", "scores_by_seed", "episode_steps", "smoothness"):
        assert first[key] == again[key]
    simulated = first["simulated_latency"]
    assert simulated["model"] == "60ms" and simulated["deterministic"] and simulated["lead_ticks"] == [5]
    assert simulated["applied_delay_ms"]["p50"] == 60.0 and simulated["held_ticks"] >= 2 * 5
    lockstep = evaluate(student, episodes=2, seed=1_000_000, max_steps=40, out=tmp_path / "0.json", quiet=True)
    assert lockstep["simulated_latency"]["model"] == "0" and lockstep["simulated_latency"]["held_ticks"] == 0
    scaled = evaluate(student, episodes=1, seed=1_000_000, max_steps=20, quiet=True, latency="measured*3")
    assert scaled["simulated_latency"]["model"].startswith("measured*3 = ")
    assert scaled["simulated_latency"]["calibrated_plan_ms"] > 0


def test_the_report_name_says_the_latency(student: Path, tmp_path: Path) -> None:
    from fodmp_cli.stages.evaluate import evaluate

    run_dir = tmp_path / "student"
    run_dir.mkdir()
    (run_dir / "policy.safetensors").write_bytes(student.read_bytes())
    report = evaluate(run_dir, episodes=1, seed=1_000_000, max_steps=10, quiet=True, latency="40ms")
    assert Path(report["written_to"]).name == "eval-lat40ms.json" and not (run_dir / "eval.json").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--latency", "fast"], "accepted: 0 (lockstep), measured, measured*K"),
        (["--latency", "-3ms"], "must be a finite, positive number"),
        (["--latency", "*4"], "a scale needs 'measured' before it"),
        (["--lead-ticks", "soon"], "--lead-ticks 'soon'"),
        (["--latency", "40ms", "--lead-state", "later"], "--lead-state 'later': expected one of current, predicted"),
        (["--rtc"], "guides a teacher's multi-step sampler"),
    ],
)
def test_the_cli_refuses_bad_latency_flags_by_name(student: Path, args: list[str], message: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "fodmp_cli", "eval", str(student), "--episodes", "1", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert json.loads(done.stdout or "null") is None


def test_eval_records_videos_and_the_first_episodes_motion(student: Path, tmp_path: Path) -> None:
    import imageio.v3 as iio

    from fodmp_cli.data.render import gif_frame_timing
    from fodmp_cli.stages.evaluate import evaluate

    out = tmp_path / "eval.json"
    report = evaluate(student, episodes=2, seed=1_000_000, max_steps=12, out=out, quiet=True, video=1)
    (video,) = report["videos"]
    assert video == str(tmp_path / "videos" / "eval-seed1000000.gif")
    frames = iio.imread(video, index=None)
    trace = report["trace"]
    # The reset, then every step: every few of them where GIF delays cannot show the control rate (real speed).
    step, _ = gif_frame_timing(1.0 / trace["dt"])
    assert frames.shape[0] == len(range(0, report["episode_steps"][0] + 1, step)) and frames.shape[-1] == 3
    assert trace["seed"] == 1_000_000 and len(trace["commanded"]) == report["episode_steps"][0]
    assert trace["seams"][0] == 0 and trace["dt"] > 0
    # Rendering changes nothing about the rollout.
    plain = evaluate(student, episodes=2, seed=1_000_000, max_steps=12, out=tmp_path / "plain.json", quiet=True)
    assert plain["scores_by_seed"] == report["scores_by_seed"] and plain["trace"] == report["trace"]
