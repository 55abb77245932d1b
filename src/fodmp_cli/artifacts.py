"""Run directories and files: atomic writes, content hashes and the manifest every run writes beside its outputs."""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import platform
import struct
import subprocess
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal

from fodmp_cli import __version__
from fodmp_cli.errors import StageError, UserError

if TYPE_CHECKING:
    import torch

PACKAGES = ("torch", "numpy", "zarr", "gymnasium", "pymunk", "mujoco", "metaworld", "eclipse-zenoh", "safetensors")


def check_output_path(path: Path, flag: str, kind: Literal["file", "directory"]) -> None:
    """Refuse (exit 2, naming ``flag`` and the path), before any work, an output that can never be written: a file
    path that is a directory or a directory path that is a file, a path under a regular file, or a place where the
    filesystem refuses new files (no permission, read-only, virtual such as /proc). The check creates and removes
    one empty file in the nearest existing directory; a disk that fills up later fails at the write itself."""
    path = Path(path)
    if kind == "file" and path.is_dir():
        raise UserError(f"{flag} {path}: is a directory; give the file to write")
    if kind == "directory" and path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path}: is a file; give a directory")
    nearest = path.parent if kind == "file" else path
    while not nearest.exists() and nearest != nearest.parent:
        nearest = nearest.parent
    if not nearest.is_dir():
        raise UserError(f"{flag} {path}: {nearest} is a file, not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".fodmp-probe-", dir=nearest)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot create files in {nearest} ({exc.strerror or exc})") from None


@contextmanager
def writing(path: Path, what: str) -> Iterator[None]:
    """Turn an OSError while writing ``what`` under ``path`` (a full disk, a read-only mount) into a one-line
    StageError naming the file; the writes are atomic, so what was written before stays intact."""
    try:
        yield
    except OSError as exc:
        where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(path) else ""
        raise StageError(f"{path}: cannot write {what}: {exc.strerror or exc}{where}") from None


def try_lock(lock_file: Path) -> IO[str] | None:
    """An exclusive lock on ``lock_file`` (created if missing), held while the returned handle is open; None when
    another process holds it. The kernel drops the lock when its holder dies, SIGKILL included."""
    fh = open(lock_file, "a")  # noqa: SIM115 - held open for as long as the lock
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    return fh


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so a reader sees the old file or the new one, never a torn one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp's 0600 would make every report and policy file unreadable to anyone else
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
    # Imported here, so commands that only write JSON (report, dataset info) start without torch.
    from safetensors.torch import save

    # Serialized in memory, then written as any file: a full disk is an OSError naming the file (safetensors'
    # own writer reports it as a SafetensorError of its own).
    data = save({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, metadata=metadata)
    atomic_write_bytes(path, canonical_safetensors_header(data))


def canonical_safetensors_header(data: bytes) -> bytes:
    """``data`` (a safetensors file) with its header's ``__metadata__`` keys in sorted order. safetensors writes the
    metadata from a Rust HashMap, whose order changes from one save to the next, so two saves of the same tensors
    and metadata could differ byte for byte, and a stage keyed by a file's digest (distill by its starting point)
    would re-run. The header keeps its length (the padding absorbs any difference), so the data offsets hold."""
    (length,) = struct.unpack_from("<Q", data)
    header = json.loads(data[8 : 8 + length])
    meta = header.pop("__metadata__", None)
    ordered = ({"__metadata__": dict(sorted(meta.items()))} if meta else {}) | header
    text = json.dumps(ordered, separators=(",", ":"), ensure_ascii=False).encode()
    if len(text) > length:  # cannot happen for a header safetensors wrote; keep its bytes rather than break it
        return data
    return data[:8] + text.ljust(length, b" ") + data[8 + length :]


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
