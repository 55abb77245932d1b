"""The MetaWorld env plugin: config, seeding, the set-point action mapping, the expert and rendering."""

from __future__ import annotations

import importlib.metadata
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before fodmp_metaworld imports mujoco
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env
from pydantic import ValidationError

from fodmp_cli import registry
from fodmp_cli.recipe import load_raw
from fodmp_metaworld import GYM_ID, RECORD_SHAPES, MetaWorldConfig, MetaWorldPlugin

REPO = Path(__file__).resolve().parents[2]
RECIPES = REPO / "recipes"
NINE_TASKS = [
    "reach",
    "push",
    "button-press",
    "dial-turn",
    "door-open",
    "handle-press",
    "peg-insert-side",
    "assembly",
    "hammer",
]


@pytest.fixture(scope="module")
def plugin() -> MetaWorldPlugin:
    return MetaWorldPlugin(MetaWorldConfig(task="reach-v3"))


@pytest.fixture(scope="module")
def env(plugin: MetaWorldPlugin) -> gymnasium.Env:
    """One reach env for the whole module: making one costs ~1 s (MT1 pre-generates 50 goals)."""
    made = plugin.make_env()
    yield made
    made.close()


def rollout(plugin: MetaWorldPlugin, env: gymnasium.Env, seed: int, actions: np.ndarray) -> list[dict]:
    obs, info = env.reset(seed=seed)
    records = [plugin.record(obs, info)]
    for action in actions:
        obs, _, _, truncated, info = env.step(action)
        records.append(plugin.record(obs, info))
        assert not truncated
    return records


# ------------------------------------------------------------------------------------------------ config


class TestConfig:
    def test_unknown_task_gets_a_hint(self) -> None:
        with pytest.raises(ValidationError, match=r"unknown MetaWorld task 'psh-v3'.*did you mean 'push-v3'"):
            MetaWorldConfig(task="psh-v3")

    def test_task_without_version_suffix_gets_a_hint(self) -> None:
        with pytest.raises(ValidationError, match=r"did you mean .*'door-open-v3'"):
            MetaWorldConfig(task="door-open")

    def test_exactly_one_of_task_and_suite(self) -> None:
        with pytest.raises(ValidationError, match=r"exactly one of 'task' or 'suite' \(both given\)"):
            MetaWorldConfig(task="push-v3", suite="easy")
        with pytest.raises(ValidationError, match=r"\(neither given\)"):
            MetaWorldConfig()

    def test_unknown_suite_camera_and_keys_are_errors(self) -> None:
        with pytest.raises(ValidationError, match="suite"):
            MetaWorldConfig(suite="extreme")
        with pytest.raises(ValidationError, match=r"no camera 'corner9'.*did you mean 'corner'"):
            MetaWorldConfig(task="push-v3", camera_name="corner9")
        with pytest.raises(ValidationError, match="max_episode_steps"):
            MetaWorldConfig(task="push-v3", max_episode_steps=501)  # MetaWorld raises past 500 steps
        with pytest.raises(ValidationError, match="extra"):
            MetaWorldConfig(task="push-v3", episode_steps=50)

    def test_suite_expands_to_per_task_configs(self) -> None:
        config = MetaWorldConfig(suite="hard", max_episode_steps=300)
        members = MetaWorldPlugin(config).suite()
        assert [label for label, _ in members] == ["peg-insert-side-v3", "assembly-v3", "hammer-v3"]
        for label, member in members:
            assert isinstance(member, MetaWorldConfig)
            assert member.task == label and member.suite is None and member.max_episode_steps == 300
            # a member config survives the JSON round trip collect workers use
            assert MetaWorldConfig.model_validate(member.model_dump(mode="json")) == member
        assert MetaWorldPlugin(MetaWorldConfig(task="push-v3")).suite() == []

    def test_suite_config_refuses_single_task_operations(self) -> None:
        suite = MetaWorldPlugin(MetaWorldConfig(suite="easy"))
        assert suite.spec().metadata["tasks"] == ["reach-v3", "push-v3", "button-press-v3"]
        with pytest.raises(ValueError, match=r"suite 'easy'.*suite\(\)"):
            suite.make_env()

    def test_found_through_the_entry_point(self) -> None:
        assert registry.load_env("metaworld") is MetaWorldPlugin

    @pytest.mark.parametrize("task", NINE_TASKS)
    def test_task_recipes(self, task: str) -> None:
        """A task recipe is a stub on recipes/base/metaworld.yaml: its name and task, the rest shared."""
        data = load_raw(RECIPES / f"metaworld-{task}.yaml")
        assert data["name"] == f"metaworld-{task}"
        env = dict(data["env"])
        assert env.pop("name") == "metaworld"
        assert MetaWorldConfig.model_validate(env).task == f"{task}-v3"
        assert data["data"]["episodes"] == 50 and data["eval"]["episodes"] == 50
        assert data["decoder"]["name"] == "prodmp"
        assert data["horizon"] == {"obs": 2, "pred": 16, "act": 8}
        assert yaml.safe_load((RECIPES / f"metaworld-{task}.yaml").read_text())["extends"] == "base/metaworld.yaml"

    @pytest.mark.parametrize("suite", ["easy", "medium", "hard"])
    def test_suite_recipes(self, suite: str) -> None:
        data = load_raw(RECIPES / f"metaworld-{suite}.yaml")
        env = dict(data["env"])
        assert env.pop("name") == "metaworld"
        assert MetaWorldConfig.model_validate(env).suite == suite
        assert "{task}" in data["data"]["path"]


