"""Training checkpoints on disk: tensors in safetensors, everything else in JSON, committed by a pointer.

Layout under ``<run_dir>/checkpoints``::

    step_00000500.safetensors   every tensor (model, EMAs, optimizer state, RNG states as uint8)
    step_00000500.json          everything else, plus the sha256 of the tensor file
    latest.json                 {"step": 500, "meta": "step_00000500.json"}: the commit point

Each file is written to a temporary name and ``os.replace``d into place, the tensor file first, its JSON
second and the pointer last, so a process killed at any moment leaves either the previous checkpoint or
the new one committed. Reading verifies the tensor file against the hash in its JSON; a pointer that is
torn or names a broken checkpoint falls back to the newest checkpoint that verifies. Nothing is pickled.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors_bytes
from safetensors.torch import save as save_safetensors_bytes

from fodmp_cli.artifacts import atomic_write_bytes, atomic_write_json

FORMAT_VERSION = 1
POINTER = "latest.json"
_STEP_FILE = re.compile(r"^step_(\d{8,})\.(json|safetensors)$")


class CheckpointError(Exception):
    """A checkpoint on disk is incomplete or corrupt (a torn write); the caller falls back to another."""


@dataclass(frozen=True)
class Checkpoint:
    step: int
    tensors: dict[str, torch.Tensor]
    meta: dict[str, Any]
    path: Path  # the JSON file, for messages


def _stem(step: int) -> str:
    return f"step_{step:08d}"


def cpu_tensors(tensors: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Detached, contiguous CPU tensors that safetensors accepts; storage shared between entries is cloned
    (safetensors refuses aliased tensors, e.g. tied weights)."""
    out: dict[str, torch.Tensor] = {}
    seen: set[int] = set()
    for name, tensor in tensors.items():
        t = tensor.detach().cpu().contiguous()
        ptr = t.untyped_storage().data_ptr()
        if t.numel() and ptr in seen:
            t = t.clone()
        elif t.numel():
            seen.add(ptr)
        out[name] = t
    return out


