"""benchmarks/distill_default.py: the candidate's student and the baselines train on the recipe's own data beside
its MPD teacher, and the pairings and task averages it reports are the seed-by-seed ones."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO
from fodmp_cli.recipe.loading import load_recipe

SCRIPT = REPO / "benchmarks" / "distill_default.py"
FODMP = str(Path(sys.executable).with_name("fodmp"))
sys.path.insert(0, str(SCRIPT.parent))
import distill_default  # noqa: E402
from test_paper_suite import recipe_of  # noqa: E402  (one reading of a fodmp run command line)

CANDIDATE = REPO / "benchmarks" / "candidates" / "distill-d2.yaml"


def dry_run(*args: str) -> list[list[str]]:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--dry-run", "--fodmp", FODMP, "--candidate", str(CANDIDATE), *args],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    return [shlex.split(line) for line in out.splitlines()]


def test_the_candidate_and_the_baseline_share_the_recipes_data_and_teacher(tmp_path: Path) -> None:
    runs_dir = str(tmp_path / "runs")  # no report there yet: every eval is to run
    commands = dry_run("--label", "d2", "--tasks", "metaworld-reach", "pusht", "--baselines", "dp", "--runs", runs_dir)
    runs = [c for c in commands if c[1] == "run"]
    evals = [c for c in commands if c[1] == "eval"]
    assert len(runs) == 4 and len(evals) == 2 * 2 * 3  # two tasks; three policies on two seed sets each
    for task, candidate, baseline in (("metaworld-reach", *runs[:2]), ("pusht", *runs[2:])):
        own = load_recipe(REPO / "recipes" / f"{task}.yaml")
        cand, base = recipe_of(candidate), recipe_of(baseline)
        assert cand.name == own.name == base.name and cand.data == own.data == base.data
        assert cand.teacher.run_dir == own.teacher.run_dir  # MPD is the recipe's own teacher
        assert cand.distill.run_dir == "runs/{name}/student-d2" != own.distill.run_dir
        assert cand.distill.network.width == 384 and base.decoder.name == "chunk"
    assert runs[3][2].endswith("pusht-dp.yaml")  # Push-T's DP is its own recipe, as paper_suite trains it
    pusht = [c for c in evals if f"{runs_dir}/pusht/" in c[2]]
    assert {c[c.index("--episodes") + 1] for c in pusht} == {"300"}
    assert {c[c.index("--seed") + 1] for c in evals} == {"1000000", "1100000"}
    assert {Path(c[2]).name for c in evals} == {"student-d2", "teacher", "dp"}


def test_bad_arguments_are_refused_before_any_run(tmp_path: Path) -> None:
    for args, needle in (
        (["--candidate", str(tmp_path / "none.yaml"), "--label", "x", "--tasks", "pusht"], "no such overlay"),
        (["--candidate", str(CANDIDATE), "--label", "a/b", "--tasks", "pusht"], "--label"),
        (["--candidate", str(CANDIDATE), "--label", "x", "--tasks", "no-such-task"], "no-such-task"),
    ):
        result = subprocess.run([sys.executable, str(SCRIPT), *args, "--dry-run"], capture_output=True, text=True)
        assert result.returncode == 2 and needle in result.stderr, (args, result.stderr)


def write_report(path: Path, task: str, successes: list[bool], p50: float) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    seeds = {str(1000 + i): s for i, s in enumerate(successes)}
    report = {
        "method": "x", "kind": "teacher", "env": "metaworld", "env_config": {"task": task},
        "success_rate": sum(successes) / len(successes), "successes_by_seed": seeds,
        "latency_ms": {"p50": p50},
    }  # fmt: skip
    path.write_text(json.dumps(report))
    return path


def test_the_summary_pairs_seed_by_seed_and_averages_over_tasks(tmp_path: Path) -> None:
    t, f = True, False
    rows = {
        "reach": {"held-out": {
            "fodmp": write_report(tmp_path / "r/s.json", "reach-v3", [t, t, t, f], 0.3),
            "mpd": write_report(tmp_path / "r/m.json", "reach-v3", [t, t, f, t], 3.0),
        }},
        "push": {"held-out": {
            "fodmp": write_report(tmp_path / "p/s.json", "push-v3", [t, f, f, f], 0.25),
            "mpd": write_report(tmp_path / "p/m.json", "push-v3", [t, t, t, f], 3.5),
        }},
    }  # fmt: skip
    result = distill_default.summarize(rows, [])
    reach = result["tasks"]["reach"]["held-out"]
    assert reach["paired"]["mpd"]["only_a"] == 1 and reach["paired"]["mpd"]["only_b"] == 1
    assert reach["success"] == {"fodmp": 0.75, "mpd": 0.75} and reach["plan_p50_ms"]["mpd"] == 3.0
    push = result["tasks"]["push"]["held-out"]["paired"]["mpd"]
    assert push["success_difference"] == pytest.approx(-0.5)
    average = result["averages"]["held-out"]["mpd"]
    assert average["tasks"] == 2 and average["average_difference"] == pytest.approx(-0.25)
    table = distill_default.markdown(result, [])
    assert "| push | held-out | 25.0% | 75.0% | -50.0 (0.5) | 0.25 / 3.50 |" in table
    assert "2-task average, held-out seeds: FODMP 50.00% against MPD 75.00%, -25.00 points" in table
