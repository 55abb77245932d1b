"""benchmarks/task_average.py: a method against another on average over tasks, each task paired by seed."""

from __future__ import annotations

import importlib.util
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))  # task_average imports its sibling paired.py as a top-level module
spec = importlib.util.spec_from_file_location("task_average", BENCHMARKS / "task_average.py")
assert spec is not None and spec.loader is not None
task_average = importlib.util.module_from_spec(spec)
spec.loader.exec_module(task_average)
import paired  # noqa: E402


def write_report(path: Path, task: str, outcomes: list[bool], first_seed: int = 1000) -> Path:
    report = {
        "method": path.stem,
        "env": "metaworld",
        "env_config": {"task": task},
        "successes_by_seed": {str(first_seed + i): ok for i, ok in enumerate(outcomes)},
    }
    path.write_text(json.dumps(report))
    return path


def test_one_task_is_paired_py_s_comparison(tmp_path: Path) -> None:
    a = write_report(tmp_path / "a.json", "reach", [True] * 40 + [False] * 10 + [True] * 5)
    b = write_report(tmp_path / "b.json", "reach", [True] * 30 + [False] * 25)
    result = task_average.average_gap([a], [b])
    single = paired.compare(paired.load_report(a), paired.load_report(b))
    assert result["average_difference"] == pytest.approx(single["success_difference"])
    assert result["average_difference_ci95"] == pytest.approx(single["success_difference_ci95"])


def test_tasks_weigh_equally_whatever_their_seed_counts(tmp_path: Path) -> None:
    # reach: A 8/10, B 6/10 (2 only A); push: A 50/100, B 60/100 (10 only B), each pairing worked out by hand.
    a = [
        write_report(tmp_path / "a-reach.json", "reach", [True] * 8 + [False] * 2),
        write_report(tmp_path / "a-push.json", "push", [True] * 50 + [False] * 50),
    ]
    b = [
        write_report(tmp_path / "b-push.json", "push", [True] * 60 + [False] * 40),
        write_report(tmp_path / "b-reach.json", "reach", [True] * 6 + [False] * 4),
    ]
    result = task_average.average_gap(a, b)
    assert result["tasks"] == 2
    assert result["average_a"] == pytest.approx((0.8 + 0.5) / 2) and result["average_b"] == pytest.approx(0.6)
    assert result["average_difference"] == pytest.approx((0.2 - 0.1) / 2)
    variance = (2 - 2**2 / 10) / 10**2 + (10 - 10**2 / 100) / 100**2
    se = math.sqrt(variance) / 2
    assert result["average_difference_ci95"] == pytest.approx([0.05 - 1.96 * se, 0.05 + 1.96 * se])
    assert result["p_value"] == pytest.approx(math.erfc(0.05 / se / math.sqrt(2)))
    assert [t["task"] for t in result["per_task"]] == ["push", "reach"]


def test_identical_methods_show_no_gap(tmp_path: Path) -> None:
    a = write_report(tmp_path / "a.json", "reach", [True, False, True])
    result = task_average.average_gap([a], [a])
    assert result["average_difference"] == 0 and result["p_value"] == 1.0


def test_outcomes_without_spread_get_no_interval(tmp_path: Path) -> None:
    a = write_report(tmp_path / "a.json", "reach", [True] * 10)
    b = write_report(tmp_path / "b.json", "reach", [False] * 10)
    result = task_average.average_gap([a], [b])
    assert result["average_difference"] == 1.0
    assert result["average_difference_ci95"] is None and result["p_value"] is None
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / "task_average.py"), "--a", str(a), "--b", str(b)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0 and "no interval" in done.stdout


@pytest.mark.parametrize(
    ("a_tasks", "b_tasks", "message"),
    [
        (["reach", "push"], ["reach"], "push (only in --a: "),
        (["reach", "reach"], ["reach"], "are both of metaworld reach"),
    ],
)
def test_sides_of_other_tasks_are_refused_by_name(
    tmp_path: Path, a_tasks: list[str], b_tasks: list[str], message: str
) -> None:
    a = [write_report(tmp_path / f"a{i}.json", t, [True, False]) for i, t in enumerate(a_tasks)]
    b = [write_report(tmp_path / f"b{i}.json", t, [True, True]) for i, t in enumerate(b_tasks)]
    with pytest.raises(paired.ReportError, match=re.escape(message)):
        task_average.average_gap(a, b)


def test_cli_json_out_and_bad_input(tmp_path: Path) -> None:
    a = write_report(tmp_path / "a.json", "reach", [True] * 9 + [False])
    b = write_report(tmp_path / "b.json", "reach", [True] * 7 + [False] * 3)
    script = [sys.executable, str(BENCHMARKS / "task_average.py")]
    done = subprocess.run(
        [*script, "--a", str(a), "--b", str(b), "--out", str(tmp_path / "out.json")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "average over 1 tasks: 90.00% vs 70.00%" in done.stdout
    assert json.loads((tmp_path / "out.json").read_text())["average_difference"] == pytest.approx(0.2)
    missing = subprocess.run(
        [*script, "--a", str(a), "--b", str(tmp_path / "none.json")], capture_output=True, text=True, timeout=60
    )
    assert missing.returncode == 2 and "none.json: cannot read it" in missing.stderr
    assert "Traceback" not in missing.stderr
