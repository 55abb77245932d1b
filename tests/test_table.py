"""benchmarks/table.py: eval reports into one table, with the execution horizon each report ran."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
import table


def write_report(path: Path, **extra: object) -> Path:
    report = {
        "method": "fodmp",
        "env": "pusht",
        "env_config": {"obs_mode": "keypoints"},
        "episodes": 2,
        "success_rate": 0.5,
        "success_ci95": [0.1, 0.9],
        "mean_score": 0.75,
        "network_calls_per_plan": 1,
        "latency_ms": {"p50": 0.7, "p99": 1.0},
        "smoothness": {"mean_squared_jerk": 2.5e6},
        "seeds": [1000000, 1000001],
        "model_sha256": "ab" * 32,
        **extra,
    }
    path.write_text(json.dumps(report))
    return path


def test_rows_name_the_act_each_report_executed(tmp_path: Path) -> None:
    trained = table.row(write_report(tmp_path / "eval.json", act_steps=4, act_steps_override=None))
    overridden = table.row(write_report(tmp_path / "eval-act4.json", act_steps=4, act_steps_override=4))
    older = table.row(write_report(tmp_path / "old.json"))  # from before act_steps was recorded
    # Same act, however it came about: the column says so; the label marks an override of the policy's own.
    assert trained["act_steps"] == overridden["act_steps"] == 4 and older["act_steps"] is None
    assert (trained["method"], overridden["method"]) == ("fodmp", "fodmp/act4")
    lines = table.markdown([trained, overridden, older], latency=False).splitlines()
    assert lines[0].split(" | ")[6] == "act"
    assert [line.split(" | ")[6] for line in lines[2:]] == ["4", "4", ""]
