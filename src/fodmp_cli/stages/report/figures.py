"""The report's figures as PNG bytes: success against plan latency, training curves, motion profiles.

matplotlib is imported here, in the one module that only ``fodmp report`` loads (its command imports the report
stage when it runs), so no other command pays for it. Figures are drawn on the Agg canvas directly (no pyplot):
no display, no global figure state.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator

from fodmp_cli.stages.report.inputs import TrainingLog
from fodmp_cli.stages.report.tables import Policy

DPI = 110
_MARKERS = "osD^vP*Xh<>"


def _png(figure: Figure) -> bytes:
    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI, bbox_inches="tight")
    return buffer.getvalue()


def success_against_latency(policies: Sequence[Policy]) -> bytes:
    """One point per policy: its success (mean over training seeds, the bar their std) against its plan p50,
    colour by method, marker by task group."""
    figure = Figure(figsize=(7.5, 4.8))
    axes = figure.add_subplot()
    methods = list(dict.fromkeys(p.label for p in policies))
    groups = list(dict.fromkeys(p.group for p in policies))
    colours = {m: f"C{i % 10}" for i, m in enumerate(methods)}
    for policy in policies:
        axes.errorbar(
            policy.latency_p50,
            100 * policy.success_mean,
            yerr=None if policy.success_std is None else 100 * policy.success_std,
            fmt=_MARKERS[groups.index(policy.group) % len(_MARKERS)],
            color=colours[policy.label],
            markersize=7,
            capsize=3,
            alpha=0.85,
        )
        axes.annotate(
            policy.task,
            (policy.latency_p50, 100 * policy.success_mean),
            fontsize=7,
            alpha=0.7,
            xytext=(4, 3),
            textcoords="offset points",
        )
    for method in methods:
        axes.plot([], [], "o", color=colours[method], label=method)
    if len(groups) > 1:
        for group in groups:
            axes.plot([], [], _MARKERS[groups.index(group) % len(_MARKERS)], color="grey", label=group)
    if all(p.latency_p50 > 0 for p in policies):
        axes.set_xscale("log")
        axes.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        plain = FuncFormatter(lambda value, _: f"{value:g}")
        axes.xaxis.set_major_formatter(plain)
        axes.xaxis.set_minor_formatter(plain)
    axes.set_xlabel("plan latency p50 (ms, batch 1)")
    axes.set_ylabel("success (%)")
    axes.set_ylim(-3, 103)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=8, loc="best", ncols=2)
    axes.set_title("success against plan latency, one point per policy")
    return _png(figure)


def _series(rows: Sequence[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    points = [(r["step"], float(r[key])) for r in rows if isinstance(r.get(key), int | float) and math.isfinite(r[key])]
    if not points:
        return np.empty(0), np.empty(0)
    steps, values = zip(*points, strict=True)
    return np.asarray(steps), np.asarray(values)


def _style(steps: np.ndarray) -> str:
    """A line, with markers where the points are few enough to see (a short run logs a handful)."""
    return ".-" if steps.size < 30 else "-"


def training_curves(log: TrainingLog, title: str) -> bytes | None:
    """Loss and validation loss (log scale where positive) and the learning rate, against the step; None for a log
    without any of them."""
    loss, val, lr = (_series(log.rows, key) for key in ("loss", "val_loss", "lr"))
    if not (loss[0].size or val[0].size):
        return None
    figure = Figure(figsize=(9, 3.4))
    left, right = figure.subplots(1, 2)
    if loss[0].size:
        left.plot(*loss, _style(loss[0]), label="training loss", color="C0", markersize=3)
    if val[0].size:
        left.plot(*val, "o-", label="validation loss", color="C1", markersize=3)
    values = np.concatenate([loss[1], val[1]])
    if values.size and (values > 0).all():
        left.set_yscale("log")
    left.set_xlabel("step")
    left.set_ylabel("loss")
    left.legend(fontsize=8)
    left.grid(True, alpha=0.3)
    if lr[0].size:
        right.plot(*lr, _style(lr[0]), color="C2", markersize=3)
    right.set_xlabel("step")
    right.set_ylabel("learning rate")
    right.grid(True, alpha=0.3)
    figure.suptitle(title, fontsize=10)
    return _png(figure)


def motion_profiles(task: str, traces: Sequence[tuple[Policy, dict[str, Any]]]) -> bytes:
    """Per method, the commanded positions and velocities (finite differences over dt) of its recorded episode
    against time, every dimension a line, plan seams (where the next plan took over) as dotted verticals."""
    columns = len(traces)
    figure = Figure(figsize=(max(4.0, 3.6 * columns), 5.2))
    grid = figure.subplots(2, columns, squeeze=False, sharex="col", sharey="row")
    for column, (policy, trace) in enumerate(traces):
        commanded = np.asarray(trace["commanded"], dtype=np.float64)
        if commanded.ndim == 1:
            commanded = commanded[:, None]
        dt = float(trace["dt"])
        time = np.arange(len(commanded)) * dt
        velocity = np.diff(commanded, axis=0, prepend=commanded[:1]) / dt
        seams = [s for s in trace.get("seams", []) if 0 < s < len(commanded)]
        for row, values, name in ((0, commanded, "position"), (1, velocity, "velocity (/s)")):
            axes = grid[row][column]
            for dim in range(values.shape[1]):
                axes.plot(time, values[:, dim], linewidth=1.1, label=f"dim {dim}")
            for seam in seams:
                axes.axvline(seam * dt, color="grey", linestyle=":", linewidth=0.8)
            axes.grid(True, alpha=0.3)
            if column == 0:
                axes.set_ylabel(name)
        grid[0][column].set_title(f"{policy.label} (episode seed {trace.get('seed')})", fontsize=9)
        grid[1][column].set_xlabel("time (s)")
    grid[0][0].legend(fontsize=7, loc="best")
    figure.suptitle(f"{task}: commanded motion of one episode, plan seams dotted", fontsize=10)
    return _png(figure)
