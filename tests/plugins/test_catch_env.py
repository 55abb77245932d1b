"""The catch env plugin: config errors, physics invariants, throws, observations, success, rendering."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before fodmp_catch imports mujoco
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pydantic import ValidationError

from fodmp_catch import GYM_ID, RECORD_SHAPES, CatchConfig, CatchEnv, CatchPlugin
from fodmp_catch.config import LEVELS
from fodmp_catch.model import BALL_MASS, BALL_RADIUS, NET_INNER
from fodmp_catch.throws import GRAVITY, flight, min_move_time, reach_time, solve_release_velocity
from fodmp_cli import registry

REPO = Path(__file__).resolve().parents[2]
H = 0.002  # default physics step
START = np.array([0.0, 0.0, 1.0])  # the net's centre at rest (default config)


def make_env(**fields: object) -> CatchEnv:
    return CatchEnv(config=CatchConfig(**fields))


def released_throw(env: CatchEnv, **throw: object) -> dict:
    """A throw released at once (wait 0) with the given fields, as reset options."""
    return {"release_wait": 0.0, "noise_seed": 3, **throw}


# ------------------------------------------------------------------------------------------------ config


class TestConfig:
    def test_defaults(self) -> None:
        config = CatchConfig()
        assert config.difficulty == "mixed"
        assert (config.v_max, config.a_max) == (2.0, 15.0)
        assert config.control_dt == 0.02 and config.physics_dt <= 0.002 and config.substeps == 10
        assert config.max_episode_steps == 100 and config.terminate_on_success

    @pytest.mark.parametrize(
        ("fields", "field"),
        [
            ({"difficulty": "insane"}, "difficulty"),
            ({"v_max": 0.0}, "v_max"),
            ({"a_max": -1.0}, "a_max"),
            ({"workspace_width": 0.6}, "difficulty"),  # hard's 0.55 m offsets no longer fit
            ({"physics_dt": 0.003}, "physics_dt"),
            ({"physics_dt": 0.0015}, "physics_dt"),  # does not divide 20 ms
            (
                {"difficulty": "custom", "custom_offset_range": [0.2, 0.9], "custom_flight_time_range": [0.5, 0.6]},
                "custom_offset_range",
            ),
            (
                {"difficulty": "custom", "custom_offset_range": [0.2, 0.3], "custom_flight_time_range": [0.6, 0.5]},
                "custom_flight_time_range",
            ),
            (
                {"difficulty": "custom", "custom_offset_range": [0.2, 0.3], "custom_flight_time_range": [0.05, 0.5]},
                "custom_flight_time_range",
            ),
            ({"release_wait_range": [0.3, 0.1]}, "release_wait_range"),
            ({"noise_decay": 0.0}, "noise_decay"),
        ],
    )
    def test_bad_values_name_their_field(self, fields: dict, field: str) -> None:
        with pytest.raises(ValidationError) as caught:
            CatchConfig(**fields)
        assert caught.value.errors()[0]["loc"] == (field,)

    def test_workspace_error_says_what_does_not_fit(self) -> None:
        with pytest.raises(ValidationError, match=r"'hard'.*0\.55 m from the net's start.*workspace_width 0\.6"):
            CatchConfig(workspace_width=0.6, difficulty="hard")
        CatchConfig(workspace_width=0.6, difficulty="easy")  # easy's 0.3 m still fits

    def test_cross_field_rules(self) -> None:
        with pytest.raises(ValidationError, match="needs both custom_offset_range and custom_flight_time_range"):
            CatchConfig(difficulty="custom", custom_offset_range=[0.1, 0.2])
        with pytest.raises(ValidationError, match="only apply to difficulty 'custom'"):
            CatchConfig(difficulty="hard", custom_flight_time_range=[0.5, 0.6])
        with pytest.raises(ValidationError, match=r"unknown|Extra inputs"):
            CatchConfig(vmax=2.0)

    def test_cli_exits_2_naming_the_field(self) -> None:
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "fodmp_cli",
                "validate",
                str(REPO / "recipes" / "catch.yaml"),
                "--set",
                "env.difficulty=insane",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 2
        assert "env.difficulty" in result.stderr and "insane" in result.stderr
        assert "Traceback" not in result.stderr

    def test_mixed_cycles_levels_by_seed(self) -> None:
        config = CatchConfig()
        assert [config.level_for_seed(s).name for s in range(6)] == ["easy", "medium", "hard"] * 2
        eval_seeds = range(1_000_000, 1_000_060)
        counts = {name: sum(config.level_for_seed(s).name == name for s in eval_seeds) for name in LEVELS}
        assert counts == {"easy": 20, "medium": 20, "hard": 20}


# ------------------------------------------------------------------------------------------------ plugin


def test_plugin_is_registered_and_spec_describes_the_env() -> None:
    cls = registry.load_env("catch")
    assert cls is CatchPlugin
    spec = cls(cls.Config()).spec()
    assert spec.gym_id == GYM_ID == "fodmp/Catch-v0"
    assert spec.control_dt == 0.02 and spec.max_episode_steps == 100
    assert spec.record_shapes == RECORD_SHAPES and spec.obs_key == "obs" and spec.action_dim == 3
    mapping = spec.action_mapping
    assert (mapping.trajectory, mapping.trajectory_dim, mapping.command, mapping.initial_state) == (
        "ee_target",
        3,
        "velocity",
        "commanded",
    )
    assert spec.score_name == "catch_score"
    assert "rest" in spec.metadata["success_definition"]
    assert spec.metadata["versions"]["mujoco"].startswith("3.3")
    json.dumps(spec.metadata)  # stored with datasets and evals


def test_trajectory_mapping_is_exact_inverse() -> None:
    plugin = CatchPlugin(CatchConfig())
    env = plugin.make_env()
    obs, info = env.reset(seed=4)
    for _ in range(30):
        obs, *_, info = env.step(np.array([0.7, -0.3, 0.5], dtype=np.float32))
    record = plugin.record(obs, info)
    assert set(record) == set(RECORD_SHAPES) and all(v.dtype == np.float32 for v in record.values())
    action = np.array([0.4, -1.1, 0.25], dtype=np.float32)
    target = plugin.trajectory_target(record, action)
    np.testing.assert_allclose(target, record["ee_pos"] + action * 0.02, atol=1e-6)
    np.testing.assert_allclose(plugin.action_from_plan(target, np.zeros(3), record), action, atol=2e-4)
    y0, dy0 = plugin.measured_trajectory_state(record)
    np.testing.assert_array_equal(y0, record["ee_pos"])
    np.testing.assert_array_equal(dy0, record["ee_vel"])
    np.testing.assert_allclose(dy0, [0.7, -0.3, 0.5], atol=0.03)  # the net moves as commanded
    env.close()


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized:UserWarning")  # the action is in m/s
def test_gymnasium_env_checker_passes() -> None:
    env = gymnasium.make(GYM_ID, difficulty="hard")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert info["difficulty"] == "hard"
    env.close()


def test_make_env_overrides_and_refuses_unknown_keywords() -> None:
    plugin = CatchPlugin(CatchConfig())
    env = plugin.make_env(difficulty="easy", max_episode_steps=7)
    env.reset(seed=0)
    steps = 0
    truncated = terminated = False
    while not (truncated or terminated):
        *_, terminated, truncated, info = env.step(np.zeros(3))
        steps += 1
    assert steps == 7 and truncated and info["difficulty"] == "easy"
    with pytest.raises(ValueError, match="unknown keyword"):
        plugin.make_env(speed=3)
    with pytest.raises(ValueError, match="v_max"):
        plugin.make_env(v_max=-1.0)


# ------------------------------------------------------------------------------------------------ model


def test_model_sizes_and_timestep() -> None:
    env = make_env()
    model = env.model
    assert model.opt.timestep == pytest.approx(0.002)
    ball = model.body("ball").id
    assert model.body_mass[ball] == pytest.approx(BALL_MASS)
    assert model.geom("ball").size[0] == pytest.approx(BALL_RADIUS)
    ranges = np.array([model.jnt_range[model.joint(name).id] for name in ("slide_x", "slide_y", "slide_z")])
    np.testing.assert_allclose(ranges, [[-0.6, 0.6], [-0.3, 0.1], [-0.4, 0.4]])
    np.testing.assert_allclose(env.data.site_xpos[model.site("net_centre").id], START)


# ------------------------------------------------------------------------------------------------ physics


def test_free_flight_follows_the_ballistic_formula_and_lands_where_predicted() -> None:
    """A short throw, nothing in the way: the ball flies p0 + v0 t + g t^2 / 2 (up to semi-implicit Euler's
    g t h / 2) and touches the floor where and when that parabola does."""
    env = make_env(noise_pos_start=0.0, noise_pos_end=0.0, noise_vel_start=0.0, noise_vel_end=0.0, tracker="raw")
    p0, landing, t_land = np.array([0.1, 3.0, 1.2]), np.array([0.3, 1.0, BALL_RADIUS]), 0.7
    v0 = solve_release_velocity(p0, landing, t_land)
    obs, info = env.reset(options={"throw": released_throw(env, release_pos=p0.tolist(), release_vel=v0.tolist())})
    step = 0
    while True:
        obs, _, terminated, _, info = env.step(np.zeros(3))
        step += 1
        t = step * 0.02
        if terminated:
            break
        ideal = p0 + v0 * t + 0.5 * GRAVITY * t * t
        np.testing.assert_allclose(info["ball_pos"], ideal + 0.5 * GRAVITY * t * H, atol=1e-9)
        assert np.linalg.norm(info["ball_pos"] - ideal) < 0.01
        np.testing.assert_allclose(obs[0:3], info["ball_pos"], atol=1e-6)  # noise off: the estimate is exact
        np.testing.assert_allclose(obs[3:6], info["ball_vel"], atol=1e-6)
    assert info["failure"] == "floor" and not info["is_success"]
    # Euler's ball is h g t / 2 lower, so it lands a little early, within the control step of the landing
    assert t - 0.02 < t_land <= t
    assert np.linalg.norm(info["ball_pos"][:2] - landing[:2]) < 0.02 * np.linalg.norm(v0[:2])


def test_throw_passes_its_interception_point() -> None:
    env = make_env()
    throw = released_throw(env, release_pos=[0.1, 3.0, 1.2], intercept=[0.45, 0.0, 1.1], flight_time=0.6)
    env.reset(options={"throw": throw})
    for _ in range(30):
        _, _, terminated, _, info = env.step(np.array([-2.0, 0.0, 0.0]))  # out of the way
        assert not terminated
    np.testing.assert_allclose(info["ball_pos"], np.array([0.45, 0.0, 1.1]) + 0.5 * GRAVITY * 0.6 * H, atol=1e-9)


def test_release_solver_with_drag_lands_on_the_point() -> None:
    p0, target = np.array([0.2, 3.1, 1.3]), np.array([-0.4, 0.0, 1.2])
    for drag in (0.0, 0.02, 0.1):
        v0 = solve_release_velocity(p0, target, 0.55, drag)
        landed, _ = flight(p0, v0, 0.55, drag)
        np.testing.assert_allclose(landed, target, atol=1e-6)
    # drag slows the ball: the throw needs more speed than the ballistic one
    assert np.linalg.norm(solve_release_velocity(p0, target, 0.55, 0.02)) > np.linalg.norm(
        solve_release_velocity(p0, target, 0.55, 0.0)
    )


def test_simulated_drag_matches_the_drag_ode() -> None:
    env = make_env(air_drag=0.05)
    throw = released_throw(env, release_pos=[0.0, 3.0, 1.2], intercept=[0.3, 0.0, 1.0], flight_time=0.6)
    _, info = env.reset(options={"throw": throw})
    for _ in range(30):
        _, _, terminated, _, info = env.step(np.array([-2.0, 0.0, 0.0]))
        assert not terminated
    # 0.6 s of flight: the env (Euler, 2 ms) agrees with RK4 up to Euler's g t h / 2 and a millimetre
    np.testing.assert_allclose(info["ball_pos"], np.array([0.3, 0.0, 1.0]) + 0.5 * GRAVITY * 0.6 * H, atol=1.5e-3)
    no_drag, _ = flight(np.array([0.0, 3.0, 1.2]), np.asarray(info["throw"]["release_vel"]), 0.6, 0.0)
    assert np.linalg.norm(no_drag - [0.3, 0.0, 1.0]) > 0.05  # drag mattered


def test_speed_acceleration_and_workspace_limits_hold_under_saturating_commands() -> None:
    """One substep per env step, so every physics step of the net is checked."""
    env = make_env(control_dt=0.002, physics_dt=0.002, difficulty="easy", release_wait_range=[0.4, 0.4])
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    previous = np.zeros(3)
    command = np.zeros(3)
    low, high = START + np.array([-0.6, -0.3, -0.4]), START + np.array([0.6, 0.1, 0.4])
    max_speed = max_accel = 0.0
    for step in range(1500):
        if step % 40 == 0:  # a new saturating command every 80 ms: +-100 m/s per axis
            command = rng.choice([-100.0, 100.0], size=3)
        _, _, terminated, _, info = env.step(command)
        velocity, position = info["ee_vel"], info["ee_pos"]
        max_speed = max(max_speed, float(np.linalg.norm(velocity)))
        max_accel = max(max_accel, float(np.linalg.norm(velocity - previous)) / 0.002)
        previous = velocity
        assert np.all(position >= low - 1e-3) and np.all(position <= high + 1e-3)
        if terminated:  # the ball was released and fell (the net moves at random)
            env.reset(seed=step)
            previous = np.zeros(3)
    assert max_speed <= 2.0 + 1e-3
    assert max_accel <= 15.0 * 1.01
    assert max_speed > 1.9 and max_accel > 13.0  # the limits are reached, not just respected


def test_net_reaches_a_commanded_velocity_at_a_max() -> None:
    env = make_env(difficulty="easy", release_wait_range=[0.4, 0.4])
    env.reset(seed=0)
    speeds = []
    for _ in range(10):
        *_, info = env.step(np.array([0.0, 0.0, 1.5]))
        speeds.append(info["ee_vel"][2])
    # 1.5 m/s at 15 m/s^2 takes 0.1 s (5 steps); the servo lags the reference by ~1 ms
    assert speeds[1] == pytest.approx(0.6, abs=0.03)
    assert speeds[-1] == pytest.approx(1.5, abs=0.01)
    assert min_move_time(0.15, 2.0, 15.0) == pytest.approx(0.2, abs=1e-3)
    assert min_move_time(0.6, 2.0, 15.0) == pytest.approx(0.4333, abs=1e-3)
    assert reach_time(0.6, 2.0, 15.0) == pytest.approx(0.3667, abs=1e-3)


def test_resting_ball_stays_in_the_net_and_counts_as_a_catch() -> None:
    env = make_env(terminate_on_success=False)
    # "throw" the ball from rest just above the net's floor: it drops in and settles
    throw = released_throw(env, release_pos=[0.0, 0.0, 0.95], release_vel=[0.0, 0.0, 0.0])
    env.reset(options={"throw": throw})
    caught_at = None
    for step in range(75):
        phase = step * 0.02
        command = [0.5, 0.0, 0.0] if 0.3 < phase < 0.8 else [0.0, 0.0, 0.0]  # a gentle move with the ball in it
        _, _, terminated, _, info = env.step(np.array(command))
        assert not terminated and info["failure"] is None
        assert info["ball_in_net"], f"ball left the net at step {step}"
        if info["is_success"] and caught_at is None:
            caught_at = step
        assert info["score"] == (1.0 if info["is_success"] else pytest.approx(info["score"]))
    assert caught_at is not None and caught_at <= 12
    relative = info["ball_pos"] - info["ee_pos"]
    assert relative[2] == pytest.approx(-NET_INNER[2] / 2 + BALL_RADIUS, abs=0.005)  # on the net's floor
    assert info["ee_pos"][0] == pytest.approx(0.25, abs=0.03)  # the net did move


def test_ball_thrown_into_a_still_net_is_caught_and_terminates() -> None:
    env = make_env()
    throw = released_throw(env, release_pos=[0.1, 3.0, 1.2], intercept=[0.0, 0.0, 1.0], flight_time=0.6)
    env.reset(options={"throw": throw})
    steps = 0
    for steps in range(1, 101):  # noqa: B007 - the count is the result
        _, reward, terminated, _, info = env.step(np.zeros(3))
        if terminated:
            break
    assert info["is_success"] and info["failure"] is None and reward == 1.0
    assert 0.6 < steps * 0.02 < 1.0  # arrives at 0.6 s, rests within a few tenths


def test_ball_leaving_the_scene_fails() -> None:
    env = make_env()
    env.reset(options={"throw": released_throw(env, release_pos=[0.0, 3.0, 1.2], release_vel=[12.0, -1.0, 4.0])})
    for _ in range(100):
        _, _, terminated, _, info = env.step(np.zeros(3))
        if terminated:
            break
    assert info["failure"] == "out_of_bounds" and not info["is_success"]


def test_score_grades_a_near_miss_above_a_wild_one() -> None:
    def episode_score(intercept_x: float) -> float:
        env = make_env()
        throw = released_throw(env, release_pos=[0.0, 3.0, 1.2], intercept=[intercept_x, 0.0, 1.0], flight_time=0.6)
        _, info = env.reset(options={"throw": throw})
        best = info["score"]
        for _ in range(100):
            _, reward, terminated, _, info = env.step(np.zeros(3))
            best = max(best, reward)
            if terminated:
                break
        return best

    near, wild = episode_score(0.2), episode_score(0.5)
    assert 0.0 < wild < near < 0.9
    assert near == pytest.approx(0.9 * (1 - 0.2 / 0.5), abs=0.06)


# ------------------------------------------------------------------------------------------------ throws, seeds


def rollout(env: CatchEnv, actions: np.ndarray, **reset: object) -> tuple[list[np.ndarray], dict]:
    obs, info = env.reset(**reset)
    observations = [obs]
    for action in actions:
        obs, _, terminated, _, _ = env.step(action)
        observations.append(obs)
        if terminated:
            break
    return observations, info


def test_same_seed_same_episode_whatever_ran_before() -> None:
    actions = np.random.default_rng(1).uniform(-1, 1, size=(60, 3))
    env = make_env()
    first, info_a = rollout(env, actions, seed=11)
    rollout(env, actions, seed=12)
    second, info_b = rollout(make_env(), actions, seed=11)
    assert info_a["throw"] == info_b["throw"] and info_a["episode_seed"] == 11
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    _, info_c = rollout(env, actions, seed=14)
    assert info_c["throw"]["release_vel"] != info_a["throw"]["release_vel"]


def test_throw_from_info_replays_exactly() -> None:
    env = make_env()
    actions = np.random.default_rng(2).uniform(-1, 1, size=(60, 3))
    seeded, info = rollout(env, actions, seed=5)
    assert info["difficulty"] == "hard" == info["throw"]["level"]  # 5 % 3 == 2
    replayed, replay_info = rollout(env, actions, options={"throw": info["throw"]})
    assert replay_info["throw"] == info["throw"]
    for a, b in zip(seeded, replayed, strict=True):
        np.testing.assert_array_equal(a, b)


def test_drawn_throws_match_their_level() -> None:
    env = make_env()
    for seed in range(30):
        _, info = env.reset(seed=seed)
        throw = info["throw"]
        level = LEVELS[throw["level"]]
        assert level.offset[0] - 1e-9 <= throw["offset"] <= level.offset[1] + 1e-9
        assert level.flight_time[0] <= throw["flight_time"] <= level.flight_time[1]
        assert 0.1 <= throw["release_wait"] <= 0.4
        assert throw["intercept"][1] == 0.0 and abs(throw["release_pos"][1] - 3.0) <= 0.15
        # the throw's velocity takes the ball to its interception point after its flight time
        landed, _ = flight(np.asarray(throw["release_pos"]), np.asarray(throw["release_vel"]), throw["flight_time"])
        np.testing.assert_allclose(landed, throw["intercept"], atol=1e-9)
        assert throw["slack"] == pytest.approx(throw["flight_time"] - min_move_time(throw["offset"], 2.0, 15.0))
    hard = [env.reset(seed=s)[1]["throw"] for s in range(2, 60, 3)]
    assert max(t["slack"] for t in hard) < 0.11 and max(t["reach_slack"] for t in hard) < 0.22


def test_bad_throw_options_name_the_problem() -> None:
    env = make_env()
    with pytest.raises(ValueError, match=r"\['throw'\]\['intercept'\].*outside the workspace"):
        env.reset(
            options={
                "throw": {
                    "release_pos": [0, 3, 1.2],
                    "release_wait": 0.1,
                    "intercept": [0.9, 0, 1.0],
                    "flight_time": 0.6,
                }
            }
        )
    with pytest.raises(ValueError, match="needs 'release_vel', or 'intercept' and 'flight_time'"):
        env.reset(options={"throw": {"release_pos": [0, 3, 1.2], "release_wait": 0.1}})
    with pytest.raises(ValueError, match="spin"):
        env.reset(options={"throw": {"release_pos": [0, 3, 1.2], "release_wait": 0.1, "spin": 3}})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"ball": 1})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 finite numbers"):
        env.step(np.array([np.nan, 0.0, 0.0]))


# ------------------------------------------------------------------------------------------------ observation


def test_observation_before_and_after_release() -> None:
    env = make_env()
    obs, info = env.reset(seed=0)
    throw = info["throw"]
    np.testing.assert_array_equal(obs[0:3], np.float32(throw["release_pos"]))  # held: exact, still
    np.testing.assert_array_equal(obs[3:6], 0.0)
    np.testing.assert_allclose(obs[6:9], START, atol=1e-6)
    assert obs[12] == 0.0 and not info["released"]
    errors = []
    while True:
        obs, _, terminated, _, info = env.step(np.zeros(3))
        if info["released"]:
            assert obs[12] == 1.0
            errors.append((info["time_since_release"], np.linalg.norm(obs[3:6] - info["ball_vel"])))
        if terminated or len(errors) == 20:
            break
    assert errors[0][0] <= 0.02 + 1e-9
    assert all(e > 0 for _, e in errors)  # noisy from the first estimate on


def _estimate_errors(tracker: str) -> tuple[float, float]:
    """Std of the observation's x estimate error early (< 80 ms after release) and late (> 0.5 s) in flight."""
    env = make_env(difficulty="easy", tracker=tracker)
    early, late = [], []
    for seed in range(0, 60, 3):
        env.reset(seed=seed)
        for _ in range(60):
            obs, _, terminated, _, info = env.step(np.zeros(3))
            tau = info["time_since_release"]
            if tau is not None:
                (early if tau < 0.08 else late if tau > 0.5 else []).append(obs[0] - info["ball_pos"][0])
            if terminated:
                break
    return float(np.std(early)), float(np.std(late))


