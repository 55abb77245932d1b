"""benchmarks/paper_suite.py: the runs it asks ``fodmp run`` for are valid recipes sharing one dataset per task, seed
and demonstration count, and its data-efficiency table is the mean and spread over training seeds."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from fodmp_cli.recipe.loading import load_recipe

SCRIPT = REPO / "benchmarks" / "paper_suite.py"
FODMP = str(Path(sys.executable).with_name("fodmp"))
sys.path.insert(0, str(SCRIPT.parent))
import paper_suite  # noqa: E402


def dry_run(*args: str) -> list[list[str]]:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--dry-run", "--fodmp", "fodmp", *args],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    return [shlex.split(line) for line in out.splitlines()]


def recipe_of(argv: list[str]) -> object:
    """The recipe a ``fodmp run`` command line resolves to (its file, overlays and --set values)."""
    file, rest = argv[2], argv[3:]
    overlays = [rest[i + 1] for i, a in enumerate(rest) if a == "--overlay"]
    sets = [rest[i + 1] for i, a in enumerate(rest) if a == "--set"]
    return load_recipe(Path(file), overrides=sets, overlays=[Path(o) for o in overlays])


def test_every_family_of_a_task_trains_on_one_dataset_under_one_run_name() -> None:
    commands = dry_run("--tasks", "metaworld-reach", "pusht", "--seeds", "0", "1", "--demos", "10",
                       "--families", "prodmp", "dp", "bspline")  # fmt: skip
    assert len(commands) == 2 * 2 * 3 and all(c[:2] == ["fodmp", "run"] for c in commands)
    recipes = [recipe_of(c) for c in commands]
    for recipe in recipes:
        assert recipe.data.episodes == 10 and recipe.name == f"{recipe.name.rsplit('-s', 1)[0]}-s{recipe.seed}-n10"
    by_name: dict[str, list] = {}
    for recipe in recipes:
        by_name.setdefault(recipe.name, []).append(recipe)
    assert sorted(by_name) == ["metaworld-reach-s0-n10", "metaworld-reach-s1-n10", "pusht-s0-n10", "pusht-s1-n10"]
    for name, family in by_name.items():
        assert len({json.dumps(r.data.model_dump(mode="json"), sort_keys=True) for r in family}) == 1, name
        assert len({r.teacher.run_dir for r in family}) == 3, name  # the families never share a run directory
        assert [r.decoder.name for r in family] == ["prodmp", "chunk", "bspline"], name
    # Push-T's DP is its own recipe (no MPD dropout); reach's is the overlay
    assert any(c[2].endswith("pusht-dp.yaml") for c in commands)
    assert any("overlays/dp.yaml" in " ".join(c) and "metaworld-reach" in c[2] for c in commands)


def test_an_unknown_task_is_refused_before_any_run() -> None:
    result = subprocess.run([sys.executable, str(SCRIPT), "--tasks", "no-such-task", "--dry-run"],
                            capture_output=True, text=True)  # fmt: skip
    assert result.returncode == 2 and "no-such-task" in result.stderr


def write_eval(run_dir: Path, success: float) -> None:
    run_dir.mkdir(parents=True)
    (run_dir / "eval.json").write_text(json.dumps({"success_rate": success}))


def test_the_data_efficiency_table_is_the_mean_and_spread_over_seeds(tmp_path: Path) -> None:
    jobs = [paper_suite.Job("reach", seed, demos, "prodmp") for seed in (0, 1) for demos in (5, 50)]
    for job, (teacher, student) in zip(jobs, [(0.2, 0.1), (1.0, 0.9), (0.4, 0.3), (1.0, 1.0)], strict=True):
        write_eval(tmp_path / job.name / "teacher", teacher)
        write_eval(tmp_path / job.name / "student", student)
    rows = {(r["method"], r["demos"]): r for r in paper_suite.summarize(jobs, tmp_path)}
    assert rows[("mpd", 5)]["success_mean"] == pytest.approx(0.3)
    assert rows[("mpd", 5)]["success_std"] == pytest.approx(0.1414, abs=1e-3)
    assert rows[("fodmp", 50)]["success_mean"] == pytest.approx(0.95) and rows[("fodmp", 50)]["seeds"] == 2
    table = paper_suite.markdown(list(rows.values()))
    assert "| reach | fodmp | 20% +- 14 (2) | 95% +- 7 (2) |" in table
    paper_suite.plot(list(rows.values()), tmp_path / "efficiency.png")
    assert (tmp_path / "efficiency.png").stat().st_size > 0


def test_a_suite_validates_with_the_cli() -> None:
    """What the suite runs is what ``fodmp validate`` accepts (the same command line with validate for run)."""
    for argv in dry_run("--tasks", "catch", "--families", "prodmp", "dp", "bspline"):
        done = subprocess.run([FODMP, "validate", *argv[2:]], capture_output=True, text=True)
        assert done.returncode == 0, (argv, done.stderr)
