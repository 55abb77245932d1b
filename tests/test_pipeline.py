"""The tiny MetaWorld recipe end to end: collect, train-teacher, distill, eval and the `fodmp run` cache."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import REPO
from fodmp_cli.artifacts import file_sha256
from fodmp_cli.cli import main
from fodmp_cli.data.plan_inputs import load_plan_inputs, save_plan_inputs
from fodmp_cli.errors import UserError
from fodmp_cli.models.student import build_student
from fodmp_cli.recipe import RecipeError, load_recipe
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.runtime.policy_file import read_policy_metadata
from fodmp_cli.stages.distill import _initialise_from
from fodmp_cli.stages.metadata import student_model_meta
from fodmp_cli.stages.runner import run_stage
from fodmp_cli.stages.stamps import _stamp_path, read_stamp, stage_keys

RECIPE = str(REPO / "recipes" / "metaworld-reach-tiny.yaml")
EVAL_KEYS = {"method", "env", "episodes", "success_rate", "mean_score", "sampler_steps", "latency_ms", "seeds"}


def cli_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    capsys.readouterr()
    code = main([*args, "--json", "--quiet"])
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


def set_args(*overrides: str) -> list[str]:
    """``--set A --set B ...`` for the CLI."""
    return [arg for item in overrides for arg in ("--set", item)]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("tiny")


def test_stages_one_by_one(workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(workdir)
    collected = cli_json(capsys, "collect", RECIPE, "--out", "stages/data.zarr")
    assert collected["episodes"] == 4
    teacher = cli_json(capsys, "train-teacher", RECIPE, "--data", "stages/data.zarr", "--out", "stages/teacher")
    assert teacher["method"] == "mpd" and teacher["steps"] == 30
    meta = read_policy_metadata(Path("stages/teacher/policy.safetensors"))
    assert meta["kind"] == "teacher" and meta["control_dt"] > 0 and meta["horizon"]["pred"] == 16
    report = cli_json(capsys, "eval", "stages/teacher", "--episodes", "2")
    assert set(report) >= EVAL_KEYS
    assert report["episodes"] == 2 and 0.0 <= report["success_rate"] <= 1.0
    assert report["sampler_steps"] == 10 and report["latency_ms"]["p50"] > 0
    assert report["latency_ms"]["planner"] == "fused"  # the tiny recipe's MLP teacher (runtime/fused.py)
    assert min(report["seeds"]) >= 1_000_000  # disjoint from collection seeds (all below 999_983)
    assert Path("stages/teacher/eval.json").exists()
    # per-seed scores (for paired comparisons) average to the report's score, seed for seed
    assert list(report["scores_by_seed"]) == [str(s) for s in report["seeds"]]
    assert np.mean(list(report["scores_by_seed"].values())) == pytest.approx(report["mean_score"])
    again = cli_json(capsys, "eval", "stages/teacher", "--episodes", "2")
    assert again["successes_by_seed"] == report["successes_by_seed"]
    assert again["mean_score"] == report["mean_score"]  # same seeds, same plans
    student = cli_json(
        capsys,
        "distill",
        RECIPE,
        "--teacher",
        "stages/teacher",
        "--data",
        "stages/data.zarr",
        "--out",
        "stages/student",
    )
    assert student["method"] == "fodmp" and student["variant"] == "paper"
    student_report = cli_json(capsys, "eval", "stages/student", "--episodes", "2")
    assert student_report["network_calls_per_plan"] == 1 and student_report["kind"] == "student"
    assert student_report["latency_ms"]["planner"] == "fused"
    # --sampler-steps: the teacher at another ODE step count, reported beside (never over) eval.json.
    canonical = Path("stages/teacher/eval.json").read_bytes()
    three = cli_json(capsys, "eval", "stages/teacher", "--episodes", "1", "--sampler-steps", "3")
    assert three["sampler_steps"] == 3 and three["network_calls_per_plan"] == 3
    assert (
        three["written_to"].endswith("eval-steps3.json") and Path("stages/teacher/eval.json").read_bytes() == canonical
    )
    # ... and refused, by name, where it cannot apply: the paper's parameter-noise student is one-step only.
    assert main(["eval", "stages/student", "--episodes", "1", "--sampler-steps", "2", "--quiet"]) == 2
    assert "multistep sampling needs variant trajectory" in capsys.readouterr().err
    # --act-steps: another execution horizon, which sets how often the controller replans, beside eval.json too.
    assert report["act_steps"] == 8 and report["act_steps_override"] is None
    assert [report["latency_ms"]["plans"], three["latency_ms"]["plans"]] == [
        sum(-(-n // 8) for n in r["episode_steps"]) for r in (report, three)
    ]  # one plan per 8 executed steps, rounded up
    replan = cli_json(capsys, "eval", "stages/student", "--episodes", "1", "--act-steps", "3")
    assert replan["act_steps"] == 3 and replan["act_steps_override"] == 3
    assert replan["latency_ms"]["plans"] == -(-replan["episode_steps"][0] // 3)
    assert replan["written_to"].endswith("stages/student/eval-act3.json")
    both = cli_json(capsys, "eval", "stages/teacher", "--episodes", "1", "--sampler-steps", "2", "--act-steps", "1")
    assert both["written_to"].endswith("eval-steps2-act1.json")
    assert both["latency_ms"]["plans"] == both["episode_steps"][0]  # a plan at every step
    assert Path("stages/teacher/eval.json").read_bytes() == canonical
    text_out = ["eval", "stages/teacher", "--episodes", "1", "--act-steps", "2", "--quiet"]
    assert main(text_out) == 0
    assert "(10 network calls, fused planner, 2 steps of each plan executed)" in capsys.readouterr().out
    assert main(["eval", "stages/student", "--episodes", "1", "--act-steps", "1", "--quiet"]) == 0
    assert "over 1 episode, " in (out := capsys.readouterr().out) and "(1 network call, fused planner, 1 step of" in out
    assert main(["eval", "stages/teacher", "--episodes", "1", "--act-steps", "17", "--quiet"]) == 2
    assert "a plan of this policy has 16 steps, so execute 1 to 16" in capsys.readouterr().err


def test_eval_latency_benchmark_times_both_in_their_rollouts_and_writes_no_report(workdir: Path) -> None:
    """benchmarks/eval_latency.py: the issue's eval-loop measure, policies taking turns, run dirs left as they were."""
    before = {p: p.read_bytes() for p in Path(workdir, "stages").glob("*/eval*.json")}
    out = workdir / "eval-latency.json"
    script = REPO / "benchmarks" / "eval_latency.py"
    args = [str(script), "stages/teacher", "stages/student", "--episodes", "1", "--repeats", "2", "--out", str(out)]
    done = subprocess.run([sys.executable, *args], cwd=workdir, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    assert [[row["method"] for row in rows] for rows in result["rounds"]] == [["mpd", "fodmp"]] * 2
    assert [row["network_calls_per_plan"] for row in result["rounds"][0]] == [10, 1]
    for rows, ratios in zip(result["rounds"], result["speedup_p50_first_over_others"], strict=True):
        assert all(row["plans"] > 0 and row["p50_ms"] > 0 for row in rows)
        assert ratios == [pytest.approx(rows[0]["p50_ms"] / rows[1]["p50_ms"])]
    assert "median speed-up" in done.stdout
    ratios = [r[0] for r in result["speedup_p50_first_over_others"]]
    assert result["median_speedup"] == [pytest.approx(sum(ratios) / 2)]  # of two rounds, the median is their mean
    assert {p: p.read_bytes() for p in Path(workdir, "stages").glob("*/eval*.json")} == before
    missing = subprocess.run(
        [sys.executable, *args[:1], "stages/teacher", "stages/none"],
        cwd=workdir,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert missing.returncode != 0 and "stages/none" in missing.stderr and "Traceback" not in missing.stderr
    unwritable = subprocess.run(
        [sys.executable, *args[:-1], "stages"], cwd=workdir, capture_output=True, text=True, timeout=120
    )  # --out names a directory: refused before any rollout
    assert unwritable.returncode != 0 and "--out stages: is a directory" in unwritable.stderr
    assert "Traceback" not in unwritable.stderr


def test_recorded_plan_inputs_feed_the_endpoint_term(
    workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`fodmp eval --record-inputs` writes each plan's inputs; `distill.endpoint_observations` distils on them."""
    monkeypatch.chdir(workdir)
    rec = cli_json(
        capsys, "eval", "stages/teacher", "--episodes", "1", "--seed", "2000000", "--out", "stages/rec.json",
        "--record-inputs", "stages/inputs.safetensors",
    )  # fmt: skip
    rows = load_plan_inputs(Path("stages/inputs.safetensors"), 2, 39, 4)[0]
    assert rec["plan_inputs_written_to"] == "stages/inputs.safetensors"
    assert len(rows["obs"]) == rec["latency_ms"]["plans"] > 1 and "plan_inputs" not in rec
    args = ["--teacher", "stages/teacher", "--data", "stages/data.zarr", "--steps", "4"]
    inputs = "distill.endpoint_observations=stages/inputs.safetensors"
    endpoint = ["--set", "distill.endpoint_weight=1.0", "--set", inputs]
    student = cli_json(capsys, "distill", RECIPE, *args, "--out", "stages/student-endpoint", *endpoint)
    assert student["steps"] == 4
    manifest = json.loads(Path("stages/student-endpoint/manifest.json").read_text())
    assert manifest["distill"]["endpoint_observations"] == "stages/inputs.safetensors"
    recorded = read_policy_metadata(Path("stages/student-endpoint/policy.safetensors"))["endpoint_observations"]
    assert recorded["rows"] == len(rows["obs"]) and recorded["seeds"] == [2000000] and len(recorded["sha256"]) == 64
    # The recorded episodes are training data now: evaluating the student on them is refused.
    assert main(["eval", "stages/student-endpoint", "--episodes", "1", "--seed", "2000000", "--quiet"]) == 2
    assert "overlap the training episodes" in capsys.readouterr().err
    # Inputs recorded in another setup of the same env (here another MetaWorld task) are refused by name.
    other = load_plan_inputs(Path("stages/inputs.safetensors"), 2, 39, 4)[1]
    other["env"]["config"]["task"] = "dial-turn-v3"
    as_rows = [{k: rows[k][i].numpy() for k in rows} for i in range(len(rows["obs"]))]
    save_plan_inputs(Path("stages/other-task.safetensors"), as_rows, {k: other[k] for k in ("env", "seeds")})
    # A file that is not plan inputs, or none at all, is refused by name before any training.
    for bad, message in (
        ("stages/teacher/policy.safetensors", "not a plan-inputs file"),
        ("nope.st", "not found"),
        ("stages/other-task.safetensors", "task: 'dial-turn-v3' vs"),
    ):
        wrong = ["--set", "distill.endpoint_weight=1.0", "--set", f"distill.endpoint_observations={bad}"]
        assert main(["distill", RECIPE, *args, "--out", "stages/bad", *wrong, "--quiet"]) == 2
        assert message in capsys.readouterr().err
    assert not Path("stages/bad/policy.safetensors").exists()
    # A --record-inputs path that cannot be written is refused before the rollouts, and eval.json is kept.
    before = Path("stages/teacher/eval.json").read_bytes()
    assert main(["eval", "stages/teacher", "--episodes", "1", "--seed", "2000001", "--record-inputs", "stages"]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert Path("stages/teacher/eval.json").read_bytes() == before


def test_a_student_with_a_network_of_its_own(
    workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`distill.network`: a smaller student, freshly initialised, that eval and the policy file take unchanged; one
    differing from the teacher's only in dropout starts from the teacher's weights."""
    monkeypatch.chdir(workdir)
    args = ["--teacher", "stages/teacher", "--data", "stages/data.zarr", "--steps", "4"]
    small = ["--set", "distill.network.width=32", "--set", "distill.network.depth=1"]
    assert cli_json(capsys, "distill", RECIPE, *args, "--out", "stages/student-small", *small)["steps"] == 4
    meta = read_policy_metadata(Path("stages/student-small/policy.safetensors"))
    teacher_meta = read_policy_metadata(Path("stages/teacher/policy.safetensors"))
    assert meta["model"]["network"]["width"] == 32 and meta["model"]["network"]["depth"] == 1
    assert meta["model"]["student"]["teacher_network"] == teacher_meta["model"]["network"]
    assert meta["distill"]["network"]["width"] == 32 and meta["initialisation"] == "fresh"
    # Not quiet, the fresh start is said aloud: a network meant as the teacher's with one field changed shows here.
    assert main(["distill", RECIPE, *args, "--out", "stages/student-small-loud", *small]) == 0
    assert "starts from a fresh initialisation" in capsys.readouterr().err
    policy = Policy.from_file(Path("stages/student-small/policy.safetensors"))
    assert policy.model.net.inp.weight.shape[0] == 32
    report = cli_json(capsys, "eval", "stages/student-small", "--episodes", "1")
    assert report["network_calls_per_plan"] == 1 and report["episodes"] == 1
    # A network the recipe cannot build is refused by name before any training.
    bad = ["--set", "distill.network.width=2"]
    assert main(["distill", RECIPE, *args, "--out", "stages/student-bad", *bad, "--quiet"]) == 2
    assert "distill.network.width" in capsys.readouterr().err
    assert not Path("stages/student-bad").exists()

    # A network that differs from the teacher's only in dropout starts from the teacher's weights all the same.
    teacher_net = teacher_meta["model"]["network"]
    shape = [f"distill.network.{k}={v}" for k, v in teacher_net.items() if k != "dropout"]
    no_dropout = set_args(*shape, "distill.network.dropout=0.25")
    cli_json(capsys, "distill", RECIPE, *args, "--out", "stages/student-dropout", *no_dropout)
    meta = read_policy_metadata(Path("stages/student-dropout/policy.safetensors"))
    assert meta["initialisation"] == "teacher" and meta["model"]["network"]["dropout"] == 0.25
    moved = Policy.from_file(Path("stages/student-dropout/policy.safetensors")).model.net.inp.weight
    start = Policy.from_file(Path("stages/teacher/policy.safetensors")).model.net.inp.weight
    assert (moved - start).abs().max() < 0.01  # four small optimizer steps away, not a fresh draw

    # distill.init_from: a teacher of the student's shape, trained on the same data, initialises it.
    small_teacher = ["--set", "teacher.network.width=32", "--set", "teacher.network.depth=1"]
    data = ["--data", "stages/data.zarr", "--out", "stages/teacher-small"]
    cli_json(capsys, "train-teacher", RECIPE, *data, *small_teacher, "--set", "teacher.steps=5")
    init = ["--set", "distill.init_from=stages/teacher-small"]
    cli_json(capsys, "distill", RECIPE, *args, "--out", "stages/student-init", *small, *init)
    recorded = read_policy_metadata(Path("stages/student-init/policy.safetensors"))["init_from"]
    assert read_policy_metadata(Path("stages/student-init/policy.safetensors"))["initialisation"] == "init_from"
    assert recorded["path"] == "stages/teacher-small/policy.safetensors" and len(recorded["sha256"]) == 64
    recipe = load_recipe(RECIPE, ["distill.network.width=32", "distill.network.depth=1"])
    student_meta = student_model_meta(teacher_meta["model"], recipe.distill, 0.5)
    student = build_student(student_meta)
    teacher_policy = Policy.from_file(Path("stages/teacher/policy.safetensors"))
    _initialise_from(student, Path("stages/teacher-small"), student_meta, teacher_policy.normalizer)
    small_policy = Policy.from_file(Path("stages/teacher-small/policy.safetensors"))
    for name, value in small_policy.model.net.state_dict().items():
        torch.testing.assert_close(student.net.state_dict()[name], value, rtol=0, atol=0)
    # ... refused by name where its weights would mean something else: another network, or another kind of policy.
    refusals = (
        ("stages/teacher", "network: {"),
        ("stages/student-small", "is a student policy"),
        ("stages/no-such-teacher", "distill.init_from: stages/no-such-teacher: no such run directory"),
    )
    for wrong, message in refusals:
        bad = ["--set", f"distill.init_from={wrong}"]
        assert main(["distill", RECIPE, *args, "--out", "stages/student-bad", *small, *bad, "--quiet"]) == 2
        assert message in capsys.readouterr().err
    assert not Path("stages/student-bad/policy.safetensors").exists()


def test_recorded_plan_inputs_are_part_of_the_distill_key(tmp_path: Path) -> None:
    inputs = tmp_path / "inputs.safetensors"
    overrides = ["distill.endpoint_weight=1.0", f"distill.endpoint_observations={inputs}"]
    recipe = load_recipe(RECIPE, overrides)
    rows = [{"obs": np.zeros((2, 39)), "y0": np.zeros(4), "dy0": np.zeros(4)}]
    save_plan_inputs(inputs, rows, {})
    first = stage_keys(recipe)
    save_plan_inputs(inputs, rows * 2, {})  # re-recorded at the same path
    second = stage_keys(recipe)
    assert first["distill"] != second["distill"] and first["train-teacher"] == second["train-teacher"]


def test_the_initialising_teacher_is_part_of_the_distill_key(tmp_path: Path) -> None:
    """distill.init_from by content: a teacher re-trained at the same run directory re-runs distill."""
    run_dir = tmp_path / "teacher-small"
    run_dir.mkdir()
    keys = []
    for content in (b"first", b"second"):
        (run_dir / "policy.safetensors").write_bytes(content)
        keys.append(stage_keys(load_recipe(RECIPE, [f"distill.init_from={run_dir}"])))
    assert keys[0]["distill"] != keys[1]["distill"] and keys[0]["train-teacher"] == keys[1]["train-teacher"]


def test_the_execution_horizon_is_not_part_of_the_training_keys() -> None:
    """horizon.act is how many steps of each plan run before a replan: no stage that trains reads it."""
    default = stage_keys(load_recipe(RECIPE))
    assert stage_keys(load_recipe(RECIPE, ["horizon.act=4"])) == default
    for trained in ("horizon.obs=3", "horizon.pred=12"):
        changed = stage_keys(load_recipe(RECIPE, [trained]))
        assert changed["collect"] == default["collect"] and changed["train-teacher"] != default["train-teacher"]


def test_the_lead_state_is_part_of_an_evals_key_only_where_a_lead_applies() -> None:
    """In lockstep the lead state changes nothing: the eval key is the one it was before the field existed (the
    eval section without it); under a latency a different lead state re-runs the eval."""
    import hashlib
    import json as json_module

    from fodmp_cli.stages.stamps import EVAL_SECTIONS, eval_digest

    lockstep = load_recipe(RECIPE)
    before = lockstep.resolved()
    before["eval"].pop("lead_state")
    chosen = {name: before[name] if name == "eval" else before["horizon"]["act"] for name in sorted(EVAL_SECTIONS)}
    assert eval_digest(lockstep) == hashlib.sha256(json_module.dumps(chosen, sort_keys=True).encode()).hexdigest()
    assert eval_digest(load_recipe(RECIPE, ["eval.lead_state=predicted"])) == eval_digest(lockstep)
    timed = load_recipe(RECIPE, ["eval.latency=40ms"])
    assert eval_digest(load_recipe(RECIPE, ["eval.latency=40ms", "eval.lead_state=predicted"])) != eval_digest(timed)
    assert eval_digest(timed) != eval_digest(lockstep)


def test_stamps_carry_a_schema_and_a_newer_one_is_refused(tmp_path: Path) -> None:
    """A stamp without a schema (fodmp before stamps carried one) whose key is current counts as current; one
    written by a newer fodmp is refused by name instead of misread, and nothing is deleted."""
    recipe = load_recipe(RECIPE)
    key = stage_keys(recipe)["train-teacher"]
    output = tmp_path / "out"
    output.mkdir()
    (output / "policy.safetensors").write_bytes(b"trained for hours")

    def must_not_run(resume: bool) -> dict:
        raise AssertionError("the stage ran again")

    _stamp_path(output).write_text(json.dumps({"key": key, "complete": True, "result": {"steps": 7}}))
    assert run_stage("train-teacher", output, key, True, must_not_run) == ({"steps": 7}, "skipped")
    _stamp_path(output).write_text(json.dumps({"schema": 99, "key": key, "complete": True, "result": {}}))
    with pytest.raises(UserError, match="stage stamp schema 99 is newer than this fodmp's"):
        run_stage("train-teacher", output, key, True, must_not_run)
    assert (output / "policy.safetensors").read_bytes() == b"trained for hours"
    _stamp_path(output).unlink()
    (output / "policy.safetensors").unlink()
    output.rmdir()
    run_stage("train-teacher", output, key, True, lambda resume: {"resume": resume})
    assert read_stamp(output) == {"schema": 2, "key": key, "complete": True, "result": {"resume": False}}


def test_run_skips_up_to_date_stages_and_resumes_interrupted_ones(
    workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(workdir)
    first = cli_json(capsys, "run", RECIPE)
    assert [s["status"] for s in first["stages"].values()] == ["ran", "ran", "ran"]
    assert set(first["eval"]) == {"teacher", "student"}
    assert first["eval"]["student"]["network_calls_per_plan"] == 1
    assert first["eval_reused"] == []  # both timed in this run
    second = cli_json(capsys, "run", RECIPE)
    assert [s["status"] for s in second["stages"].values()] == ["skipped", "skipped", "skipped"]
    assert second["eval_reused"] == ["teacher", "student"]
    # A changed distill section re-runs distill only, and the student's eval: the teacher's timing is an old one.
    third = cli_json(capsys, "run", RECIPE, "--set", "distill.steps=20")
    assert [s["status"] for s in third["stages"].values()] == ["skipped", "skipped", "ran"]
    assert third["eval_reused"] == ["teacher"]
    # An interrupted stage (stamp written, not complete) with unchanged inputs resumes.
    stamp = _stamp_path(Path("runs/metaworld-reach-tiny/student"))
    data = json.loads(stamp.read_text())
    stamp.write_text(json.dumps({**data, "complete": False}))
    fourth = cli_json(capsys, "run", RECIPE, "--set", "distill.steps=20")
    assert fourth["stages"]["distill"]["status"] == "resumed"
    # Another execution horizon re-runs only the evals, which execute it without retraining either policy.
    fifth = cli_json(capsys, "run", RECIPE, "--set", "distill.steps=20", "--set", "horizon.act=4")
    assert [s["status"] for s in fifth["stages"].values()] == ["skipped", "skipped", "skipped"]
    assert {rep["act_steps"] for rep in fifth["eval"].values()} == {4}
    student = Path("runs/metaworld-reach-tiny/student")
    report = json.loads((student / "eval.json").read_text())
    assert report["act_steps"] == 4 and report["act_steps_override"] == 4  # the policy file still says 8
    assert read_policy_metadata(student / "policy.safetensors")["horizon"]["act"] == 8
    # The stage's report is eval.json only: eval-act4.json is `fodmp eval --act-steps 4`'s, never overwritten here.
    assert report["written_to"] == str(student / "eval.json") and not (student / "eval-act4.json").exists()
    sixth = cli_json(capsys, "run", RECIPE, "--set", "distill.steps=20")  # back to the act the policies carry
    assert [s["status"] for s in sixth["stages"].values()] == ["skipped", "skipped", "skipped"]
    assert json.loads((student / "eval.json").read_text())["act_steps_override"] is None
    assert {rep["act_steps"] for rep in sixth["eval"].values()} == {8}
    capsys.readouterr()
    assert main(["run", RECIPE, "--set", "distill.steps=20", "--quiet"]) == 0  # all up to date: the text summary
    text = capsys.readouterr().out
    assert text.count("(1 network call, fused planner, 8 steps of each plan executed)") == 1 and "report: " in text
    assert "both evals reused from earlier runs" in text


def test_run_records_the_teachers_rollouts_for_the_endpoint_term(
    workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`distill.endpoint_rollouts`: a stage between the teacher and distill records the teacher's own closed-loop
    plan inputs, which the endpoint term draws its states from; the stage and distill are cached like the others."""
    monkeypatch.chdir(workdir)
    sets = ["distill.run_dir=runs/{name}/student-rollouts", "distill.steps=4", "distill.endpoint_weight=1.0"]
    args = set_args(*sets, "distill.endpoint_rollouts.episodes=2")
    first = cli_json(capsys, "run", RECIPE, *args)
    assert list(first["stages"]) == ["collect", "train-teacher", "record-rollouts", "distill"]
    assert first["stages"]["record-rollouts"]["status"] == "ran" and first["stages"]["distill"]["status"] == "ran"
    rollouts = Path("runs/metaworld-reach-tiny/teacher-rollouts")
    assert json.loads((rollouts / "eval.json").read_text())["seeds"] == [1_200_000, 1_200_001]
    recorded = read_policy_metadata(Path("runs/metaworld-reach-tiny/student-rollouts/policy.safetensors"))
    assert recorded["endpoint_observations"]["path"] == str(rollouts / "plan-inputs.safetensors")
    assert recorded["endpoint_observations"]["seeds"] == [1_200_000, 1_200_001]
    # Up to date: distill's key digests the recorded file, which the first run made only after computing keys.
    second = cli_json(capsys, "run", RECIPE, *args)
    assert {s["status"] for s in second["stages"].values()} == {"skipped"}
    # Other rollouts re-record them and re-distil.
    more = set_args(*sets, "distill.endpoint_rollouts.episodes=3")
    third = cli_json(capsys, "run", RECIPE, *more)
    assert [third["stages"][s]["status"] for s in ("train-teacher", "record-rollouts", "distill")] == [
        "skipped",
        "ran",
        "ran",
    ]
    # The rollouts' seeds are training seeds now: eval refuses the student on them.
    capsys.readouterr()
    assert main(["eval", "runs/metaworld-reach-tiny/student-rollouts", "--seed", "1200000", "--quiet"]) == 2
    assert "eval seeds overlap the training episodes' seeds" in capsys.readouterr().err
    # A lost rollouts file is recorded again (the stage is not up to date without it), and distill then reads it.
    (rollouts / "plan-inputs.safetensors").unlink()
    fourth = cli_json(capsys, "run", RECIPE, *more)
    assert fourth["stages"]["record-rollouts"]["status"] == "resumed"
    assert (rollouts / "plan-inputs.safetensors").exists()
    # The worker count changes no output, so it re-runs nothing.
    workers = cli_json(capsys, "run", RECIPE, *more, "--set", "distill.endpoint_rollouts.workers=2")
    assert {s["status"] for s in workers["stages"].values()} == {"skipped"}
    # Refused by name: rollouts on the eval's seeds, without the endpoint term, or beside a recorded file.
    for extra, message in (
        (["distill.endpoint_rollouts.seed=1000001"], "overlap the eval's"),
        (["distill.endpoint_weight=0", "distill.endpoint_rollouts.episodes=2"], "need endpoint_weight > 0"),
        (["distill.endpoint_rollouts.episodes=2", "distill.endpoint_observations=x.safetensors"], "not both"),
        (["distill.endpoint_rollouts.run_dir=runs/{name}/teacher"], "is teacher.run_dir's"),
    ):
        assert main(["run", RECIPE, *args, *set_args(*extra), "--quiet"]) == 2
        assert message in capsys.readouterr().err
    # `fodmp distill` alone records them where there are none, as the stage fodmp run has, and reads them.
    elsewhere = ["--set", "distill.endpoint_rollouts.run_dir=runs/none"]
    assert main(["distill", RECIPE, *args, *elsewhere, "--out", "runs/x-rollouts", "--quiet"]) == 0
    assert read_stamp(Path("runs/none"))["complete"] and Path("runs/none/plan-inputs.safetensors").exists()
    recorded = read_policy_metadata(Path("runs/x-rollouts/policy.safetensors"))["endpoint_observations"]
    assert recorded["path"] == "runs/none/plan-inputs.safetensors"
    # ... and names what records them where --data keeps it from recording (the rollouts follow the recipe's data).
    elsewhere = [
        "--set",
        "distill.endpoint_rollouts.run_dir=runs/none2",
        "--data",
        "runs/metaworld-reach-tiny/data.zarr",
    ]
    assert main(["distill", RECIPE, *args, *elsewhere, "--out", "runs/x2", "--quiet"]) == 2
    assert "are not recorded yet: `fodmp run RECIPE` or `fodmp distill RECIPE`" in capsys.readouterr().err


def test_run_trains_the_students_starting_point(
    workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`distill.init_teacher`: a stage after the teacher trains a teacher of the student's own (smaller) network on
    the same data, which initialises the student as `distill.init_from` would; cached like the other stages."""
    monkeypatch.chdir(workdir)
    sets = ["distill.run_dir=runs/{name}/student-small", "distill.steps=4", "distill.network.width=32"]
    sets += ["distill.network.depth=1"]
    args = set_args(*sets, "distill.init_teacher.steps=5")
    first = cli_json(capsys, "run", RECIPE, *args)
    assert list(first["stages"]) == ["collect", "train-teacher", "train-init-teacher", "distill"]
    assert first["stages"]["train-init-teacher"]["status"] == "ran" and first["stages"]["distill"]["status"] == "ran"
    init_policy = Path("runs/metaworld-reach-tiny/teacher-init/policy.safetensors")
    init_meta = read_policy_metadata(init_policy)
    teacher_meta = read_policy_metadata(Path("runs/metaworld-reach-tiny/teacher/policy.safetensors"))
    assert init_meta["kind"] == "teacher" and first["stages"]["train-init-teacher"]["steps"] == 5
    assert init_meta["model"]["network"] == {**teacher_meta["model"]["network"], "width": 32, "depth": 1}
    student = read_policy_metadata(Path("runs/metaworld-reach-tiny/student-small/policy.safetensors"))
    assert student["initialisation"] == "init_teacher" and student["model"]["network"]["width"] == 32
    manifest = json.loads((init_policy.parent / "manifest.json").read_text())
    assert manifest["stage"] == "train-init-teacher" and manifest["recipe"]["teacher"]["network"]["width"] == 32
    assert manifest["recipe"]["distill"]["init_teacher"] is None  # the recipe that trained it, valid as it stands
    assert student["init_from"] == {"path": str(init_policy), "sha256": file_sha256(init_policy)}
    moved = Policy.from_file(Path("runs/metaworld-reach-tiny/student-small/policy.safetensors")).model.net.inp.weight
    start = Policy.from_file(init_policy).model.net.inp.weight
    assert (moved - start).abs().max() < 0.01  # four small optimizer steps from the starting point
    # Up to date: distill's key digests the starting point, which the first run made only after computing keys.
    second = cli_json(capsys, "run", RECIPE, *args)
    assert {s["status"] for s in second["stages"].values()} == {"skipped"}
    # Another starting point re-trains it and re-distils; the distilled teacher stays as it was.
    more = set_args(*sets, "distill.init_teacher.steps=6")
    third = cli_json(capsys, "run", RECIPE, *more)
    assert [third["stages"][s]["status"] for s in ("train-teacher", "train-init-teacher", "distill")] == [
        "skipped",
        "ran",
        "ran",
    ]
    # A lost starting point is written again from its checkpoints, and the student is left as it is.
    student_file = Path("runs/metaworld-reach-tiny/student-small/policy.safetensors")
    before = file_sha256(student_file)
    init_policy.unlink()
    fourth = cli_json(capsys, "run", RECIPE, *more)
    assert fourth["stages"]["train-init-teacher"]["status"] == "resumed" and init_policy.exists()
    assert fourth["stages"]["distill"]["status"] == "skipped" and file_sha256(student_file) == before
    # Refused by name: beside init_from, without a network of the student's own, or in another stage's directory.
    for extra, message in (
        (["distill.init_from=runs/metaworld-reach-tiny/teacher"], "not both"),
        (["distill.network=null"], "set distill.network"),
        (["distill.init_teacher.run_dir=runs/{name}/teacher"], "is teacher.run_dir's"),
        (["distill.init_teacher.run_dir=runs/{name}/student-small"], "is distill.run_dir's"),
        (["distill.init_teacher.run_dir=runs/{name}/student-small/init"], "lie one inside the other"),
    ):
        assert main(["run", RECIPE, *args, *set_args(*extra), "--quiet"]) == 2
        assert message in capsys.readouterr().err
    # `fodmp distill` alone trains the starting point where there is none, as the stage fodmp run has.
    elsewhere = ["--set", "distill.init_teacher.run_dir=runs/none"]
    assert main(["distill", RECIPE, *args, *elsewhere, "--out", "runs/x", "--quiet"]) == 0
    assert read_stamp(Path("runs/none"))["complete"] and Path("runs/none/policy.safetensors").exists()
    assert (
        read_policy_metadata(Path("runs/x/policy.safetensors"))["init_from"]["path"] == "runs/none/policy.safetensors"
    )
    # With --data (the starting point trains on the recipe's data) it names what trains it, and writes nothing.
    elsewhere = ["--set", "distill.init_teacher.run_dir=runs/none2", "--data", "runs/metaworld-reach-tiny/data.zarr"]
    assert main(["distill", RECIPE, *args, *elsewhere, "--out", "runs/x2", "--quiet"]) == 2
    assert "is not trained yet: `fodmp run RECIPE` or `fodmp distill RECIPE`" in capsys.readouterr().err
    assert not Path("runs/x2").exists()
    # ... and refuses one its stamp says is stale (trained for steps=6, asked for 5) or unfinished; where `fodmp run`
    # did not make it (no stamp) it is taken as it is, as init_from would be.
    data = ["--data", "runs/metaworld-reach-tiny/data.zarr"]
    assert main(["distill", RECIPE, *args, *data, "--out", "runs/x2", "--quiet"]) == 2
    assert "stamp says it was trained for other settings" in capsys.readouterr().err
    assert main(["distill", RECIPE, *more, *data, "--out", "runs/y", "--quiet"]) == 0  # the stamp's own settings
    stamp = _stamp_path(init_policy.parent)
    stamp.write_text(json.dumps({**json.loads(stamp.read_text()), "complete": False}))
    assert main(["distill", RECIPE, *more, *data, "--out", "runs/x2", "--quiet"]) == 2
    assert "its training did not finish" in capsys.readouterr().err
    assert not Path("runs/x2").exists()
    # Without --data, `fodmp distill` resumes the unfinished starting point as fodmp run would, then distils.
    assert main(["distill", RECIPE, *more, "--out", "runs/x3", "--quiet"]) == 0
    assert read_stamp(init_policy.parent)["complete"]
    stamp.unlink()
    assert main(["distill", RECIPE, *args, *data, "--out", "runs/x4", "--quiet"]) == 0
    assert read_policy_metadata(Path("runs/x4/policy.safetensors"))["initialisation"] == "init_teacher"


def test_init_teacher_fields_equal_to_the_teachers_train_the_same_starting_point() -> None:
    """Spelling out the default (the teacher's steps and dropout) trains the same starting point: its key stays;
    another value moves the starting point's and the student's keys and no earlier one."""
    base = ["distill.network.width=48", "teacher.network.dropout=0.1", "distill.init_teacher.run_dir=runs/i"]
    unset = stage_keys(load_recipe(RECIPE, base))
    teacher_steps = load_recipe(RECIPE).teacher.steps
    spelled = load_recipe(
        RECIPE, [*base, f"distill.init_teacher.steps={teacher_steps}", "distill.init_teacher.dropout=0.1"]
    )
    assert spelled.init_teacher_recipe().teacher == load_recipe(RECIPE, base).init_teacher_recipe().teacher
    assert stage_keys(spelled)["train-teacher"] == unset["train-teacher"]
    other = stage_keys(load_recipe(RECIPE, [*base, "distill.init_teacher.dropout=0.2"]))
    assert other["train-teacher"] == unset["train-teacher"] and other["distill"] != unset["distill"]


def test_the_init_teacher_section_is_the_teachers_with_the_students_shape() -> None:
    recipe = load_recipe(RECIPE, ["distill.network.width=48", "teacher.network.dropout=0.1"])
    with pytest.raises(RecipeError, match=r"set distill\.network"):
        load_recipe(RECIPE, ["distill.init_teacher.steps=7"])
    init = load_recipe(
        RECIPE, ["distill.network.width=48", "teacher.network.dropout=0.1", "distill.init_teacher.steps=7"]
    )
    teacher = init.init_teacher_recipe().teacher
    assert teacher.network == recipe.distill.network.model_copy(update={"dropout": 0.1})  # the teacher's dropout
    assert teacher.steps == 7 and teacher.run_dir == "runs/{name}/teacher-init"
    assert teacher.model_dump(exclude={"network", "steps", "run_dir"}) == recipe.teacher.model_dump(
        exclude={"network", "steps", "run_dir"}
    )
    own = load_recipe(RECIPE, ["distill.network.width=48", "distill.init_teacher.dropout=0.2"])
    assert own.init_teacher_recipe().teacher.network.dropout == 0.2
    assert own.init_teacher_recipe().env_config == own.env_config  # resolved plugin configs come along


def test_the_data_and_teacher_keys_are_the_ones_stamped_before_distill_had_an_experimental_section() -> None:
    """Moving distillation's ablations under distill.experimental (stamp schema 2) changed only the distill key: a
    `fodmp run` after the change re-distils, and re-collects or retrains no teacher (keys as computed at 52eaa09)."""
    keys = stage_keys(load_recipe(RECIPE))
    assert keys["collect"] == "f7b28362fa76ed0d6432a0acdeb48c710f1b1a384272a67413378e10244d3563"
    assert keys["train-teacher"] == "137f565c60cac989f7a73785a4bbbb7be6d819b37dea26de0a45540043f25830"
    assert keys["distill"] != "15c381e97a28c1ae3b6e3077e1c974dbea19d805fccb61e6ab2f6e89b4a03450"


def test_the_jitters_scale_keys_distill_only_where_it_is_not_the_default() -> None:
    """endpoint_obs_noise_scale came after runs were stamped: at its default (what they did) it leaves every key as
    it was, so they stay current; motion re-distils and leaves the data and the teacher alone."""
    jitter = ["distill.endpoint_weight=1.0", "distill.endpoint_obs_noise=0.5"]
    keys = stage_keys(load_recipe(RECIPE, jitter))
    assert stage_keys(load_recipe(RECIPE, [*jitter, "distill.endpoint_obs_noise_scale=uniform"])) == keys
    motion = stage_keys(load_recipe(RECIPE, [*jitter, "distill.endpoint_obs_noise_scale=motion"]))
    assert motion["train-teacher"] == keys["train-teacher"] and motion["distill"] != keys["distill"]


def test_the_rollouts_worker_count_is_no_part_of_the_keys() -> None:
    rollouts = ["distill.endpoint_weight=1.0", "distill.endpoint_rollouts.episodes=3"]
    keys = stage_keys(load_recipe(RECIPE, rollouts))
    assert stage_keys(load_recipe(RECIPE, [*rollouts, "distill.endpoint_rollouts.workers=2"])) == keys
    assert (
        stage_keys(load_recipe(RECIPE, [*rollouts, "distill.endpoint_rollouts.episodes=4"]))["distill"]
        != keys["distill"]
    )


def test_stage_errors_exit_2(
    workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(workdir)
    assert main(["train-teacher", RECIPE, "--data", "missing.zarr", "--quiet"]) == 2
    assert "dataset not found" in capsys.readouterr().err
    assert main(["eval", "no-such-run"]) == 2
    assert "no such run directory" in capsys.readouterr().err
    assert main(["distill", RECIPE, "--teacher", "no-such-run", "--quiet"]) == 2
    capsys.readouterr()
    # a student with a starting point of its own: the missing teacher is named before that trains
    own_start = ["--set", "distill.network.width=16", "--set", "distill.init_teacher.run_dir=never-trained"]
    assert main(["distill", RECIPE, "--teacher", "no-such-run", *own_start, "--quiet"]) == 2
    assert "no-such-run: no such run directory" in capsys.readouterr().err and not Path("never-trained").exists()
    # `fodmp run` never deletes an output it did not make: a foreign teacher run directory is refused ...
    Path("foreign_run").mkdir(exist_ok=True)
    (Path("foreign_run") / "precious").write_text("user data")
    args = ["run", RECIPE, "--quiet", "--set", "name=other", "--set", "teacher.run_dir=foreign_run"]
    assert main(args) == 2
    assert "was not made by `fodmp run`" in capsys.readouterr().err
    assert (Path("foreign_run") / "precious").read_text() == "user data"
    # ... and a foreign dataset is adopted only through collect's own compatibility check.
    Path("foreign.zarr").mkdir(exist_ok=True)
    (Path("foreign.zarr") / "precious").write_text("user data")
    assert main(["run", RECIPE, "--quiet", "--set", "name=other2", "--set", "data.path=foreign.zarr"]) == 2
    capsys.readouterr()
    assert (Path("foreign.zarr") / "precious").read_text() == "user data"
    suite = str(REPO / "recipes" / "metaworld-easy.yaml")
    assert main(["train-teacher", suite, "--quiet"]) == 2
    assert "suite" in capsys.readouterr().err


def test_latency_sweep_runs_each_setting_once_and_keeps_other_lead_rules_apart(workdir: Path) -> None:
    """benchmarks/latency_sweep.py: one report per setting beside the run, reused on a second call, and a --lead-ticks
    sweep written beside the default rule's reports rather than over them."""
    script = REPO / "benchmarks" / "latency_sweep.py"
    base = [str(script), "stages/student", "--episodes", "1", "--no-measured", "--no-paper", "--latencies", "40ms"]

    def sweep(*extra: str) -> dict:
        out = workdir / "sweep.json"
        done = subprocess.run(
            [sys.executable, *base, *extra, "--out", str(out)], cwd=workdir, capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, done.stderr
        return json.loads(out.read_text())

    default = sweep()
    report = workdir / "stages/student/eval-lat40ms.json"
    assert default["rows"][0]["report"] == "stages/student/eval-lat40ms.json" and default["lead_ticks"] == "auto"
    written = report.stat().st_mtime_ns
    assert sweep()["rows"][0]["report"].endswith("eval-lat40ms.json") and report.stat().st_mtime_ns == written
    lead0 = sweep("--lead-ticks", "0")
    assert lead0["rows"][0]["report"] == "stages/student/eval-lat40ms-lead0.json"
    assert json.loads((workdir / lead0["rows"][0]["report"]).read_text())["simulated_latency"]["lead_setting"] == 0
    assert report.stat().st_mtime_ns == written
    predicted = sweep("--lead-state", "predicted")
    assert predicted["rows"][0]["report"] == "stages/student/eval-lat40ms-predicted.json"
    assert predicted["lead_state"] == "predicted" and default["lead_state"] == "current"
    again = json.loads((workdir / predicted["rows"][0]["report"]).read_text())["simulated_latency"]
    assert again["lead_state"] == "predicted" and report.stat().st_mtime_ns == written
    bad = subprocess.run([sys.executable, *base, "--lead-ticks", "soon"], cwd=workdir, capture_output=True, text=True)
    assert bad.returncode == 2 and "expected a number of ticks (>= 0) or auto" in bad.stderr
