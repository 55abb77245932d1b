"""Bad policy files: one validation (runtime/policy_file.py's reading path) refuses invalid content with exit 2 and
a message naming the key, in eval, serve, export and inspect alike; the digests cover the metadata as well as the
tensors, and a file without digests is refused unless the user vouches for it (--trust-unverified)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors import safe_open
from serve_support import free_port, tiny_student

from fodmp_cli.artifacts import atomic_save_safetensors
from fodmp_cli.cli import main
from fodmp_cli.errors import UserError
from fodmp_cli.runtime.policy_file import (
    METADATA_DIGEST_KEY,
    METADATA_KEY,
    read_policy_file,
    read_policy_metadata,
    tensors_sha256,
)
from fodmp_cli.serve import server


@pytest.fixture(scope="module")
def student(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_student(tmp_path_factory)


def stored(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    meta = json.loads(safe_open(str(path), "pt").metadata()[METADATA_KEY])
    with safe_open(str(path), "pt") as fh:
        return meta, {name: fh.get_tensor(name) for name in fh.keys()}  # noqa: SIM118 - safe_open has no iterator


def write(path: Path, meta: Any, tensors: dict[str, torch.Tensor], resign: bool = True) -> Path:
    """``meta`` (any JSON) with ``tensors``; ``resign`` recomputes both digests as docs/wire-format.md specifies, so
    the file is consistent and only its content is wrong."""
    if resign and isinstance(meta, dict):
        meta = {**meta, "tensors_sha256": tensors_sha256(tensors)}
    text = json.dumps(meta, sort_keys=True)
    digest = hashlib.sha256(text.encode()).hexdigest()
    atomic_save_safetensors(path, tensors, metadata={METADATA_KEY: text, METADATA_DIGEST_KEY: digest})
    return path


def with_weight(tensors: dict[str, torch.Tensor], value: float) -> dict[str, torch.Tensor]:
    name = next(k for k in sorted(tensors) if k.startswith("model.net.") and tensors[k].ndim == 2)
    changed = dict(tensors)
    changed[name] = tensors[name].clone()
    changed[name].view(-1)[0] = value
    return changed


def variants(student: Path, root: Path) -> dict[str, tuple[Path, str]]:
    """name -> (a file whose digests are consistent but whose content is wrong, text the refusal must contain)."""
    meta, tensors = stored(student)
    out = {}

    def add(name: str, meta: Any, arrays: dict[str, torch.Tensor], mention: str) -> None:
        out[name] = (write(root / f"{name}.safetensors", meta, arrays), mention)

    add("nan weight", meta, with_weight(tensors, float("nan")), "holds NaN or Inf")
    infinite = {**tensors, "normalizer.obs.scale": torch.full_like(tensors["normalizer.obs.scale"], float("inf"))}
    add("inf normalizer", meta, infinite, "normalizer.obs.scale holds NaN or Inf")
    add("horizon.pred -3", {**meta, "horizon": {**meta["horizon"], "pred": -3}}, tensors, "horizon.pred")
    add("act beyond pred", {**meta, "horizon": {**meta["horizon"], "act": 99}}, tensors, "act (99) must not exceed")
    for key in ("kind", "model", "horizon", "sampler", "control_dt", "method", "env"):
        add(f"no {key}", {k: v for k, v in meta.items() if k != key}, tensors, f"metadata {key}: required field")
    add("wrong dof", {**meta, "model": {**meta["model"], "dof": 5}}, tensors, "model.dof 5")
    add("control_dt text", {**meta, "control_dt": "fast"}, tensors, "metadata control_dt")
    add("control_dt 0", {**meta, "control_dt": 0}, tensors, "metadata control_dt")
    add("metadata a list", [meta], tensors, "metadata must be a JSON object, found list")
    add("sampler steps 0", {**meta, "sampler": {**meta["sampler"], "steps": 0}}, tensors, "metadata sampler.steps")
    add("network width", {**meta, "model": {**meta["model"], "network": {**meta["model"]["network"], "width": 32}}},
        tensors, "the metadata (model.dof")  # fmt: skip
    add("unknown decoder", {**meta, "model": {**meta["model"], "decoder": {"name": "nope", "config": {}}}}, tensors,
        "model.decoder")  # fmt: skip
    return out


@pytest.fixture(scope="module")
def bad_files(student: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    return variants(student, tmp_path_factory.mktemp("bad-policies"))


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    capsys.readouterr()
    code = main(list(args))
    return code, capsys.readouterr().err


@pytest.fixture
def no_serving(monkeypatch: pytest.MonkeyPatch) -> None:
    """A file that passed the checks would start serving (and block): make that a failure instead."""

    def refuse(self: Any, *_: Any) -> None:
        raise AssertionError("fodmp serve accepted the file")

    monkeypatch.setattr(server.PolicyServer, "start", refuse)


VARIANTS = [
    "nan weight", "inf normalizer", "horizon.pred -3", "act beyond pred", "no kind", "no model", "no horizon",
    "no sampler", "no control_dt", "no method", "no env", "wrong dof", "control_dt text", "control_dt 0",
    "metadata a list", "sampler steps 0", "network width", "unknown decoder",
]  # fmt: skip


def test_the_variants_are_the_ones_tested(bad_files: dict[str, tuple[Path, str]]) -> None:
    assert sorted(bad_files) == sorted(VARIANTS)


@pytest.mark.parametrize("name", VARIANTS)
def test_a_bad_file_is_refused_by_every_reader_naming_the_key(
    name: str,
    bad_files: dict[str, tuple[Path, str]],
    capsys: pytest.CaptureFixture[str],
    no_serving: None,
    tmp_path: Path,
) -> None:
    path, mention = bad_files[name]
    with pytest.raises(UserError) as exc:
        read_policy_file(path)
    assert mention in str(exc.value) and str(path) in str(exc.value), str(exc.value)
    for command in (
        ["inspect", str(path)],
        ["export", "safetensors", str(path), "-o", str(tmp_path / "out.safetensors")],
        ["eval", str(path), "--episodes", "1", "--quiet"],
        ["serve", str(path), "--zenoh", "--listen", f"tcp/127.0.0.1:{free_port()}"],
    ):
        code, err = run_cli(capsys, *command)
        assert code == 2 and mention in err and "Traceback" not in err, (command[0], err)
    assert not (tmp_path / "out.safetensors").exists()


def test_the_metadata_digest_catches_an_edited_control_dt(
    student: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    meta, tensors = stored(student)
    good = write(tmp_path / "good.safetensors", meta, tensors)
    text = safe_open(str(good), "pt").metadata()
    edited = json.loads(text[METADATA_KEY])
    edited["control_dt"] *= 100  # tensors_sha256 still matches: only the metadata digest can tell
    bad = tmp_path / "edited.safetensors"
    atomic_save_safetensors(
        bad, tensors, metadata={METADATA_KEY: json.dumps(edited), METADATA_DIGEST_KEY: text[METADATA_DIGEST_KEY]}
    )
    with pytest.raises(UserError, match="metadata digest mismatch"):
        read_policy_metadata(bad)
    code, err = run_cli(capsys, "inspect", str(bad), "--trust-unverified")
    assert code == 2 and "metadata digest mismatch" in err  # trust covers a missing digest, never a wrong one


def test_a_file_without_digests_loads_only_when_trusted(
    student: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    meta, tensors = stored(student)
    unsigned = {k: v for k, v in meta.items() if k != "tensors_sha256"}
    path = tmp_path / "unsigned.safetensors"
    altered = with_weight(tensors, 0.5)
    atomic_save_safetensors(path, altered, metadata={METADATA_KEY: json.dumps(unsigned)})
    with pytest.raises(UserError, match="no tensor digest"):
        read_policy_file(path)
    trusted_meta, trusted = read_policy_file(path, trust_unverified=True)
    assert all(torch.equal(trusted[name], tensor) for name, tensor in altered.items())
    code, err = run_cli(capsys, "inspect", str(path))
    assert code == 2 and "--trust-unverified" in err
    assert run_cli(capsys, "inspect", str(path), "--trust-unverified")[0] == 0
    assert trusted_meta["kind"] == "student"


def test_files_written_by_this_project_carry_both_digests(student: Path) -> None:
    metadata = safe_open(str(student), "pt").metadata()
    meta = json.loads(metadata[METADATA_KEY])
    assert meta["format_version"] == 2 and len(meta["tensors_sha256"]) == 64
    assert metadata[METADATA_DIGEST_KEY] == hashlib.sha256(metadata[METADATA_KEY].encode()).hexdigest()
