"""Naming conventions of `fodmp eval` reports, light enough for scripts that only read report JSON."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

_STEPS_REPORT = re.compile(r"eval-steps(\d+)(?:-.*)?\.json")


def steps_report_name(steps: int) -> str:
    """Eval's default file name for a report made with ``--sampler-steps steps``."""
    return f"eval-steps{steps}.json"


def report_method(report: Mapping[str, Any], path: Path) -> str:
    """A report's method as tables name it: a policy evaluated at another step count than its own is
    ``method@N`` (e.g. ``mpd@1``, the teacher's one-step denoiser). ``N`` is recorded in the report, or, for
    reports from before it was recorded, read from eval's default file name for it (``eval-steps{N}.json``, or
    with a suffix such as ``eval-steps1-300.json``)."""
    if "sampler_steps_override" in report:
        override = report["sampler_steps_override"]
    else:
        match = _STEPS_REPORT.fullmatch(path.name)
        override = match.group(1) if match else None
    method = str(report.get("method", "?"))
    return method if override is None else f"{method}@{int(override)}"
