"""The policy file: one safetensors file with every tensor needed to plan (network weights, normalizer
statistics) and, under the metadata key ``fodmp``, JSON with everything else (method, decoder and network configs,
horizons, control period, env, sampler settings). Nothing in it is pickled.

Training stages write it (:func:`save_policy`); eval, export, serving and distillation read it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from fodmp_cli import __version__
from fodmp_cli.artifacts import atomic_save_safetensors
from fodmp_cli.errors import UserError

POLICY_FORMAT_VERSION = 1
METADATA_KEY = "fodmp"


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


def resolve_policy_path(target: Path) -> Path:
    """A run directory (its ``policy.safetensors``) or a policy/model file itself."""
    if target.is_dir():
        path = target / "policy.safetensors"
        if not path.exists():
            raise UserError(f"{target}: run directory has no policy.safetensors (did its training finish?)")
        return path
    if not target.exists():
        raise UserError(f"{target}: no such run directory or model file")
    return target
