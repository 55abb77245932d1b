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


def test_mcnemar_stays_exact_past_float_range() -> None:
    # 2.0**1100 overflows a float; the integer tail does not
    expected = binomtest(500, 1100, 0.5).pvalue
    assert paired.mcnemar_exact_p(600, 500) == pytest.approx(expected, rel=1e-9)


def test_compare_counts_discordant_seeds_on_shared_seeds_only() -> None:
    a = report({1: True, 2: True, 3: False, 4: False, 9: True}, {1: 1.0, 2: 0.9, 3: 0.5, 4: 0.2, 9: 1.0})
    b = report({1: True, 2: False, 3: True, 4: False, 5: True}, {1: 1.0, 2: 0.7, 3: 1.0, 4: 0.4, 5: 1.0})
    stats = paired.compare(a, b)
    assert stats["seeds"] == 4 and stats["seed_span"] == "1..4"
    assert (stats["both"], stats["only_a"], stats["only_b"], stats["neither"]) == (1, 1, 1, 1)
    assert stats["success_difference"] == 0.0 and stats["mcnemar_exact_p"] == 1.0
    assert stats["score_difference"] == pytest.approx((0.0 + 0.2 - 0.5 - 0.2) / 4)
    lo, hi = stats["score_difference_ci95"]
    assert lo < stats["score_difference"] < hi


def test_success_difference_interval_is_the_paired_one() -> None:
    # 29 seeds only A, 44 only B of 300: difference -5 points, SE sqrt(73 - 15**2/300)/300
    successes_a = {i: i < 29 for i in range(300)}
    successes_b = {i: 29 <= i < 73 for i in range(300)}
    stats = paired.compare(report(successes_a), report(successes_b))
    se = (73 - 15**2 / 300) ** 0.5 / 300
    assert stats["success_difference"] == pytest.approx(-0.05)
    assert stats["success_difference_ci95"] == pytest.approx([-0.05 - 1.96 * se, -0.05 + 1.96 * se])


def test_compare_without_scores_or_with_one_seed_gives_no_score_interval() -> None:
    stats = paired.compare(report({1: True, 2: True}), report({1: False, 2: False}))
    assert stats["success_difference"] == 1.0 and stats["score_difference"] is None
    one = paired.compare(report({1: True}, {1: 0.9}), report({1: False}, {1: 0.5}))
    assert one["score_difference"] is None and one["score_difference_ci95"] is None


def test_reports_of_different_tasks_are_not_paired() -> None:
    pusht = {**report({1: True}), "env": "pusht", "env_config": {"obs_mode": "keypoints"}}
    reach = {**report({1: True}), "env": "metaworld", "env_config": {"task": "reach-v3"}}
    with pytest.raises(paired.ReportError, match="different tasks"):
        paired.compare(pusht, reach)
    assert paired.compare(pusht, dict(pusht))["seeds"] == 1


def test_a_report_at_another_step_count_is_named_with_it() -> None:
    from fodmp_cli.reports import report_method

    assert report_method({"method": "mpd", "sampler_steps_override": 3}, Path("x.json")) == "mpd@3"
    assert report_method({"method": "mpd", "sampler_steps_override": None}, Path("eval-steps1.json")) == "mpd"
    # reports from before the override was recorded: eval's default file name for it says it
    assert report_method({"method": "mpd"}, Path("eval-steps1-300.json")) == "mpd@1"
    assert report_method({"method": "fodmp"}, Path("eval-300.json")) == "fodmp"
    # another execution horizon than the recipe's is named too, after any step count
    assert report_method({"method": "fodmp", "act_steps_override": 4}, Path("eval-act4.json")) == "fodmp/act4"
    both = {"method": "mpd", "sampler_steps_override": 3, "act_steps_override": 2}
    assert report_method(both, Path("x.json")) == "mpd@3/act2"
    assert report_method({"method": "dp", "act_steps_override": None}, Path("x.json")) == "dp"
    assert paired.describe({"method": "dp", "sampler_steps_override": 5}, Path("r.json")) == "dp@5 (r.json)"


def cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, cwd=tmp_path)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"{not json", "not a JSON eval report"),
        (b"\xff\xfe\x00", "not a JSON eval report"),
        (b'{"method": "x"}', "no successes_by_seed"),
        (b'{"successes_by_seed": {"1": "false"}}', "successes_by_seed[1] is 'false', not true/false"),
        (b'{"successes_by_seed": {"x": true}}', "seed 'x' is not an integer"),
        (b'{"successes_by_seed": {"1": true}, "scores_by_seed": {"1": null}}', "not a finite number"),
        (b'{"successes_by_seed": {"1": true}, "scores_by_seed": {"1": NaN}}', "not a finite number"),
    ],
)
def test_bad_reports_are_refused_by_name(tmp_path: Path, content: bytes, message: str) -> None:
    (tmp_path / "a.json").write_text(json.dumps(report({1: True})))
    (tmp_path / "bad.json").write_bytes(content)
    done = cli(tmp_path, "a.json", "bad.json")
    assert done.returncode == 2 and "bad.json" in done.stderr and message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_disjoint_seeds_missing_files_and_unwritable_out_are_refused(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text(json.dumps(report({1: True})))
    (tmp_path / "b.json").write_text(json.dumps(report({2: True})))
    for args, message in [
        (("a.json", "b.json"), "share no seed"),
        (("a.json", "missing.json"), "missing.json: cannot read it"),
        (("a.json", "a.json", "--out", "no/such/dir/out.json"), "out.json: cannot write it"),
    ]:
        done = cli(tmp_path, *args)
        assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_writes_json_and_prints_one_line_per_comparison(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text(json.dumps(report({1: True, 2: True, 3: True})))
    (tmp_path / "b.json").write_text(json.dumps(report({1: False, 2: False, 3: True})))
    done = cli(tmp_path, "a.json", "b.json", "--out", "paired.json")
    assert done.returncode == 0, done.stderr
    assert "100% vs 33% on 3 seeds (2 only A, 0 only B)" in done.stdout
    (row,) = json.loads((tmp_path / "paired.json").read_text())["comparisons"]
    assert row["only_a"] == 2 and row["mcnemar_exact_p"] == pytest.approx(0.5)
