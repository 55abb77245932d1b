"""Naming conventions of `fodmp eval` reports, light enough for scripts that only read report JSON."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

_STEPS_REPORT = re.compile(r"eval-steps(\d+)(?:-.*)?\.json")


def override_report_name(
    sampler_steps: int | None, act_steps: int | None, latency_tag: str = "", rtc: bool = False
) -> str:
    """Eval's default file name for a report: ``eval.json`` for the policy as trained, in lockstep, else one that
    names each override (``eval-steps3.json``, ``eval-act4.json``, ``eval-steps3-act4.json``, ``eval-lat120ms.json``,
    ``eval-lat169ms-rtc.json``), so no override's report ever replaces the stage's own."""
    parts = [f"steps{sampler_steps}"] if sampler_steps is not None else []
    parts += [f"act{act_steps}"] if act_steps is not None else []
    parts += [latency_tag] if latency_tag else []
    parts += ["rtc"] if rtc else []
    return f"eval-{'-'.join(parts)}.json" if parts else "eval.json"


def report_method(report: Mapping[str, Any], path: Path) -> str:
    """A report's method as tables name it: a policy evaluated at another step count than its own is
    ``method@N`` (e.g. ``mpd@1``, the teacher's one-step denoiser), and one that executed another number of
    steps of each plan than its policy file records (the recipe's ``horizon.act`` when it was trained) is suffixed
    ``/act{A}`` (``fodmp/act4``, ``mpd@3/act4``). ``N`` is recorded in the report, or, for reports from before
    it was recorded, read from eval's default file name for it (``eval-steps{N}.json``, or with a suffix such as
    ``eval-steps1-300.json``)."""
    if "sampler_steps_override" in report:
        override = report["sampler_steps_override"]
    else:
        match = _STEPS_REPORT.fullmatch(path.name)
        override = match.group(1) if match else None
    method = str(report.get("method", "?"))
    label = method if override is None else f"{method}@{int(override)}"
    act = report.get("act_steps_override")
    return label if act is None else f"{label}/act{int(act)}"
