"""``fodmp robot`` against an in-process policy node: lockstep execution equals fodmp eval's controller,
real-time execution indexes plans by elapsed ticks, two robots at once, refusals, and the hold logic."""

from __future__ import annotations

import itertools
import json
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from serve_support import RECIPE, free_port, tiny_student

from fodmp_cli import registry
from fodmp_cli.artifacts import file_sha256
from fodmp_cli.cli import main
from fodmp_cli.errors import StageError, UserError
from fodmp_cli.recipe import load_recipe
from fodmp_cli.runtime.episode import run_episode
from fodmp_cli.runtime.executor import ActivePlan, PlanExecutor
from fodmp_cli.runtime.plan_source import InProcessPlanSource
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.serve.robot import Robot, RobotSettings, request_seed
from fodmp_cli.serve.server import PolicyServer
from fodmp_cli.serve.zenoh_config import ZenohSettings

KEY = "test/robot"


@pytest.fixture(scope="module")
def student(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_student(tmp_path_factory)


@pytest.fixture(scope="module")
def endpoint(student: Path) -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = PolicyServer(
        Policy.from_file(student),
        student,
        file_sha256(student),
        ZenohSettings("peer", (endpoint,)),
        key=KEY,
        log=lambda line: None,
    )
    with server:
        yield endpoint


def make_robot(endpoint: str, **overrides: Any) -> Robot:
    recipe = load_recipe(RECIPE)
    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    settings = RobotSettings(**{"key": KEY, "episodes": 1, "seed": 1_000_000, "quiet": True, **overrides})
    return Robot(
        plugin,
        recipe.env.name,
        recipe.env_config.model_dump(mode="json"),
        ZenohSettings("peer", (), (endpoint,)),
        settings,
    )


def eval_controller_commands(
    student: Path, seed: int, steps: int, act_steps: int | None = None
) -> tuple[list[np.ndarray], list[int]]:
    """What fodmp eval's executor commands in one episode, with the robot's per-request seeds."""
    recipe = load_recipe(RECIPE)
    plugin = registry.load_env(recipe.env.name)(recipe.env_config)
    policy = Policy.from_file(student, act_steps=act_steps)
    plan, count = policy.plan, [0]

    def seeded_plan(*args: Any) -> Any:
        policy.reseed(request_seed(seed, count[0]))
        count[0] += 1
        return plan(*args)

    policy.plan = seeded_plan  # type: ignore[method-assign]
    executor = PlanExecutor(
        plugin,
        obs_steps=policy.obs_steps,
        act_steps=policy.act_steps,
        pred_steps=policy.pred_steps,
        dt=policy.dt,
        initial_state=policy.meta["action_mapping"]["initial_state"],
    )
    env = plugin.make_env()
    try:
        run_episode(env, plugin, executor, InProcessPlanSource(policy), seed, steps)
    finally:
        env.close()
    return executor.trace.commanded, executor.trace.seams


def test_lockstep_robot_executes_exactly_what_the_eval_controller_would(endpoint: str, student: Path) -> None:
    robot = make_robot(endpoint, lockstep=True, max_steps=40, seed=1_000_003)
    report = robot.run()
    commanded, seams = eval_controller_commands(student, 1_000_003, 40)
    trace = robot.traces[0]
    assert len(trace.commanded) == len(commanded) == 40
    np.testing.assert_array_equal(np.asarray(trace.commanded), np.asarray(commanded))
    assert trace.seams == seams == [0, 8, 16, 24, 32]
    assert report["ticks"] == {"total": 40, "missed": 0, "held": 0}
    assert report["plans"]["used"] == 5 and report["plans"]["requested"] == 5
    assert report["plan_index_at_use"]["max"] == 0  # lockstep: every plan starts at its first point
    assert report["act_steps"] == 8 and report["act_steps_override"] is None


def test_robot_act_steps_override_the_served_horizon(endpoint: str, student: Path) -> None:
    """--act-steps 3 on the robot executes what fodmp eval --act-steps 3 would, seam for seam."""
    robot = make_robot(endpoint, lockstep=True, max_steps=20, seed=1_000_004, act_steps=3)
    report = robot.run()
    commanded, seams = eval_controller_commands(student, 1_000_004, 20, act_steps=3)
    np.testing.assert_array_equal(np.asarray(robot.traces[0].commanded), np.asarray(commanded))
    assert robot.traces[0].seams == seams == list(range(0, 20, 3))
    assert report["act_steps"] == report["act_steps_override"] == 3 and report["plans"]["used"] == 7
    # The recipe's horizon.act is the default, as in fodmp run's evals; --act-steps wins over it.
    from_recipe = make_robot(endpoint, lockstep=True, max_steps=20, seed=1_000_004, recipe_act_steps=3)
    assert from_recipe.run()["act_steps_override"] == 3 and from_recipe.traces[0].seams == seams
    same_as_served = make_robot(endpoint, lockstep=True, max_steps=5, recipe_act_steps=8).run()
    assert same_as_served["act_steps"] == 8 and same_as_served["act_steps_override"] is None
    flag_wins = make_robot(endpoint, lockstep=True, max_steps=5, act_steps=5, recipe_act_steps=3).run()
    assert flag_wins["act_steps"] == flag_wins["act_steps_override"] == 5
    with pytest.raises(UserError, match="has 16 steps, so execute 1 to 16"):
        make_robot(endpoint, lockstep=True, max_steps=5, act_steps=17).run()


def test_realtime_robot_indexes_each_plan_by_ticks_since_its_request(endpoint: str) -> None:
    robot = make_robot(endpoint, realtime_factor=2.0, max_steps=60)
    report = robot.run()
    trace = robot.traces[0]
    assert report["mode"] == "realtime" and report["ticks"]["total"] == 60
    assert report["plans"]["used"] >= 3
    for tick, source in enumerate(trace.sources):
        if source is None:
            continue
        request_id, index = source
        plan = trace.plans[request_id]
        assert index == tick - plan.start_tick
        np.testing.assert_array_equal(trace.commanded[tick], plan.pos[index])
    takeovers = sorted(plan.takeover_tick for plan in trace.plans.values())
    assert takeovers[0] == 0 and all(b - a >= 8 for a, b in itertools.pairwise(takeovers))  # replan every act
    lat = report["latency_ms"]
    assert lat["request_to_reply"]["n"] >= report["plans"]["used"] and lat["request_to_reply"]["p50"] > 0
    assert lat["server_compute"]["p50"] > 0 and lat["plan_age_at_use"]["p50"] > 0
    assert report["server_outages"] == 0 and report["plans"]["refused"] == {}


def test_two_robots_at_once(endpoint: str) -> None:
    robots = [make_robot(endpoint, realtime_factor=2.0, max_steps=40, seed=1_000_010 + k) for k in range(2)]
    reports: dict[int, dict[str, Any]] = {}
    failures: list[str] = []

    def drive(k: int) -> None:
        try:
            reports[k] = robots[k].run()
        except Exception as exc:  # surfaced below
            failures.append(repr(exc))

    threads = [threading.Thread(target=drive, args=(k,)) for k in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not failures and set(reports) == {0, 1}
    for report in reports.values():
        assert report["ticks"]["total"] == 40 and report["plans"]["used"] >= 2
        assert report["plans"]["refused"] == {} and report["server_outages"] == 0
    assert reports[0]["seeds"] != reports[1]["seeds"]


def test_robot_cli_prints_success_and_latency_json(endpoint: str, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["robot", str(RECIPE), "--zenoh", "--connect", endpoint, "--key", KEY, "--episodes", "1"]
    code = main([*args, "--max-steps", "16", "--realtime-factor", "4", "--act-steps", "4", "--json", "--quiet"])
    out = capsys.readouterr().out
    assert code == 0, out
    report = json.loads(out)
    assert report["episodes"] == 1 and 0.0 <= report["success_rate"] <= 1.0 and len(report["success_ci95"]) == 2
    assert {"request_to_reply", "server_compute", "plan_age_at_use"} <= set(report["latency_ms"])
    assert set(report["ticks"]) == {"total", "missed", "held"}
    assert report["model_sha256"] and report["realtime_factor"] == 4.0
    assert report["act_steps"] == report["act_steps_override"] == 4  # the flag reaches the robot
    assert list(report["scores_by_seed"]) == [str(s) for s in report["seeds"]]
    assert list(report["scores_by_seed"].values()) == [report["mean_score"]]  # one episode


def test_robot_cli_refuses_act_steps_longer_than_the_recipes_plans(capsys: pytest.CaptureFixture[str]) -> None:
    """Refused from the recipe before any connection: no server listens at this port, and none is waited for."""
    args = ["robot", str(RECIPE), "--zenoh", "--connect", f"tcp/127.0.0.1:{free_port()}", "--key", KEY]
    assert main([*args, "--act-steps", "17", "--start-timeout", "30", "--quiet"]) == 2
    assert "--act-steps 17: a plan of this policy has 16 steps" in capsys.readouterr().err


def test_robot_refuses_a_server_trained_for_another_env(endpoint: str, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["robot", str(RECIPE), "--zenoh", "--connect", endpoint, "--key", KEY, "--set", "env.task=push-v3"]
    assert main([*args, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "does not match the served policy's env" in err and "push-v3" in err and "reach-v3" in err


def test_robot_refuses_seeds_used_for_training(
    endpoint: str, student: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fodmp_cli.runtime.policy_file import read_policy_metadata

    train_seed = read_policy_metadata(student)["dataset_seeds"][0]
    args = ["robot", str(RECIPE), "--zenoh", "--connect", endpoint, "--key", KEY, "--seed", str(train_seed)]
    assert main([*args, "--quiet"]) == 2
    assert "overlap the training episodes" in capsys.readouterr().err


def test_robot_without_a_server_says_so() -> None:
    robot = make_robot(f"tcp/127.0.0.1:{free_port()}", start_timeout_s=0.5)
    with pytest.raises(StageError, match="no policy node answered test/robot/info"):
        robot.run()


class RecordingPlugin:
    """Just enough of an env plugin for PlanExecutor: actions are (pos, vel) pairs."""

    def spec(self) -> Any:
        return type("Spec", (), {"obs_key": "obs"})()

    def measured_trajectory_state(self, record: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return np.array([1.0, 2.0]), np.array([0.5, 0.0])

    def action_from_plan(self, pos: np.ndarray, vel: np.ndarray, record: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([pos, vel])


def test_executor_holds_the_last_commanded_point_at_zero_velocity_when_plans_run_out() -> None:
    executor = PlanExecutor(
        RecordingPlugin(), obs_steps=2, act_steps=2, pred_steps=3, dt=0.1, initial_state="commanded"
    )
    record = {"obs": np.zeros(4)}
    executor.reset(record)
    action, held = executor.command(0, record)  # no plan yet: hold the measured start
    assert held and np.array_equal(action, [1.0, 2.0, 0.0, 0.0])
    pos = np.array([[1.1, 2.0], [1.2, 2.0], [1.3, 2.0]])
    plan = ActivePlan(request_id=1, start_tick=1, pos=pos, vel=np.ones_like(pos))
    assert executor.offer(plan, tick=2) == "accepted"
    action, held = executor.command(2, record)  # arrived a tick late: starts at its second point
    assert not held and np.array_equal(action[:2], pos[1]) and executor.activated is plan
    np.testing.assert_allclose(executor.dy_prev, (pos[1] - [1.0, 2.0]) / 0.1)
    state = executor.request_state(record, tick=3)
    assert state.start_tick == state.takeover_tick == 3 and np.array_equal(state.y0, pos[1])  # lead 0: from now
    executor.command(3, record)
    action, held = executor.command(4, record)  # horizon passed, nothing newer: hold at the last point
    assert held and np.array_equal(action, [1.3, 2.0, 0.0, 0.0]) and np.array_equal(executor.dy_prev, [0.0, 0.0])
    assert executor.offer(ActivePlan(0, 0, pos, pos), tick=4) == "stale"  # older than the plan in force
    assert executor.offer(ActivePlan(2, 1, pos, pos), tick=4) == "stale"
    assert executor.offer(ActivePlan(3, 2, pos, pos), tick=5) == "expired"  # its 3 points ended at tick 4
    assert executor.trace.sources == [None, (1, 1), (1, 2), None]


def test_a_plan_requested_ahead_starts_from_the_predicted_state_and_takes_over_on_time() -> None:
    executor = PlanExecutor(
        RecordingPlugin(),
        obs_steps=2,
        act_steps=2,
        pred_steps=4,
        dt=0.1,
        initial_state="commanded",
        lead_state="predicted",
    )
    record = {"obs": np.zeros(4)}
    executor.reset(record)
    first = np.array([[1.1, 2.0], [1.2, 2.1], [1.4, 2.2], [1.7, 2.3]])
    assert executor.offer(ActivePlan(1, 0, first, first), tick=0) == "accepted"
    executor.command(0, record)
    assert not executor.needs_plan(0, lead=1) and executor.needs_plan(1, lead=1)
    # Sent at tick 1 for a plan starting at tick 2: y0/dy0 are what tick 1 will command.
    state = executor.request_state(record, tick=1, lead=1)
    assert state.start_tick == state.takeover_tick == 2 and np.array_equal(state.y0, first[1])
    np.testing.assert_allclose(state.dy0, (first[1] - first[0]) / 0.1)
    second = np.array([[2.0, 3.0], [2.1, 3.0], [2.2, 3.0], [2.3, 3.0]])
    assert executor.offer(ActivePlan(2, 2, second, second), tick=1) == "accepted"  # before its start: pending
    assert not executor.needs_plan(1, lead=1)
    action, _ = executor.command(1, record)
    assert np.array_equal(action[:2], first[1]) and executor.activated is None  # the old plan still runs
    action, _ = executor.command(2, record)
    assert np.array_equal(action[:2], second[0]) and executor.activated is not None  # first point, on time
    assert executor.trace.seams == [0, 2] and executor.trace.sources == [(1, 0), (1, 1), (2, 0)]


def test_a_plan_requested_ahead_from_the_current_state_waits_and_enters_at_its_point_lead() -> None:
    """The default rule: requested a tick before the old plan's act steps end, from the state at the request (what
    the observation shows), indexed from the request; it arrives at once but the old plan finishes its steps first."""
    executor = PlanExecutor(
        RecordingPlugin(), obs_steps=2, act_steps=2, pred_steps=4, dt=0.1, initial_state="commanded"
    )
    record = {"obs": np.zeros(4)}
    executor.reset(record)
    first = np.array([[1.1, 2.0], [1.2, 2.1], [1.4, 2.2], [1.7, 2.3]])
    assert executor.offer(ActivePlan(1, 0, first, first), tick=0) == "accepted"
    executor.command(0, record)
    assert executor.needs_plan(1, lead=1)
    state = executor.request_state(record, tick=1, lead=1)
    assert (state.start_tick, state.takeover_tick) == (1, 2) and np.array_equal(state.y0, first[0])
    np.testing.assert_allclose(state.dy0, (first[0] - [1.0, 2.0]) / 0.1)  # the velocity commanded at tick 0
    second = np.array([[2.0, 3.0], [2.1, 3.0], [2.2, 3.0], [2.3, 3.0]])
    assert executor.offer(state.plan(2, second, second), tick=1) == "accepted"
    action, _ = executor.command(1, record)
    assert np.array_equal(action[:2], first[1]) and executor.activated is None  # not before its takeover
    assert executor.planned_positions(1, 1)[0].tolist() == first[1].tolist()
    action, _ = executor.command(2, record)
    assert np.array_equal(action[:2], second[1]) and executor.activated is not None  # its point 1 = 2 - 1
    assert executor.trace.sources == [(1, 0), (1, 1), (2, 1)]
    assert not executor.needs_plan(2, lead=1) and executor.needs_plan(3, lead=1)  # every act ticks
    # A lead as long as the horizon: none of the plan would execute after its takeover.
    assert executor.offer(ActivePlan(3, 3, second, second, takeover_at=7), tick=3) == "expired"
