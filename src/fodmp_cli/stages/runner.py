"""Running one stage of a pipeline: skipped where its stamp says its output is current for its key, resumed where
an interrupted run left it, started over where its inputs changed (``fodmp run``, ``fodmp distill``'s inputs)."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fodmp_cli.errors import UserError
from fodmp_cli.stages.stamps import _write_stamp, read_stamp


def log(message: str, quiet: bool) -> None:
    if not quiet:
        # "fodmp:", not the command's name: fodmp run and fodmp distill both run stages through here
        print(f"fodmp: {message}", file=sys.stderr, flush=True)


def run_stage(
    name: str,
    output: Path,
    key: str,
    quiet: bool,
    body: Callable[[bool], dict[str, Any]],
    adopt_unstamped: bool = False,
    required: Path | None = None,
) -> tuple[dict[str, Any], str]:
    """Run ``body(resume)`` unless ``output`` is complete for ``key``; returns (result, what happened).

    ``adopt_unstamped``: an existing output that ``fodmp run`` did not make is resumed rather than refused; only
    for stages whose resume itself verifies compatibility (collect refuses a store of another env or config).
    ``required``: a file the output holds that later stages read; where it went missing, a complete stage is
    resumed (which writes it again) instead of counting as up to date.
    """
    stamp = read_stamp(output)
    if stamp is None and output.exists() and adopt_unstamped:
        log(f"{name}: adopting existing {output} (resume checks it matches the recipe)", quiet)
        _write_stamp(output, key, complete=False)
        stamp = read_stamp(output)
    if stamp and stamp.get("complete") and required is not None and not required.exists():
        stamp = {**stamp, "complete": False}
    if stamp and stamp.get("key") == key and stamp.get("complete") and output.exists():
        log(f"{name}: up to date ({output})", quiet)
        return stamp.get("result") or {}, "skipped"
    resume = bool(stamp and stamp.get("key") == key and output.exists())
    if output.exists() and not resume:
        if stamp is None:
            # Not written by `fodmp run` (or its stamp was removed): never delete what we did not make.
            raise UserError(
                f"{output} exists but was not made by `fodmp run` for this recipe; move it away, or point the "
                f"recipe at another path"
            )
        log(f"{name}: inputs changed, replacing {output}", quiet)
        shutil.rmtree(output) if output.is_dir() else output.unlink()
    log(f"{name}: {'resuming' if resume else 'running'} -> {output}", quiet)
    _write_stamp(output, key, complete=False)
    result = body(resume)
    _write_stamp(output, key, complete=True, result=result)
    return result, "resumed" if resume else "ran"
