"""``fodmp collect`` on a test-only env plugin (tests/fixtures/toy_env_plugin), then on the real envs."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fodmp_cli.cli import main
from fodmp_cli.data.replay_buffer import ReplayBuffer
from fodmp_cli.data.seeds import SEED_SCHEME, episode_seed
from fodmp_cli.errors import StageError, UserError
from fodmp_cli.progress import ProgressBar
from fodmp_cli.recipe import load_recipe
from fodmp_cli.stages.collect import collect, env_digest

REPO = Path(__file__).resolve().parents[1]
TOY_PLUGIN = Path(__file__).resolve().parent / "fixtures" / "toy_env_plugin"
FODMP = str(Path(sys.executable).with_name("fodmp"))


@pytest.fixture
def toy_env(monkeypatch: pytest.MonkeyPatch) -> Path:
    """Put the toy plugin distribution on sys.path (this process, spawned workers) and PYTHONPATH."""
    monkeypatch.syspath_prepend(str(TOY_PLUGIN))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(TOY_PLUGIN), os.environ.get("PYTHONPATH")) if p))
    return TOY_PLUGIN


def write_recipe(tmp_path: Path, name: str = "toy", episodes: int = 4, seed: int = 0, **env: Any) -> Path:
    recipe = {
        "name": name,
        "seed": seed,
        "env": {"name": "toyreach", **env},
        "decoder": {"name": "chunk"},
        "data": {"path": str(tmp_path / "runs" / "{name}" / "data.zarr"), "episodes": episodes},
    }
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(recipe))
    return path


def run(recipe_path: Path, *overrides: str, **kwargs: Any) -> dict[str, Any]:
    return collect(load_recipe(recipe_path, list(overrides)), quiet=True, **kwargs)


def contents(path: str | Path) -> dict[str, Any]:
    """Everything a dataset holds that must be reproducible (not creation time or config attrs)."""
    buffer = ReplayBuffer.open(path)
    out: dict[str, Any] = {f"data/{key}": buffer.array(key) for key in buffer.keys}
    for name in buffer.meta_keys:
        out[f"meta/{name}"] = buffer.meta(name)
    out["dropped"] = buffer.dropped_attempts()
    return out


def assert_same_contents(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert sorted(a) == sorted(b)
    for key in a:
        if isinstance(a[key], np.ndarray):
            assert a[key].dtype == b[key].dtype, key
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        else:
            assert a[key] == b[key], key


# --------------------------------------------------------------------------------------------------
# What gets stored
# --------------------------------------------------------------------------------------------------


def test_collect_stores_expert_episodes(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=4)
    summary = run(recipe_path)
    store = tmp_path / "runs" / "toy" / "data.zarr"
    assert summary["paths"] == [str(store)]
    assert summary["episodes"] == 4 and summary["attempts"] == 4 and summary["success_rate"] == 1.0
    buffer = ReplayBuffer.open(store)
    assert buffer.n_episodes == 4 and summary["steps"] == buffer.n_steps
    assert buffer.keys == ["action", "pos", "state", "target"]
    assert buffer.shapes == {"action": (2,), "pos": (2,), "state": (4,), "target": (2,)}
    assert buffer.episode_seeds.tolist() == [episode_seed(0, i) for i in range(4)]
    assert buffer.episode_success.all()
    for index in range(4):
        episode = buffer.episode(index)
        # the trajectory key holds plugin.trajectory_target(record, action): here pos + delta action
        np.testing.assert_allclose(episode["target"], episode["pos"] + episode["action"], atol=1e-6)
        # the env terminates on success, so success happened at the last step
        assert buffer.meta("episode_success_step")[index] == len(episode["action"]) - 1
        final = episode["target"][-1]
        assert np.linalg.norm(final - episode["state"][-1, 2:]) < 0.05
    attrs = buffer.attrs
    recipe = load_recipe(recipe_path)
    assert attrs["env"]["name"] == "toyreach"
    assert attrs["env"]["config"] == {k: v for k, v in recipe.resolved()["env"].items() if k != "name"}
    assert attrs["env"]["digest"] == recipe.section_digest(["env"]) == env_digest("toyreach", attrs["env"]["config"])
    assert attrs["recipe"]["env_digest"] == recipe.section_digest(["env"])
    assert attrs["env"]["metadata"] == {"packages": {"fodmp-toyenv": "0.1.0"}}
    assert attrs["env"]["spec"]["action_mapping"]["trajectory"] == "target"
    assert attrs["collect"] == {
        "seed": 0,
        "episodes": 4,
        "keep_failures": False,
        "max_episode_steps": 20,
        "seed_scheme": SEED_SCHEME,
    }
    assert attrs["versions"]["fodmp"] and attrs["created"]


def test_absolute_actions_store_no_separate_trajectory_key(tmp_path: Path, toy_env: Path) -> None:
    run(write_recipe(tmp_path, episodes=2, action_mode="absolute"))
    buffer = ReplayBuffer.open(tmp_path / "runs" / "toy" / "data.zarr")
    assert buffer.keys == ["action", "pos", "state"]


def test_failed_attempts_are_dropped_and_replaced(tmp_path: Path, toy_env: Path) -> None:
    summary = run(write_recipe(tmp_path, episodes=6, speed=0.08))
    buffer = ReplayBuffer.open(summary["paths"][0])
    dropped = buffer.dropped_attempts()
    assert buffer.n_episodes == 6 and buffer.episode_success.all()
    assert dropped, "speed 0.08 in 20 steps must fail for some seeds"
    attempts = buffer.meta("episode_attempt").tolist()
    assert sorted(attempts + [a for a, _ in dropped]) == list(range(summary["attempts"]))
    assert all(seed == episode_seed(0, attempt) for attempt, seed in dropped)
    assert buffer.episode_seeds.tolist() == [episode_seed(0, a) for a in attempts]
    assert summary["success_rate"] == pytest.approx(6 / summary["attempts"])


def test_keep_failures_stores_every_attempt(tmp_path: Path, toy_env: Path) -> None:
    summary = run(write_recipe(tmp_path, episodes=6, speed=0.08), "data.keep_failures=true")
    buffer = ReplayBuffer.open(summary["paths"][0])
    assert buffer.n_episodes == summary["attempts"] > 6
    assert int(buffer.episode_success.sum()) == 6 and buffer.dropped_attempts() == []
    failed = ~buffer.episode_success
    assert (buffer.meta("episode_success_step")[failed] == -1).all()
    assert (buffer.episode_lengths[failed] == 20).all()  # failures run to max_steps


def test_hopeless_expert_gives_up_after_the_attempt_cap(tmp_path: Path, toy_env: Path) -> None:
    with pytest.raises(StageError, match=r"only 0 of 2 episodes succeeded within 10 attempts \(success rate 0\.0%"):
        run(write_recipe(tmp_path, episodes=2, speed=0.0))
    assert len(ReplayBuffer.open(tmp_path / "runs" / "toy" / "data.zarr").dropped_attempts()) == 10


def test_seed_flag_changes_the_seed_sequence(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=2)
    assert main(["collect", str(recipe_path), "--seed", "7", "--quiet", "--out", str(tmp_path / "s7.zarr")]) == 0
    buffer = ReplayBuffer.open(tmp_path / "s7.zarr")
    assert buffer.episode_seeds.tolist() == [episode_seed(7, 0), episode_seed(7, 1)]
    assert buffer.attrs["collect"]["seed"] == 7


# --------------------------------------------------------------------------------------------------
# Determinism and resume
# --------------------------------------------------------------------------------------------------


def test_same_dataset_with_one_and_two_workers(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=6, speed=0.08)
    one = run(recipe_path, f"data.path={tmp_path / 'one.zarr'}")
    two = run(recipe_path, f"data.path={tmp_path / 'two.zarr'}", "data.workers=2")
    assert one["attempts"] == two["attempts"]
    assert_same_contents(contents(tmp_path / "one.zarr"), contents(tmp_path / "two.zarr"))


def test_existing_store_is_refused_without_resume(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=1)
    run(recipe_path)
    with pytest.raises(UserError, match="exists; pass --resume to continue or choose another --out"):
        run(recipe_path)


def test_resume_continues_the_same_seed_sequence(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=3, speed=0.08)
    run(recipe_path)
    first = contents(tmp_path / "runs" / "toy" / "data.zarr")
    again = run(recipe_path, resume=True)
    assert again["new_episodes"] == 0  # already complete: nothing to do
    extended = run(recipe_path, "data.episodes=7", resume=True)
    assert extended["new_episodes"] == 4 and extended["episodes"] == 7
    fresh = run(recipe_path, "data.episodes=7", f"data.path={tmp_path / 'fresh.zarr'}")
    assert fresh["attempts"] == extended["attempts"]
    resumed = contents(tmp_path / "runs" / "toy" / "data.zarr")
    assert_same_contents(resumed, contents(tmp_path / "fresh.zarr"))
    ends = first["meta/episode_ends"]
    np.testing.assert_array_equal(resumed["data/state"][: ends[-1]], first["data/state"])


def test_resume_refuses_a_store_of_another_config(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=1, speed=0.2)
    run(recipe_path)
    with pytest.raises(UserError, match=r"env\.config\.speed: store has 0\.2, recipe has 0\.3") as info:
        run(recipe_path, "env.speed=0.3", "seed=4", resume=True)
    assert "collect.seed: store has 0, recipe has 4" in str(info.value)


def test_resume_refuses_a_store_not_written_by_collect(tmp_path: Path, toy_env: Path) -> None:
    import zarr

    path = tmp_path / "runs" / "toy" / "data.zarr"
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    root.require_group("data")
    root.require_group("meta").create_array("episode_ends", shape=(0,), dtype="int64")
    with pytest.raises(UserError, match="not written by fodmp collect"):
        run(write_recipe(tmp_path, episodes=1), resume=True)


# --------------------------------------------------------------------------------------------------
# Suites, plugin failures
# --------------------------------------------------------------------------------------------------


def test_suite_collects_every_member_into_its_own_store(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=2, tasks={"left": -0.5, "right": 0.5})
    summary = run(recipe_path)
    base = tmp_path / "runs" / "toy"
    assert summary["paths"] == [str(base / "data-left.zarr"), str(base / "data-right.zarr")]
    assert summary["episodes"] == 4
    left, right = (ReplayBuffer.open(p) for p in summary["paths"])
    assert left.attrs["env"]["suite_label"] == "left" and left.attrs["env"]["config"]["goal_offset"] == -0.5
    assert right.attrs["env"]["config"]["tasks"] == {}
    assert left.array("state")[:, 2:].mean() < right.array("state")[:, 2:].mean()

    templated = run(recipe_path, f"data.path={tmp_path / '{task}' / 'set.zarr'}")
    assert templated["paths"] == [str(tmp_path / "left" / "set.zarr"), str(tmp_path / "right" / "set.zarr")]
    with pytest.raises(UserError, match=r"exists; pass --resume"):  # one member existing refuses all
        run(recipe_path)


def test_task_placeholder_needs_a_suite(tmp_path: Path, toy_env: Path) -> None:
    with pytest.raises(UserError, match=r"contains \{task\}, but env 'toyreach' is not a suite"):
        run(write_recipe(tmp_path, episodes=1), f"data.path={tmp_path / '{task}.zarr'}")


@pytest.mark.parametrize("workers", [1, 2])
def test_plugin_failure_is_a_stage_error_naming_the_seed(tmp_path: Path, toy_env: Path, workers: int) -> None:
    crash = episode_seed(0, 1)
    recipe_path = write_recipe(tmp_path, episodes=3, crash_seed=crash)
    with pytest.raises(StageError, match=rf"failed in attempt 1 \(seed {crash}\): RuntimeError: toy env told to crash"):
        run(recipe_path, f"data.workers={workers}")


# --------------------------------------------------------------------------------------------------
# The CLI, and a real crash
# --------------------------------------------------------------------------------------------------


def test_cli_json_summary_and_exit_codes(tmp_path: Path, toy_env: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recipe_path = write_recipe(tmp_path, episodes=2)
    out = tmp_path / "cli.zarr"
    assert main(["collect", str(recipe_path), "--out", str(out), "--episodes", "3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["paths"] == [str(out)] and summary["episodes"] == 3
    assert {"steps", "success_rate", "seconds", "episodes_per_minute"} <= set(summary)
    assert ReplayBuffer.open(out).attrs["collect"]["episodes"] == 3

    assert main(["collect", str(recipe_path), "--out", str(out)]) == 2
    assert "exists; pass --resume" in capsys.readouterr().err
    assert main(["collect", str(recipe_path), "--out", str(out), "--resume", "--episodes", "4", "--quiet"]) == 0
    assert "4 episodes" in capsys.readouterr().out
    assert main(["collect", str(tmp_path / "missing.yaml")]) == 2
    hopeless = write_recipe(tmp_path, name="hopeless", episodes=1, speed=0.0)
    assert main(["collect", str(hopeless), "--quiet"]) == 1
    assert "only 0 of 1 episodes succeeded" in capsys.readouterr().err


def test_cli_usage_error_is_exit_code_2(tmp_path: Path, toy_env: Path) -> None:
    assert main(["collect", str(write_recipe(tmp_path)), "--episodes", "0"]) == 2


def _wait_for_episodes(path: Path, count: int, proc: subprocess.Popen, timeout: float = 90.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"collect ended early: {proc.communicate()}"
        if path.exists():
            n = ReplayBuffer.open(path).n_episodes
            if n >= count:
                return n
        time.sleep(0.05)
    raise AssertionError(f"{path} did not reach {count} episodes in {timeout} s")


def test_sigkill_then_resume_keeps_completed_episodes(tmp_path: Path, toy_env: Path) -> None:
    """A real `fodmp collect` process (2 workers) killed with SIGKILL mid-way, then --resume (1 worker)."""
    episodes = 10
    recipe_path = write_recipe(tmp_path, episodes=episodes, speed=0.08, step_sleep=0.02)
    store = tmp_path / "runs" / "toy" / "data.zarr"
    proc = subprocess.Popen(
        [FODMP, "collect", str(recipe_path), "--workers", "2", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group, so the test can clean up orphaned workers
    )
    try:
        _wait_for_episodes(store, 3, proc)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        with contextlib.suppress(ProcessLookupError):  # workers orphaned by the kill, if still around
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
    before = ReplayBuffer.open(store)
    kept = before.n_episodes
    assert 3 <= kept < episodes
    snapshot = [before.episode(i) for i in range(kept)]
    seeds = before.episode_seeds.tolist()

    done = subprocess.run(
        [FODMP, "collect", str(recipe_path), "--resume", "--quiet", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["new_episodes"] == episodes - kept
    after = ReplayBuffer.open(store)
    assert after.n_episodes == episodes
    assert after.episode_seeds.tolist()[:kept] == seeds
    for index, episode in enumerate(snapshot):
        for key, value in episode.items():
            got = after.episode(index)[key]
            assert got.dtype == value.dtype and got.tobytes() == value.tobytes()
    # and the whole dataset is the one an uninterrupted collection gives
    run(recipe_path, "env.step_sleep=0.0", f"data.path={tmp_path / 'clean.zarr'}")
    clean, resumed = contents(tmp_path / "clean.zarr"), contents(store)
    assert_same_contents(clean, resumed)


def test_cli_errors_print_no_traceback(tmp_path: Path, toy_env: Path) -> None:
    recipe_path = write_recipe(tmp_path, episodes=1)
    run(recipe_path)
    done = subprocess.run([FODMP, "collect", str(recipe_path)], capture_output=True, text=True, check=False)
    assert done.returncode == 2
    assert done.stderr.startswith("error: ") and "exists; pass --resume" in done.stderr
    assert "Traceback" not in done.stderr and done.stdout == ""


# --------------------------------------------------------------------------------------------------
# The progress bar
# --------------------------------------------------------------------------------------------------


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_draws_only_on_a_terminal_and_not_when_quiet() -> None:
    terminal = FakeTerminal()
    with ProgressBar("collect toy", total=3, stream=terminal) as bar:
        assert bar.enabled
        bar.advance(status="success 1/1")
        bar.log("a log line")
    assert "collect toy" in terminal.getvalue() and "a log line" in terminal.getvalue()
    quiet_terminal = FakeTerminal()
    with ProgressBar("collect toy", total=3, quiet=True, stream=quiet_terminal) as bar:
        assert not bar.enabled
        bar.advance()
    assert quiet_terminal.getvalue() == ""
    log = io.StringIO()  # not a terminal: no live bar, plain lines instead (tests/test_progress.py)
    with ProgressBar("collect toy", total=3, stream=log) as bar:
        assert not bar.enabled
        bar.advance()
    assert log.getvalue().startswith("collect toy: 1/3 (33%)")
    quiet_log = io.StringIO()
    ProgressBar("x", total=1, quiet=True, stream=quiet_log).log("hidden")
    plain_log = io.StringIO()
    ProgressBar("x", total=1, stream=plain_log).log("shown")
    assert quiet_log.getvalue() == "" and plain_log.getvalue() == "shown\n"


# --------------------------------------------------------------------------------------------------
# The real envs (tiny recipes), once their plugins exist
# --------------------------------------------------------------------------------------------------


def _real_recipe(name: str) -> Path:
    path = REPO / "recipes" / f"{name}.yaml"
    if not path.exists():
        pytest.skip(f"recipes/{name}.yaml does not exist yet")
    try:
        load_recipe(path)
    except UserError as exc:
        pytest.skip(f"recipes/{name}.yaml does not load yet: {exc}")
    return path


@pytest.mark.parametrize("name", ["pusht-tiny", "metaworld-reach-tiny"])
def test_collect_real_env_tiny_recipe(tmp_path: Path, name: str) -> None:
    recipe_path = _real_recipe(name)
    out = tmp_path / "real.zarr"
    summary = collect(load_recipe(recipe_path, ["data.episodes=2", "data.workers=1"]), out=str(out), quiet=True)
    recipe = load_recipe(recipe_path)
    buffer = ReplayBuffer.open(summary["paths"][0])
    spec = buffer.attrs["env"]["spec"]
    assert buffer.n_episodes == 2 and buffer.episode_success.all()
    assert set(spec["record_shapes"]) | {"action"} <= set(buffer.keys)
    assert spec["action_mapping"]["trajectory"] in buffer.keys
    assert buffer.attrs["env"]["name"] == recipe.env.name


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pusht-tiny", "metaworld-reach-tiny"])
def test_real_env_same_dataset_with_two_spawned_workers(tmp_path: Path, name: str) -> None:
    """Spawned workers importing pymunk / MuJoCo give the very dataset the in-process worker gives."""
    recipe_path = _real_recipe(name)
    paths = {}
    for workers in (1, 2):
        recipe = load_recipe(recipe_path, ["data.episodes=3", f"data.workers={workers}"])
        paths[workers] = collect(recipe, out=str(tmp_path / f"w{workers}.zarr"), quiet=True)["paths"]
    for one, two in zip(paths[1], paths[2], strict=True):
        assert_same_contents(contents(one), contents(two))
