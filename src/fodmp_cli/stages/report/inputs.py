"""What ``fodmp report`` reads: eval reports and training logs, found in the paths given, with the run behind each.

A path is an eval report (a JSON file ``fodmp eval`` wrote) or a directory. A directory contributes every
``eval*.json`` and ``metrics.jsonl`` in it and in the directories below it (data stores ``*.zarr``, ``checkpoints``
and hidden directories aside), so a run directory, a recipe's directory (``runs/metaworld-push``: teacher, student,
dp, ...) and the whole ``runs/`` all work. A run is described by the ``manifest.json`` beside its files: the recipe
(its name, training seed and decoder) and the stage.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fodmp_cli.errors import UserError

#: fields every eval report has (since the first report format); a JSON without them is something else
EVAL_REPORT_KEYS = ("method", "env", "env_config", "episodes", "success_rate", "latency_ms")
#: recipe fields left out of the training-configuration fingerprint: those that differ between training seeds of one
#: configuration (name, seed, the files each run writes and reads) and those that do not shape training
_NOT_CONFIGURATION = frozenset(
    {"name", "seed", "eval", "serve", "path", "run_dir", "init_from", "endpoint_observations", "workers"}
)


@dataclass(frozen=True)
class RunInfo:
    """A run directory's ``manifest.json``, as far as the report needs it."""

    directory: Path
    recipe_name: str | None
    seed: int | None
    stage: str | None
    method: str | None
    decoder: str | None
    #: a digest of the recipe without what differs between training seeds: runs with equal fingerprints are
    #: training seeds of one configuration
    configuration: str | None


@dataclass(frozen=True)
class EvalReport:
    path: Path
    data: dict[str, Any]
    run: RunInfo | None


@dataclass(frozen=True)
class TrainingLog:
    path: Path
    rows: list[dict[str, Any]]
    run: RunInfo | None


@dataclass
class Inputs:
    reports: list[EvalReport] = field(default_factory=list)
    logs: list[TrainingLog] = field(default_factory=list)
    #: files found in a directory and left out, with the reason
    skipped: list[str] = field(default_factory=list)


def configuration_fingerprint(recipe: Mapping[str, Any]) -> str:
    def strip(value: Any) -> Any:
        if isinstance(value, Mapping):
            return {k: strip(v) for k, v in value.items() if k not in _NOT_CONFIGURATION}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return hashlib.sha256(json.dumps(strip(recipe), sort_keys=True).encode()).hexdigest()[:12]


def read_run(directory: Path) -> RunInfo | None:
    """The run whose ``manifest.json`` is in ``directory``; None without a readable one."""
    try:
        manifest = json.loads((directory / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(manifest, dict):
        return None
    recipe = manifest.get("recipe") if isinstance(manifest.get("recipe"), dict) else {}
    summary = manifest.get("summary") if isinstance(manifest.get("summary"), dict) else {}
    seed = recipe.get("seed")
    decoder = recipe.get("decoder") if isinstance(recipe.get("decoder"), dict) else {}
    return RunInfo(
        directory=directory,
        recipe_name=recipe.get("name"),
        seed=seed if isinstance(seed, int) else None,
        stage=manifest.get("stage"),
        method=summary.get("method"),
        decoder=decoder.get("name"),
        configuration=configuration_fingerprint(recipe) if recipe else None,
    )


def _run_of_report(path: Path, data: Mapping[str, Any]) -> RunInfo | None:
    """The run an eval report evaluated: the directory it was written to (eval's default), else its model's."""
    run = read_run(path.parent)
    if run is None and isinstance(data.get("model"), str):
        run = read_run(Path(data["model"]).parent)
    return run


def load_eval_report(path: Path) -> EvalReport:
    """UserError naming ``path`` unless it is an eval report."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise UserError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not JSON ({exc}); fodmp report reads eval reports and run directories") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: not a fodmp eval report (a JSON {type(data).__name__}, not an object)")
    missing = [key for key in EVAL_REPORT_KEYS if key not in data]
    if missing:
        raise UserError(f"{path}: not a fodmp eval report (no {', '.join(missing)}); fodmp eval writes those")
    if not isinstance(data["latency_ms"], dict) or not isinstance(data["env_config"], dict):
        raise UserError(f"{path}: not a fodmp eval report (latency_ms and env_config must be objects)")
    return EvalReport(path, data, _run_of_report(path, data))


def load_training_log(path: Path) -> TrainingLog:
    """The rows of a ``metrics.jsonl``; a torn last line (a run killed mid-write) is left out."""
    rows = []
    try:
        text = path.read_text()
    except OSError as exc:
        raise UserError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict) and isinstance(row.get("step"), int):
            rows.append(row)
    return TrainingLog(path, rows, read_run(path.parent))


def _found_in(directory: Path) -> Iterable[Path]:
    for root, dirs, files in os.walk(directory):
        dirs[:] = sorted(d for d in dirs if not (d.startswith(".") or d.endswith(".zarr") or d == "checkpoints"))
        for name in sorted(files):
            if name == "metrics.jsonl" or (name.startswith("eval") and name.endswith(".json")):
                yield Path(root) / name


def collect_inputs(paths: Iterable[Path]) -> Inputs:
    """Every eval report and training log the paths name or hold; UserError for a path that does not exist, a file
    given by name that is not an eval report, or nothing found at all."""
    inputs = Inputs()
    seen: set[Path] = set()
    given = list(paths)
    for path in given:
        if not path.exists():
            raise UserError(f"{path}: no such file or directory")
        if path.is_file():
            if path.resolve() not in seen:
                seen.add(path.resolve())
                if path.name == "metrics.jsonl":
                    inputs.logs.append(load_training_log(path))
                else:
                    inputs.reports.append(load_eval_report(path))
            continue
        for found in _found_in(path):
            if found.resolve() in seen:
                continue
            seen.add(found.resolve())
            if found.name == "metrics.jsonl":
                inputs.logs.append(load_training_log(found))
                continue
            try:
                inputs.reports.append(load_eval_report(found))
            except UserError as exc:  # a stray JSON beside the runs: say so, report the rest
                inputs.skipped.append(str(exc))
    if not inputs.reports and not inputs.logs:
        named = ", ".join(str(p) for p in given)
        raise UserError(
            f"{named}: no eval report (eval*.json) or training log (metrics.jsonl) found; give eval reports, run "
            "directories or a directory holding runs"
        )
    return inputs
