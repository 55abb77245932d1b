"""Latency models for evaluation in simulated time: how long after its request a plan becomes available.

``fodmp eval`` runs in lockstep by default (latency ``0``: the simulation waits for every plan). With a latency
model the world moves on while the policy computes, as on a real robot:

- ``0``: lockstep;
- ``measured``: each plan's own measured compute time on this machine (reported with its distribution);
- ``120ms`` (or ``0.12s``): a fixed time, standing for other hardware or larger networks;
- ``measured*40``: a scale of this policy's measured plan time, fixed for the evaluation: the median of timed
  plans before the rollouts, times the scale (the report records the resolved value, so a run can be repeated
  bit for bit with it as a fixed latency).

Fixed and scaled latencies are deterministic: the same seeds give bit-identical results.

A plan requested from the observation at tick ``t`` (sim time ``t * dt``) becomes available at
``t * dt + latency``, so the executor first offers it at tick ``ceil(t + latency / dt)``; the plan in force keeps
running meanwhile (and the executor holds a safe command if it runs out). :func:`lead_ticks` is the rule by which
requests are issued ahead of the old plan's end, and the lead state (:data:`LEAD_STATES`) what a plan asked for
ahead is made from, both shared with ``fodmp robot``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Literal

from fodmp_cli.errors import UserError

#: accepted forms, for messages
FORMS = "0 (lockstep), measured, measured*K (K > 0), or a fixed time such as 120ms or 0.12s"
#: what a plan requested ``lead`` ticks before its takeover is made from (``--lead-state``): ``current``, the state
#: at the request, the plan indexed by the ticks since it and entered at its point ``lead``; ``predicted``, the
#: commanded state predicted for its takeover, the plan starting then (the executor's docstring)
LEAD_STATES = ("current", "predicted")
#: a latency below this many ticks counts as arriving at its own tick (float rounding of t * dt + latency)
_TICK_EPSILON = 1e-9


@dataclass(frozen=True)
class LatencyModel:
    """``kind``: ``lockstep``, ``measured`` (per plan) or ``fixed`` (``seconds``); ``scale`` is kept for a
    ``measured*K`` model until :meth:`resolved` turns it into a fixed one."""

    kind: Literal["lockstep", "measured", "scaled", "fixed"]
    seconds: float = 0.0
    scale: float = 1.0

    @classmethod
    def parse(cls, text: str | LatencyModel) -> LatencyModel:
        """A model from its text form (see :data:`FORMS`); UserError naming the accepted forms otherwise."""
        if isinstance(text, LatencyModel):
            return text
        spec = str(text).strip().lower().replace(" ", "")
        if spec in ("0", "0ms", "0s", "lockstep"):
            return cls("lockstep")
        if spec == "measured":
            return cls("measured")
        scaled = re.fullmatch(r"measured\*(.+)", spec)
        if scaled:
            scale = _positive_number(scaled.group(1), text)
            return cls("scaled", scale=scale)
        fixed = re.fullmatch(r"(.+?)(ms|s)", spec)
        if fixed:
            value = _positive_number(fixed.group(1), text, allow_zero=True)
            seconds = value / 1000.0 if fixed.group(2) == "ms" else value
            return cls("lockstep") if seconds == 0 else cls("fixed", seconds=seconds)
        if spec.startswith("measured/") or spec.startswith("*"):
            raise UserError(
                f"--latency {text!r}: a scale needs 'measured' before it, as measured*40; accepted: {FORMS}"
            )
        raise UserError(f"--latency {text!r}: not a latency model; accepted: {FORMS}")

    @property
    def deterministic(self) -> bool:
        return self.kind != "measured"

    def resolved(self, median_plan_ms: float) -> LatencyModel:
        """A ``measured*K`` model as the fixed latency it stands for, given the policy's median plan time."""
        if self.kind != "scaled":
            return self
        return LatencyModel("fixed", seconds=self.scale * median_plan_ms / 1000.0, scale=self.scale)

    def delay_s(self, compute_ms: float) -> float:
        """The simulated delay of a plan that took ``compute_ms`` to compute."""
        if self.kind == "lockstep":
            return 0.0
        if self.kind == "measured":
            return compute_ms / 1000.0
        if self.kind == "fixed":
            return self.seconds
        raise ValueError("a measured*K latency must be resolved (LatencyModel.resolved) before it delays plans")

    def describe(self) -> str:
        """The text form, as the report records it."""
        if self.kind == "lockstep":
            return "0"
        if self.kind == "measured":
            return "measured"
        if self.kind == "scaled":
            return f"measured*{self.scale:g}"
        if self.scale != 1.0:  # a resolved measured*K
            return f"measured*{self.scale:g} = {self.seconds * 1000:.4g}ms"
        return f"{self.seconds * 1000:g}ms"

    def file_tag(self) -> str:
        """A file-name-safe form for eval's default report name: ``lat120ms``, ``latmeasured``, ``latmeasuredx40``."""
        if self.kind == "lockstep":
            return ""
        if self.kind == "measured":
            return "latmeasured"
        if self.kind == "scaled" or self.scale != 1.0:
            return f"latmeasuredx{self.scale:g}"
        return f"lat{self.seconds * 1000:g}ms"


