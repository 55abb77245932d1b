"""``fodmp export safetensors`` and ``fodmp inspect``: one self-contained, verifiable model file.

A training run's ``policy.safetensors`` already holds every tensor and the metadata needed to plan. The
export adds what a file travelling without its run directory should carry: where it came from (run,
source file hash, git revision, the fully resolved recipe and package versions from the run's
manifest), when it was exported, and the digest of its tensors (``tensors_sha256``), which every load
checks (:func:`fodmp_cli.runtime.policy_file.read_policy_file`), so changed weights are refused, not run.
Before writing, the export builds the policy and plans once, so a file that cannot plan is never written.
"""

from __future__ import annotations

import json
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fodmp_cli import __version__
from fodmp_cli.artifacts import check_output_path, file_sha256, writing
from fodmp_cli.errors import UserError
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.runtime.policy_file import (
    has_metadata_digest,
    read_policy_file,
    resolve_policy_path,
    save_policy,
    tensors_sha256,
)


def _manifest(run_dir: Path | None) -> dict[str, Any]:
    if run_dir is None or not (run_dir / "manifest.json").is_file():
        return {}
    try:
        return json.loads((run_dir / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def smoke_plan(path: Path, meta: dict[str, Any], tensors: dict[str, Any]) -> float:
    """Build the policy of ``path`` (read into ``meta`` and ``tensors``) and plan once from a neutral input; returns
    the plan's compute ms."""

    policy = Policy(meta, tensors)
    obs = np.zeros((policy.obs_steps, policy.obs_dim))
    state = np.zeros(policy.dof)
    try:
        plan = policy.plan(obs, state, state)
    except ValueError as exc:
        raise UserError(f"{path}: the policy loads but cannot plan ({exc})") from None
    if not (np.isfinite(plan.pos).all() and np.isfinite(plan.vel).all()):
        raise UserError(f"{path}: the policy plans NaN or Inf from a zero observation")
    return plan.compute_ms


def export_safetensors(target: Path, out: Path, trust_unverified: bool = False) -> dict[str, Any]:
    """Write the self-contained model file for a run directory (or re-export a policy file); ``trust_unverified``
    accepts a source without digests (the export then carries them)."""
    source = resolve_policy_path(Path(target)).resolve()
    out = Path(out)
    if out.exists() and out.is_dir():
        raise UserError(f"-o {out}: is a directory; give the file to write, e.g. {out / 'model.safetensors'}")
    if out.resolve() == source:
        raise UserError(f"-o {out}: is the source policy file itself; write the export elsewhere")
    check_output_path(out, "-o", "file")
    if not out.parent.is_dir():
        # Like cp: a typo in the directory is refused, not created silently.
        raise UserError(f"-o {out}: directory {out.parent} does not exist; create it first")
    # Refuses a source whose metadata or tensors are invalid or do not match their digests.
    meta, tensors = read_policy_file(source, trust_unverified)
    smoke_plan(source, meta, tensors)
    # A run directory (given, or holding the given policy file) contributes its manifest.
    run_dir = source.parent if (source.parent / "manifest.json").is_file() else None
    manifest = _manifest(run_dir)
    previous = meta.get("export")
    export_info: dict[str, Any] = {
        "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "exported_by": f"fodmp {__version__}",
        "source": {
            "path": str(source),
            "run_dir": str(run_dir.resolve()) if run_dir is not None else None,
            "file_sha256": file_sha256(source),
            "fodmp_version": meta.get("fodmp_version"),
            "git_revision": manifest.get("git_revision"),
        },
        "recipe": manifest.get("recipe"),
        "packages": manifest.get("packages"),
    }
    if previous is not None:
        export_info["previous_export"] = previous  # re-exporting a model keeps its provenance chain
    out_meta = {k: v for k, v in meta.items() if k not in ("format_version", "fodmp_version", "tensors_sha256")}
    out_meta["export"] = export_info
    with writing(out, "the model file"):
        save_policy(out, tensors, out_meta)
    # Read the written file back through the same checks every consumer applies.
    written, _ = read_policy_file(out)
    return {
        "stage": "export",
        "format": "safetensors",
        "source": str(source),
        "out": str(out),
        "bytes": out.stat().st_size,
        "tensors": len(tensors),
        "parameters": int(sum(t.numel() for t in tensors.values())),
        "tensors_sha256": written["tensors_sha256"],
        "file_sha256": file_sha256(out),
        "method": meta["method"],
        "kind": meta["kind"],
    }


def inspect_model(path: Path, trust_unverified: bool = False) -> dict[str, Any]:
    """Metadata and a tensor summary of a policy/model file, after the same checks a load applies."""
    path = resolve_policy_path(Path(path))
    meta, tensors = read_policy_file(path, trust_unverified)
    groups: dict[str, int] = {}
    for name in tensors:
        prefix = name.split(".", 1)[0]
        groups[prefix] = groups.get(prefix, 0) + 1
    stored = meta.get("tensors_sha256")
    return {
        "file": str(path),
        "bytes": path.stat().st_size,
        "file_sha256": file_sha256(path),
        "tensors": {
            "count": len(tensors),
            "parameters": int(sum(t.numel() for t in tensors.values())),
            "by_prefix": groups,
            "dtypes": sorted({str(t.dtype).removeprefix("torch.") for t in tensors.values()}),
        },
        "tensors_sha256": stored if stored is not None else tensors_sha256(tensors),
        "digest_verified": stored is not None,
        "metadata_digest_verified": has_metadata_digest(path),
        "metadata": meta,
    }


def inspect_text(report: dict[str, Any]) -> str:
    """A readable summary followed by the full metadata as YAML."""

    meta = report["metadata"]
    horizon = meta.get("horizon", {})
    model = meta.get("model", {})
    source = (meta.get("export") or {}).get("source") or {}
    digest = report["tensors_sha256"]
    lines = [
        f"{report['file']}: {meta.get('method')} {meta.get('kind')} for {meta.get('env', {}).get('name')} "
        f"({meta.get('env', {}).get('config', {}).get('task') or meta.get('recipe_name', '')})",
        f"  format {meta.get('format_version')}, fodmp {meta.get('fodmp_version')}, {report['bytes']} bytes, "
        f"{report['tensors']['count']} tensors / {report['tensors']['parameters']} values",
        f"  tensors sha256 {digest[:16]}... "
        + ("(verified)" if report["digest_verified"] else "(no stored digest: trusted as asked)")
        + (", metadata verified" if report["metadata_digest_verified"] else ", metadata not covered by a digest"),
        f"  horizon obs {horizon.get('obs')} / pred {horizon.get('pred')} / act {horizon.get('act')}, "
        f"dof {model.get('dof')}, obs dim {model.get('obs_dim')}, control dt {meta.get('control_dt')} s, "
        f"sampler steps {meta.get('sampler', {}).get('steps')}",
    ]
    if source:
        lines.append(f"  exported {meta['export'].get('exported_at')} from {source.get('path')}")
    lines.append("metadata:")
    lines.append(textwrap.indent(yaml.safe_dump(meta, sort_keys=True).rstrip(), "  "))
    return "\n".join(lines)
