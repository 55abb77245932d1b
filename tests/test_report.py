"""``fodmp report`` on small synthetic eval reports and training logs: the files, the numbers in the tables (means
and standard deviations over training seeds), the embedded images, and bad inputs refused with exit code 2."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path
from typing import Any

import pytest

from fodmp_cli.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def eval_report(
    method: str,
    task: str,
    success: float,
    *,
    env: str = "metaworld",
    p50: float = 1.0,
    episodes: int = 10,
    trace: bool = True,
    jumps: bool = True,
    **extra: Any,
) -> dict[str, Any]:
    smoothness = {"mean_squared_jerk": 10.0, "seam_accel": 4.0, "nonseam_accel": 2.0}
    if jumps:
        smoothness |= {"seam_velocity_jump": 0.4, "nonseam_velocity_jump": 0.2}
    config = {"task": f"{task}-v3"} if env == "metaworld" else {"difficulty": task}
    report = {
        "method": method,
        "kind": "student" if method in ("fodmp", "manicm") else "teacher",
        "env": env,
        "env_config": config,
        "episodes": episodes,
        "success_rate": success,
        "success_ci95": [0.0, 1.0],
        "mean_score": success,
        "network_calls_per_plan": 1 if method in ("fodmp", "manicm") else 10,
        "act_steps": 8,
        "latency_ms": {"p50": p50, "p99": 2 * p50, "mean": p50, "plans": 100, "planner": "fused"},
        "smoothness": smoothness,
        "seeds": list(range(1_000_000, 1_000_000 + episodes)),
        "model_sha256": f"{method}-{task}-{success}-{p50}-{extra.pop('model', '')}",
        **extra,
    }
    if trace:
        report["trace"] = {
            "seed": 1_000_000,
            "dt": 0.1,
            "commanded": [[0.1 * t, 0.05 * t * t] for t in range(20)],
            "seams": [0, 8, 16],
        }
    return report


def write_run(root: Path, name: str, seed: int, stage: str, report: dict[str, Any] | None, **recipe: Any) -> Path:
    """A run directory as fodmp writes it: manifest.json (the recipe and its seed), eval.json, metrics.jsonl."""
    run = root / name
    run.mkdir(parents=True)
    if report is not None:
        report = {**report, "model_sha256": f"{report['model_sha256']}-seed{seed}"}  # each seed trains its own model
    full_recipe = {"name": name.split("/")[0], "seed": seed, "decoder": {"name": "prodmp"}, "env": {}, **recipe}
    (run / "manifest.json").write_text(json.dumps({"recipe": full_recipe, "stage": stage, "summary": {}}))
    if report is not None:
        (run / "eval.json").write_text(json.dumps(report))
    rows = [{"step": 5 * i, "loss": 1.0 / i, "lr": 1e-3 * i / 10} for i in range(1, 11)]
    rows[4]["val_loss"] = 0.3
    lines = [json.dumps(r) for r in rows] + ['{"step": 55, "lo']  # a torn last line, as a kill leaves it
    (run / "metrics.jsonl").write_text("\n".join(lines))
    return run


@pytest.fixture
def runs(tmp_path: Path) -> Path:
    """Three training seeds of FODMP and MPD on reach, two of FODMP on push, one of each on peg-insert-side."""
    root = tmp_path / "runs"
    fodmp_reach = {0: 0.9, 1: 0.8, 2: 1.0}
    mpd_reach = {0: 1.0, 1: 1.0, 2: 0.9}
    for seed in range(3):
        env = {"task": "reach-v3"}
        write_run(
            root,
            f"reach-s{seed}/student",
            seed,
            "distill",
            eval_report("fodmp", "reach", fodmp_reach[seed], p50=0.3),
            env=env,
        )
        write_run(
            root,
            f"reach-s{seed}/teacher",
            seed,
            "train-teacher",
            eval_report("mpd", "reach", mpd_reach[seed], p50=4.0),
            env=env,
        )
    for seed, success in ((0, 0.5), (1, 0.7)):
        write_run(
            root,
            f"push-s{seed}/student",
            seed,
            "distill",
            eval_report("fodmp", "push", success, p50=0.5),
            env={"task": "push-v3"},
        )
    write_run(
        root,
        "peg/student",
        0,
        "distill",
        eval_report("fodmp", "peg-insert-side", 0.4, p50=0.4, jumps=False, trace=False),
        env={"task": "peg-insert-side-v3"},
    )
    return root


def run_report(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(["report", *args, "--quiet"])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def table_rows(markdown: str, heading: str) -> list[list[str]]:
    """The rows (cells stripped) of the first table after ``heading``."""
    section = markdown.split(f"\n{heading}\n", 1)[1]
    lines = next(part.strip() for part in section.split("\n\n") if part.strip().startswith("|")).splitlines()
    return [[cell.strip() for cell in line.strip("|").split(" | ")] for line in lines if not line.startswith("|-")]


def test_a_report_of_run_directories(runs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "report"
    code, stdout, _ = run_report(capsys, str(runs), "-o", str(out), "--json")
    assert code == 0
    summary = json.loads(stdout)
    assert summary["eval_reports"] == 9 and summary["training_logs"] == 9
    for name in ("report.md", "report.html", "success-vs-latency.png", "motion-reach.png", "motion-push.png"):
        assert (out / name).is_file(), name
    assert not (out / "motion-peg-insert-side.png").exists()  # its report has no trace
    assert all(Path(f).read_bytes().startswith(PNG_MAGIC) for f in summary["figures"])
    assert len([f for f in summary["figures"] if Path(f).name.startswith("training-")]) == 9

    markdown = (out / "report.md").read_text()
    methods = {row[0]: row for row in table_rows(markdown, "## Methods")}
    header = table_rows(markdown, "## Methods")[0]
    assert header == ["method", "MetaWorld easy", "MetaWorld hard", "plan p50 ms"]
    # reach 0.9 +- 0.1 and push 0.6 over seeds 0, 1, 2 and 0, 1: the group's mean 0.75; its std over the seeds both
    # tasks have (0: (0.9 + 0.5) / 2, 1: (0.8 + 0.7) / 2) is 0.0354
    assert methods["fodmp"][1] == "75.0 ± 3.5%"
    assert methods["fodmp"][2] == "40.0%"  # one seed: no std
    assert methods["mpd"][1] == "96.7 ± 5.8% (1/2 tasks)"
    assert methods["mpd"][2] == ""
    assert methods["fodmp"][3] == f"{(0.3 + 0.5 + 0.4) / 3:.3g}" and methods["mpd"][3] == "4"
    assert list(methods) == ["method", "mpd", "fodmp"]  # the paper's order: baselines first

    tasks = {(row[0], row[2]): row for row in table_rows(markdown, "## Success per task")}
    reach = tasks[("reach", "fodmp")]
    assert reach[3] == "0, 1, 2" and reach[4] == "30" and reach[5] == "90.0 ± 10.0%"
    assert tasks[("push", "fodmp")][5] == "60.0 ± 14.1%"
    assert tasks[("reach", "mpd")][8] == "10"  # calls/plan

    seams = {(row[0], row[1]): row for row in table_rows(markdown, "### Seam metrics")}
    assert seams[("reach", "fodmp")][2:5] == ["0.4", "0.2", "2.00x"]
    assert seams[("peg-insert-side", "fodmp")][2:4] == ["n/a", "n/a"]  # an older report: no jump fields
    assert seams[("peg-insert-side", "fodmp")][4] == "2.00x"  # the accelerations' ratio instead
    assert "peg-insert-side: no recorded episode (trace)" in markdown
    assert "![success against plan latency" in markdown and "(success-vs-latency.png)" in markdown

    data = {(t["task"], t["method"]): t for t in summary["tasks"]}
    assert data[("reach", "fodmp")]["success_rates"] == [0.9, 0.8, 1.0]
    assert data[("reach", "fodmp")]["training_seeds"] == [0, 1, 2]


def test_the_html_page_embeds_every_figure(runs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "report"
    assert run_report(capsys, str(runs / "reach-s0"), "-o", str(out))[0] == 0
    page = (out / "report.html").read_text()
    sources = re.findall(r'<img [^>]*src="([^"]+)"', page)
    pngs = sorted(out.glob("*.png"))
    assert len(sources) == len(pngs) == 4  # success-vs-latency, motion-reach, two training curves
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    assert {base64.b64decode(s.split(",", 1)[1]) for s in sources} == {p.read_bytes() for p in pngs}
    assert "<table>" in page and "96.7" not in page  # one seed of mpd only: 100%
    assert "<td>100.0%</td>" in page


def test_a_single_eval_report_and_what_it_carries(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = eval_report(
        "fodmp",
        "mixed",
        0.8,
        env="catch",
        simulated_latency={
            "model": "120ms",
            "rtc": False,
            "lead_setting": "auto",
            "lead_state": "current",
            "lead_ticks": [3],
            "applied_delay_ms": {"p50": 120.0},
            "plans": 50,
            "late_plans": 2,
            "held_ticks": 4,
            "ticks": 400,
        },
        success_by_group={
            "easy": {"episodes": 4, "successes": 4},
            "medium": {"episodes": 3, "successes": 3},
            "hard": {"episodes": 3, "successes": 1},
        },
    )
    path = tmp_path / "eval-lat120ms.json"
    path.write_text(json.dumps(report))
    out = tmp_path / "report"
    code, stdout, _ = run_report(capsys, str(path), "-o", str(out))
    assert code == 0 and "from 1 eval report and 0 training logs" in stdout
    markdown = (out / "report.md").read_text()
    assert table_rows(markdown, "## Methods")[0] == ["method", "catch", "plan p50 ms"]
    assert table_rows(markdown, "## Methods")[1][0] == "fodmp @120ms"
    latency = table_rows(markdown, "## Simulated latency")
    assert latency[1] == ["catch (mixed)", "fodmp @120ms", "120ms", "3", "120", "2/50", "4/400"]
    groups = table_rows(markdown, "## Success per episode group")
    assert groups[0] == ["task", "method", "easy (episodes)", "medium (episodes)", "hard (episodes)"]
    assert groups[1][2:] == ["100.0% (4)", "100.0% (3)", "33.3% (3)"]
    assert "No training log" in markdown


def test_the_same_model_evaluated_twice_counts_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = eval_report("fodmp", "reach", 0.5)
    for name in ("a.json", "b.json"):
        (tmp_path / name).write_text(json.dumps(report))
    out = tmp_path / "report"
    assert run_report(capsys, str(tmp_path / "a.json"), str(tmp_path / "b.json"), "-o", str(out))[0] == 0
    markdown = (out / "report.md").read_text()
    assert "the same model and eval setting as" in markdown
    assert table_rows(markdown, "## Success per task")[1][4] == "10"  # episodes of one report


def test_a_stray_json_in_a_directory_is_skipped_and_named(
    runs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (runs / "peg" / "student" / "eval-notes.json").write_text('{"hello": 1}')
    out = tmp_path / "report"
    assert run_report(capsys, str(runs / "peg"), "-o", str(out))[0] == 0
    assert "eval-notes.json: not a fodmp eval report" in (out / "report.md").read_text()


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: d / "missing.json", "missing.json: no such file or directory"),
        (lambda d: _write(d / "x.json", "[1, 2]"), "x.json: not a fodmp eval report"),
        (lambda d: _write(d / "y.json", '{"method": "fodmp"}'), "y.json: not a fodmp eval report (no env, env_config"),
        (lambda d: _write(d / "z.json", "{not json"), "z.json: not JSON"),
        (lambda d: _mkdir(d / "empty"), "empty: no eval report (eval*.json) or training log (metrics.jsonl) found"),
    ],
)
def test_bad_inputs_exit_2_naming_the_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Any, message: str
) -> None:
    code, stdout, stderr = run_report(capsys, str(make(tmp_path)), "-o", str(tmp_path / "out"))
    assert code == 2 and stdout == ""
    assert stderr.startswith("error: ") and message in stderr and "Traceback" not in stderr
    assert not (tmp_path / "out" / "report.md").exists()


def test_out_is_required_and_must_be_a_directory(
    runs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, stderr = run_report(capsys, str(runs))
    assert code == 2 and "--out/-o: required" in stderr
    blocker = _write(tmp_path / "a-file", "")
    code, _, stderr = run_report(capsys, str(runs), "-o", str(blocker))
    assert code == 2 and "--out/-o" in stderr and "is a file" in stderr


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _mkdir(path: Path) -> Path:
    path.mkdir()
    return path


def test_variants_of_one_method_are_told_apart_minimally(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "runs"
    env = {"task": "reach-v3"}
    write_run(root, "reach/student", 0, "distill", eval_report("fodmp", "reach", 0.9), env=env)
    write_run(root, "reach-w256/student", 0, "distill", eval_report("fodmp", "reach", 0.8), env=env, width=256)
    write_run(root, "reach-w256-seed1/student", 1, "distill", eval_report("fodmp", "reach", 0.7), env=env, width=256)
    out = tmp_path / "report"
    assert run_report(capsys, str(root), "-o", str(out))[0] == 0
    rows = table_rows((out / "report.md").read_text(), "## Success per task")[1:]
    # the two width-256 runs are seeds of one configuration (their names differ, their recipes do not)
    assert sorted((row[2], row[3]) for row in rows) == [("fodmp [reach-w256]", "0, 1"), ("fodmp [reach]", "0")]


def test_reports_under_other_lead_rules_are_kept_apart(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One model at 120 ms under the default lead rule, lead 0 and the predicted state (a report from before the
    lead state was recorded counts as predicted): three policies, none dropped as a repeat of another."""
    base = {"model": "120ms", "rtc": False, "lead_ticks": [3], "applied_delay_ms": {"p50": 120.0}}
    rules = {
        "eval-lat120ms.json": {"lead_setting": "auto", "lead_state": "current"},
        "eval-lat120ms-lead0.json": {"lead_setting": 0, "lead_state": "current"},
        "eval-lat120ms-predicted.json": {"lead_setting": "auto"},
    }
    for (name, rule), rate in zip(rules.items(), (0.8, 0.7, 0.4), strict=True):
        report = eval_report("fodmp", "reach", rate, simulated_latency={**base, **rule})
        (tmp_path / name).write_text(json.dumps(report))
    out = tmp_path / "report"
    assert run_report(capsys, *(str(tmp_path / n) for n in rules), "-o", str(out))[0] == 0
    markdown = (out / "report.md").read_text()
    labels = [row[0] for row in table_rows(markdown, "## Methods")[1:]]
    assert sorted(labels) == ["fodmp @120ms", "fodmp @120ms lead0", "fodmp @120ms predicted"]
    assert "the same model and eval setting as" not in markdown