def test_detection_noise_shrinks_through_the_flight() -> None:
    std_early, std_late = _estimate_errors("raw")
    assert 0.015 < std_early < 0.04  # 0.03 at release, decaying over 0.15 s
    assert std_late < 0.009  # 0.005 late in flight
    assert std_late < std_early / 3


def test_the_filtered_estimate_is_better_than_the_detections_and_improves() -> None:
    raw_early, raw_late = _estimate_errors("raw")
    early, late = _estimate_errors("filtered")
    assert early < raw_early and late < raw_late / 2 and late < early / 3


# ------------------------------------------------------------------------------------------------ rendering


def test_render_and_render_episode() -> None:
    plugin = CatchPlugin(CatchConfig(render_size=64))
    env = plugin.make_env(render_mode="rgb_array")
    obs, info = env.reset(seed=2)
    frame = env.render()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    records = [plugin.record(obs, info)]
    for _ in range(5):
        obs, *_, info = env.step(np.array([1.0, 0.0, 0.0]))
        records.append(plugin.record(obs, info))
    env.close()
    episode = {key: np.stack([r[key] for r in records]) for key in RECORD_SHAPES}
    frames = list(plugin.render_episode(episode, seed=2, size=48))
    assert len(frames) == 6 and all(f.shape == (48, 48, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[-1])  # the net moved
    with pytest.raises(ValueError, match="ball_pos"):
        plugin.render_episode({"ee_pos": episode["ee_pos"]}, seed=2)


# ------------------------------------------------------------------------------------------------ collect


def test_collect_on_the_tiny_recipe(tmp_path: Path) -> None:
    out = tmp_path / "catch.zarr"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "fodmp_cli",
            "collect",
            str(REPO / "recipes" / "catch-tiny.yaml"),
            "--out",
            str(out),
            "--json",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["episodes"] == 4
    info = subprocess.run(
        [sys.executable, "-m", "fodmp_cli", "dataset", "info", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert info.returncode == 0, info.stderr
    text = info.stdout
    for key in ("obs", "ee_pos", "ee_vel", "ball_pos", "ee_target", "action"):
        assert f"data/{key}" in text or f'"{key}"' in text
