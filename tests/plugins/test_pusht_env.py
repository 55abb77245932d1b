"""Push-T env and plugin: physics invariants, coverage, determinism, observations, rendering, contract."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium
import numpy as np
import pydantic
import pytest

import fodmp_pusht
from fodmp_cli.registry import load_env
from fodmp_pusht import geometry
from fodmp_pusht.env import PushTEnv, initial_state
from fodmp_pusht.physics import PushTSim

GOAL_STATE = [100.0, 100.0, 256.0, 256.0, np.pi / 4]


def _plugin(**options: object) -> fodmp_pusht.PushTPlugin:
    cls = load_env("pusht")
    return cls(cls.Config(**options))


# ------------------------------------------------------------------------------------------------ physics
def test_block_model_keeps_the_originals_quirks() -> None:
    sim = PushTSim()
    assert sim.block.mass == pytest.approx(1.0)
    assert sim.block.moment == pytest.approx(3000.0)
    assert tuple(sim.block.center_of_gravity) == pytest.approx((0.0, 45.0))
    assert sim.space.damping == 0.0
    assert all(shape.friction == 0.0 for shape in sim.block.shapes)


def test_untouched_block_stays_put() -> None:
    env = PushTEnv(obs_mode="state")
    start = [60.0, 60.0, 300.0, 320.0, 1.1]
    obs, _ = env.reset(options={"reset_to_state": start})
    for _ in range(100):
        obs, *_ = env.step(np.array([60.0, 60.0]))
    np.testing.assert_allclose(obs, start, atol=1e-9)


def test_agent_tracks_a_fixed_target_and_settles() -> None:
    env = PushTEnv(obs_mode="state")
    env.reset(options={"reset_to_state": [100.0, 100.0, 400.0, 120.0, 0.0]})
    target = np.array([300.0, 200.0])
    for _ in range(25):
        _, _, _, _, info = env.step(target)
    np.testing.assert_allclose(info["agent_pos"], target, atol=0.5)
    assert np.linalg.norm(info["agent_vel"]) < 5.0  # px/s
    np.testing.assert_allclose(info["block_pose"], [400.0, 120.0, 0.0], atol=1e-9)


def test_centred_push_translates_the_block_without_turning_it() -> None:
    env = PushTEnv(obs_mode="state")
    # agent above the bar's middle, pushing straight down (+y) through the centre of gravity
    _, info0 = env.reset(options={"reset_to_state": [256.0, 200.0, 256.0, 250.0, 0.0]})
    contacts = 0
    for step in range(1, 11):
        _, _, _, _, info = env.step(np.array([256.0, 200.0 + 6.0 * step]))
        contacts += info["n_contacts"]
    assert info["block_pose"][1] > info0["block_pose"][1] + 10.0
    assert info["block_pose"][0] == pytest.approx(256.0, abs=1e-6)
    assert info["block_pose"][2] == pytest.approx(0.0, abs=1e-6)
    assert contacts > 0


# ------------------------------------------------------------------------------------------------ coverage
def test_goal_pose_is_full_coverage_and_success() -> None:
    env = PushTEnv(obs_mode="state")
    _, info = env.reset(options={"reset_to_state": GOAL_STATE})
    assert info["coverage"] == pytest.approx(1.0, abs=1e-9)
    assert info["is_success"]
    _, reward, terminated, truncated, info = env.step(np.array(GOAL_STATE[:2]))
    assert reward == pytest.approx(1.0)
    assert terminated and not truncated and info["is_success"]


def test_coverage_falls_off_with_pose_error() -> None:
    goal = geometry.GOAL_POSE
    assert geometry.coverage(goal + np.array([3.0, 0.0, 0.0])) < geometry.SUCCESS_COVERAGE
    assert geometry.coverage(goal + np.array([0.5, 0.0, 0.0])) > geometry.SUCCESS_COVERAGE
    assert geometry.coverage(goal + np.array([300.0, 0.0, 0.0])) == 0.0
    assert geometry.normalized_reward(0.5) == pytest.approx(0.5 / 0.95)
    assert geometry.normalized_reward(0.99) == 1.0


def test_no_termination_when_disabled() -> None:
    env = PushTEnv(obs_mode="state", terminate_on_success=False)
    env.reset(options={"reset_to_state": GOAL_STATE})
    _, _, terminated, _, info = env.step(np.array(GOAL_STATE[:2]))
    assert info["is_success"] and not terminated


# ------------------------------------------------------------------------------------------------ seeding
def test_seeded_reset_is_diffusion_policys_initial_state() -> None:
    env = PushTEnv(obs_mode="state")
    for seed in (0, 1, 12345):
        obs, _ = env.reset(seed=seed)
        expected = initial_state(seed)
        expected[4] %= 2 * np.pi
        np.testing.assert_allclose(obs, expected, atol=1e-12)
        assert 50 <= obs[0] < 450 and 50 <= obs[1] < 450
        assert 100 <= obs[2] < 400 and 100 <= obs[3] < 400


def test_same_seed_same_episode() -> None:
    rng = np.random.default_rng(3)
    actions = rng.uniform(0, 512, size=(40, 2))
    runs = []
    for _ in range(2):
        env = PushTEnv(obs_mode="keypoints")
        obs, _ = env.reset(seed=7)
        trace = [obs]
        for action in actions:
            obs, reward, *_ = env.step(action)
            trace.append(np.append(obs, reward))
        runs.append(trace)
    assert np.array_equal(runs[0][0], runs[1][0])
    for a, b in zip(runs[0], runs[1], strict=True):
        assert np.array_equal(a, b)


def test_unseeded_resets_follow_the_first_seed() -> None:
    first, second = PushTEnv(), PushTEnv()
    first.reset(seed=5)
    second.reset(seed=5)
    assert np.array_equal(first.reset()[0], second.reset()[0])
    other = PushTEnv()
    other.reset(seed=6)
    assert not np.array_equal(first.reset()[0], other.reset()[0])


# ------------------------------------------------------------------------------------------------ observations
def test_observation_shapes_per_mode() -> None:
    for mode, dim in (("state", 5), ("keypoints", 20)):
        env = PushTEnv(obs_mode=mode)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (dim,) and obs.dtype == np.float64
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(env.action_space.sample())
        assert obs.shape == (dim,)


def test_reset_to_state_is_exact_and_keypoints_follow_the_block() -> None:
    state = [123.25, 321.5, 200.125, 310.75, 2.5]
    env = PushTEnv(obs_mode="state")
    obs, info = env.reset(options={"reset_to_state": state})
    np.testing.assert_array_equal(obs, state)
    np.testing.assert_array_equal(info["block_pose"], state[2:])
    kp_env = PushTEnv(obs_mode="keypoints")
    kp_obs, _ = kp_env.reset(options={"reset_to_state": state})
    np.testing.assert_allclose(kp_obs[:18].reshape(9, 2), geometry.keypoints(np.array(state[2:])))
    np.testing.assert_array_equal(kp_obs[18:], state[:2])


def test_keypoints_are_nine_distinct_points_on_the_t() -> None:
    local = geometry.LOCAL_KEYPOINTS
    assert local.shape == (9, 2)
    assert len({tuple(p) for p in local.tolist()}) == 9
    outline = geometry.block_polygon(np.zeros(3))
    from shapely.geometry import Point

    assert all(outline.contains(Point(p)) for p in local)


def test_bad_inputs_name_the_problem() -> None:
    with pytest.raises(ValueError, match="obs_mode"):
        PushTEnv(obs_mode="pixels")  # type: ignore[arg-type]
    env = PushTEnv()
    with pytest.raises(ValueError, match="reset_to_state"):
        env.reset(options={"reset_to": [0, 0, 0, 0, 0]})
    with pytest.raises(ValueError, match="5 finite numbers"):
        env.reset(options={"reset_to_state": [1, 2, 3]})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step(np.array([1.0, np.nan]))


# ------------------------------------------------------------------------------------------------ rendering
def test_render_returns_an_rgb_frame_of_the_chosen_size() -> None:
    env = PushTEnv(render_mode="rgb_array", render_size=80)
    env.reset(options={"reset_to_state": [100.0, 100.0, 300.0, 300.0, 0.3]})
    env.step(np.array([120.0, 110.0]))
    frame = env.render()
    assert frame is not None and frame.shape == (80, 80, 3) and frame.dtype == np.uint8
    # goal (green), block (slate) and agent (blue) are all drawn
    assert (frame[..., 1] > frame[..., 0] + 60).any()
    assert ((frame[..., 2] > 180) & (frame[..., 0] < 120)).any()
    assert env.render_frame(512).shape == (512, 512, 3)


def test_gymnasium_make_after_import() -> None:
    assert fodmp_pusht.GYM_ID in gymnasium.registry
    env = gymnasium.make("fodmp/PushT-v0", obs_mode="state", max_episode_steps=5)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (5,)
    truncated = False
    for step in range(5):
        _, _, terminated, truncated, _ = env.step(np.array([50.0, 50.0]))
        assert not terminated
        assert truncated == (step == 4)
    env.close()
    # gymnasium's "module:id" form imports the plugin itself
    qualified = gymnasium.make("fodmp_pusht:fodmp/PushT-v0")
    assert qualified.spec is not None and qualified.spec.max_episode_steps == 300
    qualified.close()


def test_pose_functions_reject_malformed_poses() -> None:
    with pytest.raises(ValueError, match="block pose"):
        geometry.coverage(np.zeros(6))


# ------------------------------------------------------------------------------------------------ plugin
def test_plugin_config_rejects_unknown_keys_and_bad_values() -> None:
    cls = load_env("pusht")
    assert cls is fodmp_pusht.PushTPlugin
    with pytest.raises(pydantic.ValidationError, match="obs_moed"):
        cls.Config.model_validate({"obs_moed": "state"})
    with pytest.raises(pydantic.ValidationError):
        cls.Config.model_validate({"obs_mode": "pixels"})
    with pytest.raises(pydantic.ValidationError):
        cls.Config.model_validate({"max_episode_steps": 0})
    assert cls.Config().obs_mode == "keypoints"


@pytest.mark.parametrize("mode", ["state", "keypoints"])
def test_plugin_records_match_its_spec(mode: str) -> None:
    plugin = _plugin(obs_mode=mode, max_episode_steps=7)
    spec = plugin.spec()
    assert spec.gym_id == "fodmp/PushT-v0" and spec.control_dt == pytest.approx(0.1)
    assert spec.action_dim == 2 and spec.max_episode_steps == 7
    assert spec.action_mapping.trajectory == "action" and spec.action_mapping.trajectory_dim == 2
    assert spec.score_name == "max_coverage"
    assert spec.metadata["pymunk"] and spec.metadata["shapely"]
    env = plugin.make_env()
    obs, info = env.reset(seed=2)
    steps = 0
    done = False
    while not done:
        record = plugin.record(obs, info)
        assert set(record) == set(spec.record_shapes)
        for key, value in record.items():
            assert value.shape == spec.record_shapes[key], key
        np.testing.assert_allclose(record[spec.obs_key], obs, rtol=1e-6, atol=1e-3)
        np.testing.assert_allclose(record["keypoint"], geometry.keypoints(info["block_pose"]), atol=1e-3)
        action = np.array([200.0, 250.0])
        np.testing.assert_array_equal(plugin.trajectory_target(record, action), action)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        done = terminated or truncated
    assert steps == 7


def test_plugin_action_score_and_measured_state() -> None:
    plugin = _plugin()
    record = {"agent_pos": np.array([10.0, 20.0]), "agent_vel": np.array([1.0, -2.0])}
    np.testing.assert_array_equal(plugin.action_from_plan(np.array([-5.0, 600.0]), np.zeros(2), record), [0, 512])
    y0, dy0 = plugin.measured_trajectory_state(record)
    np.testing.assert_array_equal(y0, [10.0, 20.0])
    np.testing.assert_array_equal(dy0, [1.0, -2.0])
    assert plugin.score({"coverage": 0.475}) == pytest.approx(0.5)
    assert plugin.score({"coverage": 0.97}) == 1.0
    assert plugin.is_success({"is_success": True}) and not plugin.is_success({"is_success": False})


def test_render_episode_replays_stored_states() -> None:
    plugin = _plugin()
    states = np.array([[100.0, 100.0, 300.0, 300.0, 0.1], [400.0, 400.0, 256.0, 256.0, np.pi / 4]])
    frames = list(plugin.render_episode({"state": states, "action": states[:, :2]}, seed=0, size=48))
    assert len(frames) == 2
    assert all(f.shape == (48, 48, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])
    with pytest.raises(ValueError, match="'state'"):
        list(plugin.render_episode({"action": states[:, :2]}, seed=0))
