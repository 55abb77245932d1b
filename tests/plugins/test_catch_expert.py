"""The catch expert: catches fixed throws of every level, acts from the observation alone, keeps limits."""

from __future__ import annotations

import collections
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before fodmp_catch imports mujoco
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import numpy as np
import pytest

from fodmp_catch import CatchConfig, CatchEnv, CatchExpert, CatchPlugin
from fodmp_catch.tracker import BallFilter


def run_episode(config: CatchConfig, seed: int, ball_delay_steps: int = 0) -> tuple[dict, list[np.ndarray]]:
    """One expert episode; the expert sees the ball's estimate ``ball_delay_steps`` control steps late and
    gets ``env=None``, so it can only use the observation."""
    env, expert = CatchEnv(config=config), CatchExpert(config)
    obs, info = env.reset(seed=seed)
    expert.reset(None, seed)
    history = collections.deque([obs.copy()] * (ball_delay_steps + 1), maxlen=ball_delay_steps + 1)
    actions = []
    for _ in range(config.max_episode_steps):
        seen = obs.copy()
        seen[0:6], seen[12] = history[0][0:6], history[0][12]
        action = expert.act(seen, info, None)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        history.append(obs.copy())
        if terminated or truncated:
            break
    env.close()
    return info, actions


@pytest.mark.parametrize("level", ["easy", "medium", "hard"])
def test_expert_catches_fixed_throws_of_each_level(level: str) -> None:
    config = CatchConfig(difficulty=level)
    for seed in (0, 1, 2, 3):
        info, actions = run_episode(config, seed)
        assert info["is_success"], f"{level} seed {seed}: {info['failure']}, throw {info['throw']}"
        assert info["difficulty"] == level
        speeds = np.linalg.norm(np.asarray(actions), axis=1)
        assert speeds.max() <= config.v_max + 1e-6  # the expert's own commands stay within the limits


def test_expert_catches_mixed_throws_as_collect_runs_it() -> None:
    plugin = CatchPlugin(CatchConfig())
    env, expert = plugin.make_env(), plugin.make_expert()
    levels = []
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        expert.reset(env, seed)
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info, env))
        assert plugin.is_success(info) and plugin.score(info) == 1.0
        levels.append(info["difficulty"])
    assert levels == ["easy", "medium", "hard"] * 2
    env.close()


def test_expert_commands_are_smooth_on_an_easy_throw() -> None:
    config = CatchConfig(difficulty="easy")
    _, actions = run_episode(config, 6)
    accel = np.linalg.norm(np.diff(np.asarray(actions), axis=0), axis=1) / config.control_dt
    assert accel.max() <= 0.95 * config.a_max + 1e-3
    assert np.median(accel[accel > 0]) < 6.0  # easy throws get gentle moves, not bang-bang


def test_expert_catches_with_air_drag() -> None:
    config = CatchConfig(difficulty="mixed", air_drag=0.02)
    for seed in (0, 1, 2):
        info, _ = run_episode(config, seed)
        assert info["is_success"], f"seed {seed}: {info['failure']}"


def test_ball_filter_converges_on_the_true_state() -> None:
    config = CatchConfig(difficulty="hard", tracker="raw")  # the filter run by hand on the raw detections
    env = CatchEnv(config=config)
    obs, info = env.reset(seed=8)
    ball_filter, held = BallFilter(config), obs[0:3].astype(np.float64)
    errors, time, release_time = [], 0.0, None
    for _ in range(40):
        obs, _, terminated, _, info = env.step(np.zeros(3))
        time += config.control_dt
        if obs[12] > 0.5:
            if release_time is None:
                release_time = time - config.control_dt / 2
                ball_filter.start(obs[0:6], held, config.control_dt / 2, config.control_dt / 12**0.5)
            else:
                ball_filter.predict(config.control_dt)
                ball_filter.update(obs[0:6], time - release_time)
            raw = np.linalg.norm(obs[3:6] - info["ball_vel"])
            errors.append((np.linalg.norm(ball_filter.x[3:] - info["ball_vel"]), raw))
        else:
            held = obs[0:3].astype(np.float64)
        if terminated:
            break
    filtered, raw = np.array(errors).T
    assert filtered[5:].mean() < 0.3 * raw[5:].mean()  # far better than any single estimate
    assert filtered[-1] < 0.05


def test_a_late_expert_misses_hard_throws_a_prompt_one_does_not() -> None:
    """The latency argument of REFERENCE section 11 on this env: 20 ms late still catches hard throws, about
    170 ms late mostly does not; medium throws forgive both."""
    hard = CatchConfig(difficulty="hard")
    prompt = np.mean([run_episode(hard, seed, ball_delay_steps=1)[0]["is_success"] for seed in range(20)])
    late = np.mean([run_episode(hard, seed, ball_delay_steps=9)[0]["is_success"] for seed in range(20)])
    assert prompt >= 0.9 and late <= 0.5
    medium = CatchConfig(difficulty="medium")
    assert np.mean([run_episode(medium, seed, ball_delay_steps=9)[0]["is_success"] for seed in range(10)]) >= 0.9


@pytest.mark.slow
@pytest.mark.parametrize(("level", "goal"), [("easy", 0.95), ("medium", 0.9), ("hard", 0.85)])
def test_expert_success_rate_per_level(level: str, goal: float) -> None:
    config = CatchConfig(difficulty=level)
    successes = [run_episode(config, seed)[0]["is_success"] for seed in range(100, 150)]
    assert np.mean(successes) >= goal
