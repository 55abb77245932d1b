"""Run directories and files: atomic writes, hashes, manifests, and the self-describing policy file.

A policy file is one safetensors file: every tensor needed to plan (network weights, normalizer
statistics) plus, under the metadata key ``fodmp``, JSON with everything else (method, decoder and network
configs, horizons, control period, env, sampler settings). Nothing in it is pickled.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import tempfile
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from fodmp_cli import __version__
from fodmp_cli.errors import UserError

POLICY_FORMAT_VERSION = 1
METADATA_KEY = "fodmp"
PACKAGES = ("torch", "numpy", "zarr", "gymnasium", "pymunk", "mujoco", "metaworld", "eclipse-zenoh", "safetensors")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so a reader sees the old file or the new one, never a torn one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, data: Any) -> None:
    atomic_write_bytes(path, (json.dumps(data, indent=2, sort_keys=False) + "\n").encode())


def atomic_save_safetensors(
    path: Path, tensors: Mapping[str, torch.Tensor], metadata: dict[str, str] | None = None
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, tmp, metadata=metadata)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def tree_sha256(root: Path) -> str:
    """Hash of every file under ``root`` (names and contents), e.g. a zarr store directory."""
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(file_sha256(path).encode())
    return digest.hexdigest()


def git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def package_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {"fodmp": __version__, "python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    return versions


def manifest(resolved_recipe: Mapping[str, Any], **extra: Any) -> dict[str, Any]:
    """What every run writes beside its outputs: the resolved recipe, code and package versions."""
    return {
        "recipe": dict(resolved_recipe),
        "git_revision": git_revision(),
        "packages": package_versions(),
        **extra,
    }


#: safetensors' names for the dtypes a policy file may hold (the tensor digest hashes these names)
SAFETENSORS_DTYPES = {
    torch.float64: "F64",
    torch.float32: "F32",
    torch.float16: "F16",
    torch.bfloat16: "BF16",
    torch.int64: "I64",
    torch.int32: "I32",
    torch.int16: "I16",
    torch.int8: "I8",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}


def tensors_sha256(tensors: Mapping[str, torch.Tensor]) -> str:
    """sha256 over the tensors in name order: per tensor the line ``{name}\\n{DTYPE}\\n{d0},{d1},...\\n``
    then its raw little-endian bytes in C order (docs/wire-format.md spells it out for other languages)."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        tensor = tensors[name].detach().cpu().contiguous()
        dtype = SAFETENSORS_DTYPES.get(tensor.dtype, str(tensor.dtype))
        digest.update(f"{name}\n{dtype}\n{','.join(str(d) for d in tensor.shape)}\n".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy())
    return digest.hexdigest()


def save_policy(path: Path, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> None:
    # The tensor digest lets every later load detect changed weights (see load_policy_tensors).
    full = {
        "format_version": POLICY_FORMAT_VERSION,
        "fodmp_version": __version__,
        **meta,
        "tensors_sha256": tensors_sha256(tensors),
    }
    atomic_save_safetensors(path, tensors, metadata={METADATA_KEY: json.dumps(full, sort_keys=True)})


def read_policy_metadata(path: Path) -> dict[str, Any]:
    """The JSON metadata of a policy file; UserError for anything that is not a readable fodmp policy."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: model file not found")
    try:
        with safe_open(str(path), framework="pt") as fh:
            raw = (fh.metadata() or {}).get(METADATA_KEY)
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"{path}: not a readable safetensors file ({exc})") from None
    if raw is None:
        raise UserError(f"{path}: safetensors file has no fodmp metadata; was it written by fodmp export?")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: fodmp metadata is not valid JSON ({exc})") from None
    found = meta.get("format_version")
    if found != POLICY_FORMAT_VERSION:
        raise UserError(f"{path}: policy format version {found!r} is not supported (expected {POLICY_FORMAT_VERSION})")
    return meta


def load_policy_tensors(path: Path) -> dict[str, torch.Tensor]:
    """All tensors of a policy file, checked against the metadata's ``tensors_sha256`` when it has one
    (files written before the digest existed load unchecked)."""
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read tensors ({exc})") from None
    expected = read_policy_metadata(path).get("tensors_sha256")
    if expected is not None:
        found = tensors_sha256(tensors)
        if found != expected:
            raise UserError(
                f"{path}: tensor digest mismatch (metadata says sha256 {expected[:16]}..., the tensors hash to "
                f"{found[:16]}...): the weights were changed or corrupted after the file was written"
            )
    return tensors
