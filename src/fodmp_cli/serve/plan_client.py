"""Non-blocking plan requests from a robot: a zenoh querier with callbacks, outcomes in a queue.

Every request ends in exactly one :class:`Outcome` in :attr:`PlanClient.inbox`: ``plan``, ``error`` (the
node refused it, with the wire error code) or ``no_reply`` (nothing answered before the timeout, or zenoh
reported an error of its own), so the control loop never waits on the network to learn what happened.
"""

from __future__ import annotations

import contextlib
import json
import queue
import time
from dataclasses import dataclass
from typing import Any

import zenoh

from fodmp_cli.serve import wire


@dataclass(frozen=True)
class SentRequest:
    request_id: int
    episode: int
    start_tick: int  # the tick of the requested plan's point 0
    sent: float  # perf_counter seconds
    seed: int
    takeover_tick: int | None = None  # the first tick it may take over at, where later than its start


@dataclass(frozen=True)
class Outcome:
    """What became of one request: ``plan``, ``error`` (the server refused it) or ``no_reply``."""

    request: SentRequest
    kind: str
    arrived: float
    reply: wire.PlanReply | None = None
    code: str | None = None
    message: str = ""


class PlanClient:
    """Non-blocking plan requests over a zenoh querier; outcomes arrive in :attr:`inbox`."""

    def __init__(self, session: Any, key: str, timeout_s: float) -> None:
        self.session = session
        self.key = key
        self.timeout_s = timeout_s
        self.inbox: queue.SimpleQueue[Outcome] = queue.SimpleQueue()
        self._querier = session.declare_querier(f"{key}/plan", timeout=timeout_s)

    def send(self, sent: SentRequest, payload: bytes) -> None:

        answered = False

        def on_reply(reply: Any) -> None:
            nonlocal answered
            arrived = time.perf_counter()
            answered = True
            self.inbox.put(_outcome(sent, reply, arrived))

        def on_done() -> None:
            if not answered:
                self.inbox.put(Outcome(sent, "no_reply", time.perf_counter(), message="no policy node answered"))

        self._querier.get(zenoh.handlers.Callback(on_reply, on_done, indirect=False), payload=payload)

    def close(self) -> None:
        with contextlib.suppress(Exception):  # the session may already be closed
            self._querier.undeclare()


def fetch_info(session: Any, key: str, timeout_s: float) -> dict[str, Any] | None:
    """``<key>/info`` as JSON, or None when nothing answered within ``timeout_s``."""
    for reply in session.get(f"{key}/info", timeout=timeout_s):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except (json.JSONDecodeError, UnicodeDecodeError):
                continue
    return None


def _outcome(sent: SentRequest, reply: Any, arrived: float) -> Outcome:
    if reply.ok is not None:
        payload = reply.ok.payload.to_bytes()
    else:
        payload = reply.err.payload.to_bytes()
        if not payload.startswith(wire.MAGIC):
            # zenoh's own errors ("Timeout") are plain text, not fodmp frames
            return Outcome(sent, "no_reply", arrived, message=payload.decode("utf-8", "replace")[:200])
    try:
        decoded = wire.decode_reply(payload)
    except wire.WireError as exc:
        return Outcome(sent, "error", arrived, code="bad_reply", message=f"unreadable reply: {exc}")
    if isinstance(decoded, wire.ErrorReply):
        return Outcome(sent, "error", arrived, code=decoded.code, message=decoded.message)
    return Outcome(sent, "plan", arrived, reply=decoded)