def _positive_number(text: str, original: object, allow_zero: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"--latency {original!r}: {text!r} is not a number; accepted: {FORMS}") from None
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise UserError(f"--latency {original!r}: must be a finite, positive number; accepted: {FORMS}")
    return value


def ready_tick(request_tick: int, delay_s: float, dt: float) -> int:
    """The first tick at whose time a plan requested at ``request_tick`` with ``delay_s`` exists."""
    return request_tick + max(0, math.ceil(delay_s / dt - _TICK_EPSILON))


def lead_ticks(setting: int | Literal["auto"], expected_delay_s: float, dt: float) -> int:
    """How many ticks before its takeover a plan is requested: ``setting`` where it is a number, else (``auto``)
    enough ticks for a plan of the expected delay to be ready when the old plan's executed part ends. The one rule
    of ``fodmp eval --latency`` and ``fodmp robot``."""
    if setting != "auto":
        if int(setting) < 0:
            raise UserError(f"--lead-ticks {setting}: must be >= 0 or auto")
        return int(setting)
    return max(0, math.ceil(expected_delay_s / dt - _TICK_EPSILON))


def parse_lead_ticks(text: str | int) -> int | Literal["auto"]:
    """``auto`` or a tick count, from a flag or a recipe field."""
    if isinstance(text, int):
        value = text
    elif str(text).strip().lower() == "auto":
        return "auto"
    else:
        try:
            value = int(str(text))
        except ValueError:
            raise UserError(f"--lead-ticks {text!r}: expected a number of ticks (>= 0) or auto") from None
    if value < 0:
        raise UserError(f"--lead-ticks {text!r}: expected a number of ticks (>= 0) or auto")
    return value


def parse_lead_state(text: str) -> Literal["current", "predicted"]:
    """``current`` or ``predicted`` (:data:`LEAD_STATES`), from a flag or a recipe field."""
    value = str(text).strip().lower()
    if value == "current":
        return "current"
    if value == "predicted":
        return "predicted"
    raise UserError(f"--lead-state {text!r}: expected one of {', '.join(LEAD_STATES)}")


def lead_file_suffix(lead: int | str, lead_state: str, rtc: bool = False) -> str:
    """What an eval report's default name adds for a lead rule other than the default (``-lead0``,
    ``-predicted``, ``-lead2-predicted``), so reports under different rules sit side by side. With no lead (lead 0,
    or real-time chunking, which requests each chunk when due: its lead only sets how many steps it freezes) every
    lead state executes the same, so none is named."""
    suffix = "" if lead == "auto" else f"-lead{lead}"
    return suffix + ("" if lead_state == "current" or rtc or lead == 0 else f"-{lead_state}")