# ------------------------------------------------------------------------------------------------ seeding


class TestSeeding:
    def test_same_seed_same_episode_whatever_came_before(self, env: gymnasium.Env) -> None:
        first, _ = env.reset(seed=11)
        env.reset(seed=12)
        env.reset()
        again, _ = env.reset(seed=11)
        np.testing.assert_array_equal(first, again)

    def test_different_seeds_move_goal_and_object(self, env: gymnasium.Env) -> None:
        observations = np.stack([env.reset(seed=seed)[0] for seed in range(6)])
        goals, objects = observations[:, 36:39], observations[:, 4:7]
        assert len(np.unique(goals.round(6), axis=0)) == 6
        assert len(np.unique(objects.round(6), axis=0)) == 6

    def test_same_seed_and_actions_replay_exactly(self, plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
        actions = np.random.default_rng(0).uniform(-1, 1, size=(40, 4)).astype(np.float32)
        first = rollout(plugin, env, 5, actions)
        second = rollout(plugin, env, 5, actions)
        for a, b in zip(first, second, strict=True):
            np.testing.assert_array_equal(a["obs"], b["obs"])

    def test_mt1_goal_mode_is_seeded_too(self) -> None:
        plugin = MetaWorldPlugin(MetaWorldConfig(task="reach-v3", goals="mt1"))
        env = plugin.make_env()
        try:
            first, _ = env.reset(seed=3)
            others = {tuple(env.reset(seed=seed)[0][36:39].round(6)) for seed in range(4, 14)}
            again, _ = env.reset(seed=3)
        finally:
            env.close()
        np.testing.assert_array_equal(first, again)
        assert len(others) > 1

    @pytest.mark.filterwarnings("ignore:.*infinity:UserWarning")  # object slots are unbounded by design
    def test_gymnasium_check_env(self) -> None:
        made = gymnasium.make(GYM_ID, task="push-v3", max_episode_steps=50)
        try:
            assert made.spec.max_episode_steps == 50
            check_env(made.unwrapped, skip_render_check=True)  # includes reset(seed) determinism checks
        finally:
            made.close()


# ------------------------------------------------------------------------------------------------ records


class TestRecordsAndSpec:
    def test_spec(self, plugin: MetaWorldPlugin) -> None:
        spec = plugin.spec()
        assert spec.gym_id == GYM_ID and spec.obs_key == "obs" and spec.action_dim == 4
        assert spec.control_dt == pytest.approx(0.0125)
        mapping = spec.action_mapping
        assert (mapping.trajectory, mapping.trajectory_dim, mapping.command, mapping.initial_state) == (
            "ee_target",
            4,
            "position",
            "commanded",
        )
        assert spec.metadata["versions"]["metaworld"] == importlib.metadata.version("metaworld")
        assert spec.metadata["expert"] == "metaworld.policies.SawyerReachV3Policy"

    def test_record_matches_spec(self, plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
        obs, info = env.reset(seed=0)
        assert info["is_success"] is False
        record = plugin.record(obs, info)
        assert {k: v.shape for k, v in record.items()} == RECORD_SHAPES == plugin.spec().record_shapes
        assert all(v.dtype == np.float32 for v in record.values())
        np.testing.assert_array_equal(record["ee_pos"], record["obs"][:3])
        with pytest.raises(ValueError, match=r"not made by MetaWorldPlugin\.make_env"):
            plugin.record(obs, {})

    def test_initial_state_is_the_resting_set_point(self, plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
        obs, info = env.reset(seed=1)
        y0, dy0 = plugin.measured_trajectory_state(plugin.record(obs, info))
        np.testing.assert_allclose(y0, [0.0, 0.6, 0.2, -1.0], atol=1e-6)  # hand_init_pos, gripper open
        np.testing.assert_array_equal(dy0, np.zeros(4))
        # the hand itself rests a few millimetres from its set-point
        assert 0.0 < np.linalg.norm(obs[:3] - y0[:3]) < 0.01

    def test_make_env_rejects_unknown_keywords(self, plugin: MetaWorldPlugin) -> None:
        with pytest.raises(ValueError, match=r"unknown keyword \['steps'\]"):
            plugin.make_env(steps=3)
        with pytest.raises(ValueError, match="max_episode_steps"):
            plugin.make_env(max_episode_steps=0)


# ------------------------------------------------------------------------------------------------ mapping


class TestActionMapping:
    def test_trajectory_target_is_the_next_command(self, plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
        """Oracle: MetaWorld itself. Large actions check action clipping; a long +z push checks the clip
        of the mocap to its bounds (z saturates at 0.5)."""
        rng = np.random.default_rng(1)
        actions = rng.uniform(-2, 2, size=(120, 4)).astype(np.float32)
        actions[60:, 2] = 1.5
        records = rollout(plugin, env, 2, actions)
        for before, action, after in zip(records[:-1], actions, records[1:], strict=True):
            target = plugin.trajectory_target(before, action)
            np.testing.assert_allclose(target, after["ee_command"], atol=1e-6)
        assert records[-1]["ee_command"][2] == pytest.approx(0.5)

    def test_round_trip(self, plugin: MetaWorldPlugin) -> None:
        rng = np.random.default_rng(2)
        for _ in range(50):
            command = np.concatenate([rng.uniform([-0.3, 0.5, 0.1], [0.3, 0.9, 0.4]), rng.uniform(-1, 1, 1)])
            record = {"ee_command": command.astype(np.float32)}
            action = rng.uniform(-1, 1, 4).astype(np.float32)
            target = plugin.trajectory_target(record, action)
            np.testing.assert_allclose(plugin.action_from_plan(target, np.zeros(4), record), action, atol=1e-4)
            # and the other way: a point within one step's reach is hit exactly
            point = command + np.concatenate([rng.uniform(-0.01, 0.01, 3), [0.0]])
            point[3] = rng.uniform(-1, 1)
            action = plugin.action_from_plan(point, np.zeros(4), record)
            np.testing.assert_allclose(plugin.trajectory_target(record, action), point, atol=1e-6)

    def test_far_targets_saturate(self, plugin: MetaWorldPlugin) -> None:
        record = {"ee_command": np.array([0.0, 0.6, 0.2, -1.0], np.float32)}
        action = plugin.action_from_plan(np.array([0.5, 0.6, -0.2, 3.0]), np.zeros(4), record)
        np.testing.assert_allclose(action, [1.0, 0.0, -1.0, 1.0], atol=1e-4)  # float32 set-point round-off
        assert action.dtype == np.float32

    def test_expert_trajectory_replayed_as_a_plan_succeeds(self, plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
        """The stored trajectory of a demonstration, executed through action_from_plan, is the demonstration."""
        expert = plugin.make_expert()
        obs, info = env.reset(seed=21)
        targets, actions = [], []
        while not info["is_success"]:
            record = plugin.record(obs, info)
            actions.append(expert.act(obs, info, env))
            targets.append(plugin.trajectory_target(record, actions[-1]))
            obs, _, _, truncated, info = env.step(actions[-1])
            assert not truncated
        obs, info = env.reset(seed=21)
        for step, target in enumerate(targets):
            action = plugin.action_from_plan(target, np.zeros(4), plugin.record(obs, info))
            np.testing.assert_allclose(action, actions[step], atol=1e-4)
            obs, _, _, _, info = env.step(action)
        assert info["is_success"]

    def test_straight_line_plan_moves_the_hand_along_it(self, plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
        obs, info = env.reset(seed=4)
        record = plugin.record(obs, info)
        y0, _ = plugin.measured_trajectory_state(record)
        offset = 0.10 * np.array([0.5, 0.6, 0.5]) / np.linalg.norm([0.5, 0.6, 0.5])  # 10 cm
        steps = 16  # 6.25 mm per step, within one step's reach (1 cm per axis)
        plan = [np.concatenate([y0[:3] + k / steps * offset, [-1.0]]) for k in range(1, steps + 1)]
        plan += [plan[-1]] * 20  # hold the end point while the hand catches up
        hand_start = record["ee_pos"].astype(np.float64)
        direction = offset / np.linalg.norm(offset)
        progress, off_line, command_error = [], [], []
        for k, point in enumerate(plan):
            action = plugin.action_from_plan(point, np.zeros(4), record)
            obs, _, terminated, _, info = env.step(action)
            assert not terminated
            record = plugin.record(obs, info)
            moved = record["ee_pos"] - hand_start
            progress.append(moved @ direction)
            off_line.append(np.linalg.norm(moved - (moved @ direction) * direction))
            command_error.append(np.linalg.norm(record["ee_command"][:3] - plan[k][:3]))
        assert max(command_error) < 1e-6  # the set-point follows the plan exactly
        assert max(off_line) < 0.01  # the hand stays within 1 cm of the line
        assert np.all(np.diff(progress) > -1e-3)  # and moves forward along it
        assert 0.09 < progress[-1] < 0.105


# ------------------------------------------------------------------------------------------------ expert


def tiny_recipe() -> dict:
    return yaml.safe_load((RECIPES / "metaworld-reach-tiny.yaml").read_text())


def test_reach_expert_succeeds_within_the_tiny_episode_length(plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
    from fodmp_cli.data.seeds import episode_seed

    recipe = tiny_recipe()
    limit = recipe["env"]["max_episode_steps"]
    expert = plugin.make_expert()
    # the seeds fodmp collect uses for this recipe, plus a few more for margin
    seeds = [episode_seed(recipe.get("seed", 0), attempt) for attempt in range(recipe["data"]["episodes"] + 4)]
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        expert.reset(env, seed)
        for _ in range(limit):
            action = expert.act(obs, info, env)
            assert action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)
            obs, _, terminated, _, info = env.step(action)
            if info["is_success"]:
                assert terminated  # terminate_on_success is the default
                break
        else:
            pytest.fail(f"reach expert did not succeed within {limit} steps from seed {seed}")


# ------------------------------------------------------------------------------------------------ render


def test_render_episode_replays_a_recorded_episode(plugin: MetaWorldPlugin, env: gymnasium.Env) -> None:
    expert = plugin.make_expert()
    obs, info = env.reset(seed=9)
    observations, actions = [obs.astype(np.float32)], []
    for _ in range(25):
        actions.append(expert.act(obs, info, env))
        obs, *_, info = env.step(actions[-1])
        observations.append(obs.astype(np.float32))
    episode = {"obs": np.stack(observations[:-1]), "action": np.stack(actions)}
    frames = list(plugin.render_episode(episode, seed=9, size=64))
    assert len(frames) == len(actions) + 1
    for frame in frames:
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert frames[0].std() > 10  # a scene, not a blank buffer
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.1  # the arm moved
    with pytest.raises(ValueError, match=r"reset\(seed=10\) does not reproduce"):
        list(plugin.render_episode(episode, seed=10, size=64))
    with pytest.raises(ValueError, match="'action'"):
        plugin.render_episode({"obs": episode["obs"]}, seed=9)