class CheckpointStore:
    """The checkpoints of one run directory."""

    def __init__(self, directory: Path, keep: int = 2) -> None:
        if keep < 1:
            raise ValueError(f"keep must be at least 1, got {keep}")
        self.directory = Path(directory)
        self.keep = keep

    # -- inspection ---------------------------------------------------------------------------------------
    def _step_files(self) -> Iterator[tuple[int, Path]]:
        if not self.directory.is_dir():
            return
        for path in self.directory.iterdir():
            match = _STEP_FILE.match(path.name)
            if match:
                yield int(match.group(1)), path

    def has_any(self) -> bool:
        """Whether anything checkpoint-like is here (a pointer or a step file, complete or not)."""
        return (self.directory / POINTER).exists() or any(True for _ in self._step_files())

    def meta_path(self, step: int) -> Path:
        return self.directory / f"{_stem(step)}.json"

    def steps_with_meta(self) -> list[int]:
        return sorted({step for step, path in self._step_files() if path.suffix == ".json"})

    # -- writing ------------------------------------------------------------------------------------------
    def save(self, step: int, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any]) -> Path:
        """Write and commit the checkpoint of ``step``, then drop all but the newest ``keep``."""
        stem = _stem(step)
        blob = save_safetensors_bytes(cpu_tensors(tensors), metadata={"format_version": str(FORMAT_VERSION)})
        atomic_write_bytes(self.directory / f"{stem}.safetensors", blob)
        full_meta = {
            **meta,
            "format_version": FORMAT_VERSION,
            "step": step,
            "tensors_file": f"{stem}.safetensors",
            "tensors_sha256": hashlib.sha256(blob).hexdigest(),
            "tensors_bytes": len(blob),
        }
        meta_path = self.meta_path(step)
        # Compact: the RNG states are long integer lists that an indented dump would spread over
        # thousands of lines.
        atomic_write_bytes(meta_path, json.dumps(full_meta, separators=(",", ":")).encode())
        atomic_write_json(
            self.directory / POINTER, {"format_version": FORMAT_VERSION, "step": step, "meta": meta_path.name}
        )
        self.prune(step)
        return meta_path

    def prune(self, newest: int) -> None:
        """Keep the ``keep`` newest checkpoints up to ``newest``; remove older ones and stray temp files."""
        kept = set([s for s in self.steps_with_meta() if s <= newest][-self.keep :])
        for step, path in list(self._step_files()):
            if step not in kept:
                path.unlink(missing_ok=True)
        self.remove_temp_files()

    def remove_after(self, step: int) -> None:
        """Drop checkpoint files beyond ``step`` (written after the commit point a resume goes back to)."""
        for s, path in list(self._step_files()):
            if s > step:
                path.unlink(missing_ok=True)
        self.remove_temp_files()

    def remove_temp_files(self) -> None:
        if self.directory.is_dir():
            for path in self.directory.glob(".*.tmp"):
                path.unlink(missing_ok=True)

    # -- reading ------------------------------------------------------------------------------------------
    def load(self, step: int) -> Checkpoint:
        """The checkpoint of ``step``, verified; CheckpointError when it is missing, torn or corrupt."""
        meta_path = self.meta_path(step)
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CheckpointError(f"{meta_path}: unreadable ({exc})") from None
        if not isinstance(meta, dict) or meta.get("step") != step:
            raise CheckpointError(f"{meta_path}: not a checkpoint description of step {step}")
        found = meta.get("format_version")
        if found != FORMAT_VERSION:
            # Not a torn write: a file from another fodmp version; falling back would silently go back in time.
            raise ValueError(
                f"{meta_path}: checkpoint format version {found!r} is not supported "
                f"(this fodmp reads version {FORMAT_VERSION})"
            )
        tensor_path = self.directory / str(meta.get("tensors_file", ""))
        try:
            blob = tensor_path.read_bytes()
        except OSError as exc:
            raise CheckpointError(f"{tensor_path}: unreadable ({exc})") from None
        if hashlib.sha256(blob).hexdigest() != meta.get("tensors_sha256"):
            raise CheckpointError(f"{tensor_path}: contents do not match the hash in {meta_path.name}")
        try:
            tensors = load_safetensors_bytes(blob)
        except (SafetensorError, ValueError) as exc:
            raise CheckpointError(f"{tensor_path}: not a readable safetensors file ({exc})") from None
        return Checkpoint(step=step, tensors=tensors, meta=meta, path=meta_path)

    def pointer_step(self) -> int | None:
        try:
            pointer = json.loads((self.directory / POINTER).read_text())
            step = pointer["step"]
        except (OSError, json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
            return None
        return step if isinstance(step, int) and step >= 0 else None

    def latest(self) -> tuple[Checkpoint | None, list[str]]:
        """The committed checkpoint, or the newest one that verifies when the commit point is broken.

        Returns the checkpoint (None when there is none) and notes on what was skipped and why.
        """
        notes: list[str] = []
        step = self.pointer_step()
        if step is not None:
            try:
                return self.load(step), notes
            except CheckpointError as exc:
                notes.append(f"checkpoint pointer names step {step}, which is broken: {exc}")
        elif (self.directory / POINTER).exists():
            notes.append(f"{self.directory / POINTER} is torn or invalid")
        for candidate in reversed(self.steps_with_meta()):
            if candidate == step:
                continue
            try:
                return self.load(candidate), notes
            except CheckpointError as exc:
                notes.append(f"skipped step {candidate}: {exc}")
        return None, notes


def read_weights(path: Path) -> dict[str, torch.Tensor]:
    """Tensors of a safetensors weight file; ValueError naming the file when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: weight file not found")
    try:
        return load_safetensors_bytes(path.read_bytes())
    except (SafetensorError, ValueError) as exc:
        raise ValueError(f"{path}: not a readable safetensors file ({exc})") from None
