"""Push-T planning expert: it solves the task, deterministically, smoothly, acting only through actions."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fodmp_cli.registry import load_env
from fodmp_pusht import geometry
from fodmp_pusht.expert import PushTExpert, pose_error
from fodmp_pusht.paths import PathPlanner, R, distance_to_block, targets_along


def _plugin(**options: object):
    cls = load_env("pusht")
    return cls(cls.Config(**options))


def _rollout(seed: int | None, steps: int = 300, reset_to_state: list[float] | None = None, **options: object):
    plugin = _plugin(**options)
    env, expert = plugin.make_env(), plugin.make_expert()
    reset_options = None if reset_to_state is None else {"reset_to_state": reset_to_state}
    obs, info = env.reset(seed=seed, options=reset_options)
    expert.reset(env, 0 if seed is None else seed)
    actions, success_step = [], -1
    for step in range(steps):
        action = expert.act(obs, info, env)
        actions.append(np.array(action))
        obs, _, terminated, truncated, info = env.step(action)
        if plugin.is_success(info) and success_step < 0:
            success_step = step + 1
        if terminated or truncated:
            break
    env.close()
    return np.array(actions), success_step, info


@pytest.mark.parametrize("seed", [1, 8, 19])
def test_expert_solves_fixed_seeds(seed: int) -> None:
    actions, success_step, info = _rollout(seed)
    assert 0 < success_step <= 300, f"seed {seed}: no success, final coverage {info['coverage']:.3f}"
    assert info["coverage"] > geometry.SUCCESS_COVERAGE
    assert actions.shape == (success_step, 2)
    assert np.all((actions >= 0.0) & (actions <= geometry.WORKSPACE))


def test_expert_finishes_a_nearly_solved_block() -> None:
    # fine corrections: 8 px and 6 degrees off the goal
    start = [420.0, 420.0, 264.0, 250.0, np.pi / 4 + np.radians(6.0)]
    _, success_step, _ = _rollout(None, steps=120, reset_to_state=start)
    assert 0 < success_step <= 120


def test_expert_is_deterministic_per_seed() -> None:
    first, *_ = _rollout(3, steps=40)
    second, *_ = _rollout(3, steps=40)
    other, *_ = _rollout(4, steps=40)
    assert np.array_equal(first, second)
    assert not np.array_equal(first[: len(other)], other[: len(first)])


def test_expert_targets_are_smooth() -> None:
    plugin = _plugin()
    speed = plugin.cfg.expert_travel_speed
    actions, *_ = _rollout(0)
    steps = np.linalg.norm(np.diff(actions, axis=0), axis=1)
    assert steps.max() <= speed + 1e-6
    # the change of the per-step target velocity stays within the acceleration and corner limits
    turns = np.linalg.norm(np.diff(actions, n=2, axis=0), axis=1)
    assert turns.max() <= 2 * plugin.cfg.expert_accel + 1e-6


def test_expert_never_changes_the_env_state() -> None:
    plugin = _plugin()
    env, expert = plugin.make_env(), plugin.make_expert()
    obs, info = env.reset(seed=11)
    expert.reset(env, 11)
    sim = env.unwrapped.sim
    for _ in range(15):
        before = (sim.agent_pos, sim.agent_vel, sim.block_pose)
        action = expert.act(obs, info, env)
        after = (sim.agent_pos, sim.agent_vel, sim.block_pose)
        for a, b in zip(before, after, strict=True):
            assert np.array_equal(a, b)
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)


def test_expert_holds_still_after_success() -> None:
    plugin = _plugin(terminate_on_success=False)
    env, expert = plugin.make_env(), plugin.make_expert()
    obs, info = env.reset(options={"reset_to_state": [300.0, 450.0, 256.0, 256.0, np.pi / 4]})
    expert.reset(env, 0)
    assert info["is_success"]
    for _ in range(3):
        action = expert.act(obs, info, env)
        np.testing.assert_allclose(action, [300.0, 450.0])
        obs, _, _, _, info = env.step(action)


def test_pose_error_is_zero_at_the_goal_only() -> None:
    assert pose_error(geometry.GOAL_POSE) == pytest.approx(0.0, abs=1e-9)
    assert pose_error(geometry.GOAL_POSE + np.array([5.0, 0.0, 0.0])) == pytest.approx(5.0)
    assert pose_error(geometry.GOAL_POSE + np.array([0.0, 0.0, np.pi])) > 50.0


def test_paths_go_around_the_block() -> None:
    planner = PathPlanner(np.array([256.0, 256.0, 0.3]))
    start, goal = np.array([0.0, -50.0]), np.array([0.0, 170.0])  # local: above the bar, below the stem
    found = planner.shortest(start, goal)
    assert found is not None
    waypoints, length = found
    assert length > float(np.linalg.norm(goal - start))
    for a, b in itertools.pairwise(waypoints):
        for t in np.linspace(0.0, 1.0, 50):
            assert distance_to_block(a + t * (b - a)) >= R


def test_targets_along_respect_speed_and_end_on_the_goal() -> None:
    path = [np.array([0.0, 0.0]), np.array([200.0, 0.0]), np.array([200.0, 150.0])]
    targets = np.array(targets_along(path, 0.0, 20.0, 4.0, 6.0))
    np.testing.assert_allclose(targets[-1], [200.0, 150.0])
    steps = np.linalg.norm(np.diff(np.vstack([path[0], targets]), axis=0), axis=1)
    assert steps.max() <= 20.0 + 1e-9
    assert steps[0] <= 6.0 + 1e-9  # accelerates from rest
    assert np.abs(np.diff(steps)).max() <= 2 * 6.0 + 1e-9


def test_expert_reset_clears_a_plan_in_progress() -> None:
    plugin = _plugin()
    env, expert = plugin.make_env(), plugin.make_expert()
    assert isinstance(expert, PushTExpert)
    obs, info = env.reset(seed=5)
    expert.reset(env, 5)
    first = expert.act(obs, info, env)
    env.step(first)
    obs, info = env.reset(seed=5)
    expert.reset(env, 5)
    np.testing.assert_array_equal(expert.act(obs, info, env), first)
