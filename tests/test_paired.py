"""benchmarks/paired.py: seed-by-seed comparison of two eval reports."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
from scipy.stats import binomtest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "paired.py"
spec = importlib.util.spec_from_file_location("paired", SCRIPT)
assert spec is not None and spec.loader is not None
paired = importlib.util.module_from_spec(spec)
spec.loader.exec_module(paired)


def report(successes: dict[int, bool], scores: dict[int, float] | None = None) -> dict:
    out: dict = {"method": "x", "successes_by_seed": {str(k): v for k, v in successes.items()}}
    if scores is not None:
        out["scores_by_seed"] = {str(k): v for k, v in scores.items()}
    return out


@pytest.mark.parametrize(("only_a", "only_b"), [(0, 0), (3, 0), (22, 61), (29, 44), (10, 10), (1, 7)])
def test_mcnemar_matches_scipy_binomial_test(only_a: int, only_b: int) -> None:
    expected = 1.0 if only_a + only_b == 0 else binomtest(only_a, only_a + only_b, 0.5).pvalue
    assert paired.mcnemar_exact_p(only_a, only_b) == pytest.approx(expected, rel=1e-9)


def test_compare_counts_discordant_seeds_on_shared_seeds_only() -> None:
    a = report({1: True, 2: True, 3: False, 4: False, 9: True}, {1: 1.0, 2: 0.9, 3: 0.5, 4: 0.2, 9: 1.0})
    b = report({1: True, 2: False, 3: True, 4: False, 5: True}, {1: 1.0, 2: 0.7, 3: 1.0, 4: 0.4, 5: 1.0})
    stats = paired.compare(a, b)
    assert stats["seeds"] == 4 and stats["seed_range"] == "1..4"
    assert (stats["both"], stats["only_a"], stats["only_b"], stats["neither"]) == (1, 1, 1, 1)
    assert stats["success_difference"] == 0.0 and stats["mcnemar_exact_p"] == 1.0
    assert stats["score_difference"] == pytest.approx((0.0 + 0.2 - 0.5 - 0.2) / 4)
    lo, hi = stats["score_difference_ci95"]
    assert lo < stats["score_difference"] < hi


def test_compare_without_scores_gives_no_score_difference() -> None:
    stats = paired.compare(report({1: True, 2: True}), report({1: False, 2: False}))
    assert stats["success_difference"] == 1.0 and stats["score_difference"] is None


def test_disjoint_seeds_are_refused_by_name(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text(json.dumps(report({1: True})))
    (tmp_path / "b.json").write_text(json.dumps(report({2: True})))
    (tmp_path / "broken.json").write_text("{not json")
    run = [sys.executable, str(SCRIPT), str(tmp_path / "a.json")]
    disjoint = subprocess.run([*run, str(tmp_path / "b.json")], capture_output=True, text=True)
    assert disjoint.returncode != 0 and "share no seed" in disjoint.stderr and "Traceback" not in disjoint.stderr
    broken = subprocess.run([*run, str(tmp_path / "broken.json")], capture_output=True, text=True)
    assert broken.returncode != 0 and "broken.json" in broken.stderr and "Traceback" not in broken.stderr


def test_writes_json_and_prints_one_line_per_comparison(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text(json.dumps(report({1: True, 2: True, 3: True})))
    (tmp_path / "b.json").write_text(json.dumps(report({1: False, 2: False, 3: True})))
    out = tmp_path / "paired.json"
    done = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "100% vs 33% on 3 seeds (2 only A, 0 only B)" in done.stdout
    (row,) = json.loads(out.read_text())["comparisons"]
    assert row["only_a"] == 2 and row["mcnemar_exact_p"] == pytest.approx(0.5)
