"""benchmarks/default_average.py: one default's tasks gathered from several distill_default runs, each task from
the file that measured it, averaged per seed set against MPD and against DP only where DP was run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO

SCRIPT = REPO / "benchmarks" / "default_average.py"
sys.path.insert(0, str(SCRIPT.parent))
import default_average  # noqa: E402
import distill_default  # noqa: E402
from test_distill_default import write_report  # noqa: E402


def run_file(tmp_path: Path, name: str, tasks: dict[str, dict[str, list[bool]]], label: str) -> Path:
    """A distill_default output over ``tasks`` (task -> method -> outcomes on the held-out seeds)."""
    rows = {
        task: {"held-out": {m: write_report(tmp_path / name / task / f"{m}.json", f"{task}-v3", s, 1.0)
                            for m, s in methods.items()}}
        for task, methods in tasks.items()
    }  # fmt: skip
    baselines = sorted({m for methods in tasks.values() for m in methods} - {"fodmp", "mpd"})
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"label": label, **distill_default.summarize(rows, baselines)}))
    return path


def test_tasks_come_from_their_own_file_and_dp_averages_only_where_it_ran(tmp_path: Path) -> None:
    t, f = True, False
    first = run_file(tmp_path, "a", {"reach": {"fodmp": [t, t, t, t], "mpd": [t, t, t, f]},
                                     "push": {"fodmp": [f, f, f, f], "mpd": [t, t, t, t]}}, "d3")  # fmt: skip
    second = run_file(tmp_path, "b", {"peg": {"fodmp": [t, t, f, f], "mpd": [t, t, t, f], "dp": [t, t, t, t]}}, "d4")
    result = default_average.combine([(first, ["reach"]), (second, None)])
    assert set(result["tasks"]) == {"reach", "peg"} and result["sources"]["peg"].endswith("(d4)")
    mpd, dp = result["averages"]["held-out"]["mpd"], result["averages"]["held-out"]["dp"]
    assert mpd["tasks"] == 2 and mpd["average_difference"] == pytest.approx((0.25 - 0.25) / 2)
    assert dp["tasks"] == 1 and dp["task_names"] == ["peg"] and dp["average_difference"] == pytest.approx(-0.5)
    table = distill_default.markdown(result, ["dp"])
    assert "| reach | held-out | 100.0% | 75.0% |  | +25.0 (1) |  |" in table  # reach had no DP: blank cells


def test_bad_sources_are_named(tmp_path: Path) -> None:
    first = run_file(tmp_path, "a", {"reach": {"fodmp": [True], "mpd": [True]}}, "d3")
    (tmp_path / "broken.json").write_text("{not json")
    for args, needle in (
        ([f"{first}:reach", str(first)], "given by both"),
        ([f"{first}:push"], "has no task 'push'"),
        ([str(tmp_path / "none.json")], "cannot read it"),
        ([str(tmp_path / "broken.json")], "not JSON"),
    ):
        result = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)
        assert result.returncode == 2 and needle in result.stderr and "Traceback" not in result.stderr, args
