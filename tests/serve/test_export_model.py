"""``fodmp export safetensors`` and ``fodmp inspect``: a self-contained file that plans exactly like its
run, and refusal (exit 2, a message naming the problem) of truncated, tampered and incompatible files."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from serve_support import tiny_student

from fodmp_cli.artifacts import atomic_save_safetensors
from fodmp_cli.cli import main
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.runtime.policy_file import load_policy_tensors, read_policy_metadata, tensors_sha256
from fodmp_cli.stages.evaluate import evaluate


@pytest.fixture(scope="module")
def student(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_student(tmp_path_factory)


@pytest.fixture(scope="module")
def exported(student: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "model.safetensors"
    assert main(["export", "safetensors", str(student.parent), "-o", str(out), "--json"]) == 0
    return out


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_export_is_self_contained_and_records_where_it_came_from(student: Path, exported: Path) -> None:
    meta = read_policy_metadata(exported)
    source = read_policy_metadata(student)
    tensors = load_policy_tensors(exported)
    assert set(tensors) == set(load_policy_tensors(student))
    assert meta["tensors_sha256"] == tensors_sha256(tensors)
    for key in ("kind", "method", "env", "control_dt", "obs_key", "action_mapping", "horizon", "model", "sampler"):
        assert meta[key] == source[key]
    export = meta["export"]
    assert export["source"]["path"] == str(student.resolve()) and len(export["source"]["file_sha256"]) == 64
    assert export["recipe"]["name"] == "metaworld-reach-tiny" and export["exported_at"].endswith("Z")
    assert "torch" in export["packages"]


def test_exported_file_plans_exactly_like_the_run_directory(student: Path, exported: Path) -> None:
    run_policy, file_policy = Policy.from_file(student, seed=3), Policy.from_file(exported, seed=3)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = rng.normal(size=(run_policy.obs_steps, run_policy.obs_dim))
        y0, dy0 = rng.normal(size=run_policy.dof), rng.normal(size=run_policy.dof)
        a, b = run_policy.plan(obs, y0, dy0), file_policy.plan(obs, y0, dy0)
        np.testing.assert_array_equal(a.params, b.params)
        np.testing.assert_array_equal(a.pos, b.pos)
        np.testing.assert_array_equal(a.vel, b.vel)


def test_eval_of_the_file_matches_eval_of_the_run(student: Path, exported: Path, tmp_path: Path) -> None:
    run = evaluate(student.parent, episodes=1, seed=1_000_000, max_steps=24, out=tmp_path / "run.json", quiet=True)
    file = evaluate(exported, episodes=1, seed=1_000_000, max_steps=24, quiet=True)
    for key in ("successes_by_seed", "scores_by_seed", "mean_score", "episode_steps", "smoothness", "seeds"):
        assert file[key] == run[key], key  # smoothness is a function of the commanded trajectory


def test_inspect_prints_the_metadata(exported: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "inspect", str(exported), "--json")
    assert code == 0
    report = json.loads(out)
    assert report["digest_verified"] and report["metadata"]["kind"] == "student"
    assert report["tensors"]["by_prefix"].keys() == {"model", "normalizer"}
    code, out, _ = run_cli(capsys, "inspect", str(exported))
    assert code == 0 and "fodmp student for metaworld (reach-v3)" in out and "(verified)" in out
    assert "horizon obs 2 / pred 16 / act 8" in out and "metadata:" in out and "exported" in out


def data_offset(path: Path) -> int:
    return 8 + struct.unpack("<Q", path.read_bytes()[:8])[0]


def test_truncated_file_is_refused(exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "truncated.safetensors"
    data = exported.read_bytes()
    bad.write_bytes(data[: len(data) - 100])
    for command in (["inspect", str(bad)], ["eval", str(bad), "--episodes", "1"], ["serve", str(bad), "--zenoh"]):
        code, _, err = run_cli(capsys, *command)
        assert code == 2 and str(bad) in err and "not a readable safetensors file" in err, command
    bad.write_bytes(data[:5])
    code, _, err = run_cli(capsys, "inspect", str(bad))
    assert code == 2 and "not a readable safetensors file" in err


def test_tampered_tensor_bytes_are_refused(exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "tampered.safetensors"
    data = bytearray(exported.read_bytes())
    data[data_offset(exported) + 101] ^= 0x40  # one bit of one weight
    bad.write_bytes(bytes(data))
    for command in (["inspect", str(bad)], ["eval", str(bad), "--episodes", "1"], ["serve", str(bad), "--zenoh"]):
        code, _, err = run_cli(capsys, *command)
        assert code == 2 and "tensor digest mismatch" in err, (command, err)
    with pytest.raises(Exception, match="tensor digest mismatch"):
        Policy.from_file(bad)


def rewrite_metadata(source: Path, target: Path, **changes: object) -> None:
    tensors = load_policy_tensors(source)
    meta = {**read_policy_metadata(source), **changes}
    atomic_save_safetensors(target, tensors, metadata={"fodmp": json.dumps(meta)})


def test_incompatible_format_version_is_refused(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "future.safetensors"
    rewrite_metadata(exported, bad, format_version=99)
    code, _, err = run_cli(capsys, "inspect", str(bad))
    assert code == 2 and "policy format version 99 is not supported (this fodmp reads 1, 2)" in err


def test_not_a_policy_file_is_refused(exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "plain.safetensors"
    atomic_save_safetensors(bad, load_policy_tensors(exported))  # a safetensors file without fodmp metadata
    code, _, err = run_cli(capsys, "inspect", str(bad))
    assert code == 2 and "has no fodmp metadata" in err
    (tmp_path / "text.safetensors").write_text("hello")
    code, _, err = run_cli(capsys, "inspect", str(tmp_path / "text.safetensors"))
    assert code == 2 and "not a readable safetensors file" in err


def test_a_file_without_digests_is_refused_unless_trusted(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    unsigned = tmp_path / "unsigned.safetensors"
    tensors = load_policy_tensors(exported)
    meta = {k: v for k, v in read_policy_metadata(exported).items() if k != "tensors_sha256"}
    atomic_save_safetensors(unsigned, tensors, metadata={"fodmp": json.dumps(meta)})
    for command in (["inspect", str(unsigned)], ["eval", str(unsigned), "--episodes", "1"]):
        code, _, err = run_cli(capsys, *command)
        assert code == 2 and "has no tensor digest" in err and "--trust-unverified" in err, (command, err)
    code, out, err = run_cli(capsys, "inspect", str(unsigned), "--trust-unverified", "--json")
    assert code == 0 and not json.loads(out)["digest_verified"], err
    verified = tmp_path / "verified.safetensors"
    code, _, err = run_cli(capsys, "export", "safetensors", str(unsigned), "-o", str(verified), "--trust-unverified")
    assert code == 0, err
    assert Policy.from_file(verified).kind == "student"  # the export carries both digests


def test_format_1_files_with_their_tensor_digest_still_load(exported: Path, tmp_path: Path) -> None:
    legacy = tmp_path / "legacy.safetensors"
    tensors = load_policy_tensors(exported)
    meta = {**read_policy_metadata(exported), "format_version": 1}
    atomic_save_safetensors(legacy, tensors, metadata={"fodmp": json.dumps(meta)})
    assert Policy.from_file(legacy).kind == "student"


def test_export_flag_errors(student: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run_cli(capsys, "export", "safetensors", str(student.parent))
    assert code == 2 and "--out/-o: required" in err
    code, _, err = run_cli(capsys, "export", "safetensors", str(student.parent), "-o", str(tmp_path))
    assert code == 2 and "is a directory" in err
    code, _, err = run_cli(capsys, "export", "safetensors", str(student), "-o", str(student))
    assert code == 2 and "is the source policy file itself" in err
    code, _, err = run_cli(capsys, "export", "safetensors", str(tmp_path / "nope"), "-o", str(tmp_path / "m.st"))
    assert code == 2 and "no such run directory or model file" in err
    code, _, err = run_cli(capsys, "export", "safetensors", str(student), "-o", str(tmp_path / "typo" / "m.st"))
    assert code == 2 and f"directory {tmp_path / 'typo'} does not exist" in err and not (tmp_path / "typo").exists()


def test_a_runs_weights_file_and_a_recipe_are_pointed_to_what_the_command_takes(
    student: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """inspect/eval on model.safetensors name the policy beside it; on a recipe say what the command takes."""
    weights = student.parent / "model.safetensors"
    code, _, err = run_cli(capsys, "inspect", str(weights))
    assert code == 2 and str(student.parent / "policy.safetensors") in err and "EMA" in err
    recipe = tmp_path / "x.yaml"
    recipe.write_text("name: x\n")
    for command in (["inspect", str(recipe)], ["eval", str(recipe)]):
        code, _, err = run_cli(capsys, *command)
        assert code == 2 and "is a recipe" in err and "fodmp run RECIPE" in err, command
