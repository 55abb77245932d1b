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
from pydantic import BaseModel, ValidationError
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from fodmp_cli import __version__, registry
from fodmp_cli.artifacts import atomic_save_safetensors
from fodmp_cli.errors import UserError
from fodmp_cli.models.sizing import network_parameters, policy_networks, policy_tensor_shapes
from fodmp_cli.recipe import format_validation_error
from fodmp_cli.runtime.policy_metadata import SAMPLERS, PolicyMetadata

#: format 2 adds the metadata digest (METADATA_DIGEST_KEY); format 1 files carry the tensor digest only
POLICY_FORMAT_VERSION = 2
READABLE_FORMAT_VERSIONS = (1, 2)
METADATA_KEY = "fodmp"
#: safetensors metadata key beside METADATA_KEY: sha256 of its exact UTF-8 text, which holds ``tensors_sha256``, so
#: one digest covers the metadata and (through the tensor digest) the tensors
METADATA_DIGEST_KEY = "fodmp_sha256"
TRUST_HINT = (
    "if you know where it came from, `fodmp export safetensors FILE -o NEW --trust-unverified` writes a copy that "
    "carries its digests"
)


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


def metadata_sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def save_policy(path: Path, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> None:
    # The digests let every later load detect changed weights or metadata (see read_policy_file).
    full = {
        "format_version": POLICY_FORMAT_VERSION,
        "fodmp_version": __version__,
        **meta,
        "tensors_sha256": tensors_sha256(tensors),
    }
    text = json.dumps(full, sort_keys=True)
    atomic_save_safetensors(path, tensors, metadata={METADATA_KEY: text, METADATA_DIGEST_KEY: metadata_sha256(text)})


def _stored_metadata(path: Path) -> tuple[str, str | None]:
    """The metadata's JSON text and its stored digest."""
    if not path.is_file():
        raise UserError(f"{path}: model file not found")
    try:
        with safe_open(str(path), framework="pt") as fh:
            stored = fh.metadata() or {}
    except (SafetensorError, OSError, ValueError) as exc:
        if path.suffix.lower() in (".yaml", ".yml"):
            raise UserError(
                f"{path}: is a recipe; this command takes a run directory or a policy file (e.g. runs/NAME/student "
                "or its policy.safetensors); `fodmp run RECIPE` trains and evaluates a recipe"
            ) from None
        raise UserError(f"{path}: not a readable safetensors file ({exc})") from None
    if METADATA_KEY not in stored:
        policy = path.parent / "policy.safetensors"
        if path.name in ("model.safetensors", "model_raw.safetensors") and policy.is_file():
            # A run directory's training weights: the policy beside them is what eval, serve and export read.
            raise UserError(
                f"{path}: holds a run's network weights only ({path.name}; model.safetensors is the EMA copy, "
                f"model_raw.safetensors the trained weights); the policy file with its metadata is {policy} "
                f"(or give the run directory {path.parent})"
            )
        raise UserError(f"{path}: safetensors file has no fodmp metadata; was it written by fodmp export?")
    return stored[METADATA_KEY], stored.get(METADATA_DIGEST_KEY)


def _validated(path: Path, meta: dict[str, Any]) -> None:
    """UserError naming every key of ``meta`` that is missing, mistyped, out of range or inconsistent."""

    def check(model: type[BaseModel], data: Any, prefix: list[str]) -> None:
        try:
            model.model_validate(data)
        except ValidationError as exc:
            problems = format_validation_error(exc, model, prefix)
            raise UserError("\n".join(f"{path}: metadata {p}" for p in problems)) from None

    check(PolicyMetadata, meta, [])
    check(SAMPLERS[meta["kind"]], meta["sampler"], ["sampler"])  # its keys depend on the kind, now known valid


def read_policy_metadata(path: Path, trust_unverified: bool = False) -> dict[str, Any]:
    """The JSON metadata of a policy file, checked: its digest (a file without one only with ``trust_unverified``)
    and every key readers use (:class:`~fodmp_cli.runtime.policy_metadata.PolicyMetadata`). UserError, naming the
    file and key, for anything else."""

    path = Path(path)
    text, stored_digest = _stored_metadata(path)
    try:
        meta = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise UserError(f"{path}: fodmp metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise UserError(f"{path}: fodmp metadata must be a JSON object, found {type(meta).__name__}")
    found = meta.get("format_version")
    if found not in READABLE_FORMAT_VERSIONS or isinstance(found, bool):
        raise UserError(
            f"{path}: policy format version {found!r} is not supported (this fodmp reads "
            f"{', '.join(map(str, READABLE_FORMAT_VERSIONS))})"
        )
    if stored_digest is not None and stored_digest != metadata_sha256(text):
        raise UserError(
            f"{path}: metadata digest mismatch ({METADATA_DIGEST_KEY} does not hash the stored metadata): the "
            "metadata was changed or corrupted after the file was written"
        )
    missing = [] if meta.get("tensors_sha256") is not None else ["tensor digest (tensors_sha256)"]
    if stored_digest is None and found >= 2:  # format 1 predates the metadata digest
        missing.append(f"metadata digest ({METADATA_DIGEST_KEY})")
    if missing and not trust_unverified:
        raise UserError(f"{path}: has no {' and no '.join(missing)}, so changes cannot be detected; {TRUST_HINT}")
    _validated(path, meta)
    return meta


def check_policy_tensors(path: Path, meta: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> None:
    """UserError unless ``tensors`` are what ``meta`` describes: the model's tensors by name and shape, the
    normalizer's statistics (finite, positive scales, one per column), and no NaN or Inf anywhere."""
    for name, tensor in tensors.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise UserError(f"{path}: tensor {name} holds NaN or Inf")
    model = meta["model"]
    columns = {"obs": int(model["obs_dim"]), "traj": int(model["dof"])}
    for key, width in columns.items():
        for part in ("offset", "scale"):
            name = f"normalizer.{key}.{part}"
            if name not in tensors:
                raise UserError(f"{path}: tensor {name} is missing")
            if tuple(tensors[name].shape) != (width,):
                field = "model.obs_dim" if key == "obs" else "model.dof"
                raise UserError(
                    f"{path}: tensor {name} is {list(tensors[name].shape)}, the metadata's {field} {width} needs "
                    f"[{width}]"
                )
        if bool((tensors[f"normalizer.{key}.scale"] <= 0).any()):
            raise UserError(f"{path}: tensor normalizer.{key}.scale must be positive")
    found = {name: tuple(t.shape) for name, t in tensors.items() if name.startswith("model.")}
    described = (
        f"model.dof {model['dof']}, obs_dim {model['obs_dim']}, obs_steps {model['obs_steps']}, grid.steps "
        f"{model['grid']['steps']}, network {model['network']}"
    )
    try:
        # Counted first (cheaply, whatever the depth): the exact build below is then bounded by the file's size.
        held = sum(t.numel() for name, t in tensors.items() if name.startswith(("model.net.", "model.teacher_net.")))
        needed = sum(network_parameters(model, network) for network in policy_networks(model, meta["kind"]).values())
        if held != needed:
            raise UserError(
                f"{path}: the file holds {held} network parameters, the metadata ({described}) needs {needed}"
            )
        expected = policy_tensor_shapes(model, meta["kind"])
    except (registry.PluginError, ValidationError, ValueError, KeyError) as exc:
        raise UserError(f"{path}: metadata model.decoder / model.network cannot be built: {exc}") from None
    normalizer = {f"normalizer.{key}.{part}" for key in columns for part in ("offset", "scale")}
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(tensors) - set(expected) - normalizer)
    if missing or unexpected:
        raise UserError(
            f"{path}: the tensors do not match the metadata's model: missing {missing[:4]}, unexpected {unexpected[:4]}"
        )
    for name, shape in expected.items():
        if shape is not None and found[name] != shape:
            raise UserError(
                f"{path}: tensor {name} is {list(found[name])}, the metadata ({described}) needs {list(shape)}"
            )


def has_metadata_digest(path: Path) -> bool:
    """Whether the file's metadata is covered by a stored digest (format 2; checked by every read)."""
    return _stored_metadata(Path(path))[1] is not None


def read_policy_file(path: Path, trust_unverified: bool = False) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Metadata and tensors of a policy file, every check of :func:`read_policy_metadata` and
    :func:`check_policy_tensors` passed, and the tensors matching their digest. The one reading path of every
    consumer (eval, serve, export, inspect, distillation)."""
    meta = read_policy_metadata(path, trust_unverified)
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read tensors ({exc})") from None
    expected = meta.get("tensors_sha256")
    if expected is not None:
        found = tensors_sha256(tensors)
        if found != expected:
            raise UserError(
                f"{path}: tensor digest mismatch (metadata says sha256 {expected[:16]}..., the tensors hash to "
                f"{found[:16]}...): the weights were changed or corrupted after the file was written"
            )
    check_policy_tensors(path, meta, tensors)
    return meta, tensors


def load_policy_tensors(path: Path, trust_unverified: bool = False) -> dict[str, torch.Tensor]:
    """The tensors of a policy file, after every check of :func:`read_policy_file`."""
    return read_policy_file(path, trust_unverified)[1]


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
