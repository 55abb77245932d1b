"""The policy node: answers plan requests on ``<key>/plan``, metadata on ``<key>/info``, and holds a
liveliness token ``<key>/alive`` while it serves.

:class:`PlanService` is the transport-free part (frame in, frame out), so every malformed-request class
is testable without a network. :class:`PolicyServer` puts it on zenoh: the plan queryable uses zenoh's
FIFO channel and ONE worker thread, so plans are computed one at a time at batch 1 (the fastest path for
a small network on one intra-op thread) and requests from several robots queue in arrival order.
Every request is answered: a plan, or an ``error`` frame through ``reply_err`` saying why.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zenoh

from fodmp_cli.api import LinearBasisDecoder
from fodmp_cli.errors import StageError
from fodmp_cli.serve import wire
from fodmp_cli.serve.zenoh_config import ZenohSettings, check_key_prefix, open_session

WARMUP_PLANS = 5


class PlanService:
    """Decodes a request frame, plans at batch 1, encodes the reply. Never raises for bad input."""

    def __init__(self, policy: Any, model_sha256: str, max_request_bytes: int = wire.DEFAULT_MAX_REQUEST_BYTES) -> None:
        self.policy = policy
        self.model_sha256 = model_sha256
        self.max_request_bytes = max_request_bytes
        self.obs_shape = (int(policy.obs_steps), int(policy.obs_dim))
        self.dof = int(policy.dof)
        self.times = np.asarray(policy.times, dtype=np.float32)
        # Requests that carry a seed plan from their own generator, so a seeded request's plan is a function
        # of the request alone, whichever robots share the server; unseeded ones draw from the server stream.
        self._stream = policy.generator
        self._seeded = torch.Generator()
        # Batch-1 input buffers, reused by every request (one worker thread plans at a time): no allocation
        # for inputs on the hot path, and writable memory for torch (decoded frames are read-only views).
        self._obs = np.zeros((1, *self.obs_shape), np.float32)
        self._y0 = np.zeros((1, self.dof), np.float32)
        self._dy0 = np.zeros((1, self.dof), np.float32)
        #: compute time of the last plan, for the periodic log line (read after the reply went out)
        self.last_compute_ms = 0.0

    def handle(self, payload: Any, received: float) -> tuple[bool, bytes, str | None]:
        """``payload``: bytes or zenoh ZBytes. Returns ``(ok, reply frame, error code or None)``; never raises: any
        failure on one request, expected or not, becomes that request's error reply."""
        request: wire.PlanRequest | None = None
        try:
            size = len(payload) if payload is not None else 0
            if size == 0:
                raise wire.WireError("bad_frame", "empty request: a plan request carries a fodmp frame")
            if size > self.max_request_bytes:  # checked before copying the payload out of zenoh
                raise wire.WireError(
                    "too_large", f"request of {size} bytes exceeds the {self.max_request_bytes}-byte cap"
                )
            data = payload if isinstance(payload, bytes | bytearray | memoryview) else payload.to_bytes()
            request = wire.decode_plan_request(data, self.max_request_bytes)
            wire.check_plan_shapes(request, self.obs_shape, self.dof)
            return True, self._plan(request, received), None
        except wire.WireError as exc:
            return False, wire.encode_error(exc.code, exc.message, exc.request_id, received, time.time()), exc.code
        except Exception as exc:  # the node's own failure (reading or planning): report it, keep serving
            stage = "reading the request" if request is None else "planning"
            message = f"{stage} failed: {type(exc).__name__}: {exc}"[:500]
            rid = request.request_id if request is not None else None
            return False, wire.encode_error("internal", message, rid, received, time.time()), "internal"

    def _plan(self, request: wire.PlanRequest, received: float) -> bytes:
        policy = self.policy
        if request.seed is not None:
            self._seeded.manual_seed(request.seed)
            policy.generator = self._seeded
        else:
            policy.generator = self._stream
        start = time.perf_counter()
        self._obs[0], self._y0[0], self._dy0[0] = request.obs, request.y0, request.dy0
        # Finite inputs far from the training data (near float32's limit) can overflow inside the network: such a
        # plan is refused below (never sent as an ok one), so numpy's warnings would only repeat that on stderr.
        with np.errstate(over="ignore", invalid="ignore"):
            params, pos, vel = policy.plan_batch(self._obs, self._y0, self._dy0)
        compute_ms = self.last_compute_ms = (time.perf_counter() - start) * 1000.0
        for name, array in (("params", params), ("pos", pos), ("vel", vel)):
            if not np.isfinite(array).all():
                raise wire.WireError(
                    "non_finite_plan",
                    f"the model planned NaN or Inf {name} from this request (its inputs are far outside what the "
                    "model was trained on)",
                    request.request_id,
                )
        return wire.encode_plan_reply(
            request, received, time.time(), compute_ms, self.model_sha256, params[0], self.times, pos[0], vel[0]
        )


def decoder_info(policy: Any) -> dict[str, Any]:
    """What a robot needs to decode a reply's ``params`` on board (docs/wire-format.md, "Decoding params on board"):
    the decoder and its time grid, the parameter layout, the trajectory normalizer (``params`` live in the model's
    normalized space), and for a decoder linear in its parameters its per-DoF basis at the plan's times."""
    decoder = policy.model.decoder
    dof, num_params = int(policy.dof), int(decoder.num_params)
    described = policy.meta["model"]["decoder"]
    info: dict[str, Any] = {
        "name": described["name"],
        "config": described["config"],
        "dt": float(decoder.grid.dt),
        "steps": int(decoder.grid.steps),
        "num_params": num_params,
        "params_space": "normalized",
        "trajectory_normalizer": {
            "offset": policy.normalizer.offsets["traj"].tolist(),
            "scale": policy.normalizer.scales["traj"].tolist(),
        },
        "layout": None,
        "linear_basis": None,
    }
    if isinstance(decoder, LinearBasisDecoder):
        basis = decoder.basis_at(decoder.grid.times(torch.float64))
        info["layout"] = f"dof-major: params[d * {num_params // dof} + k] is parameter k of DoF d"
        info["linear_basis"] = {name: getattr(basis, name).tolist() for name in basis.__dataclass_fields__}
    return info


def server_info(policy: Any, policy_path: Path, model_sha256: str, key: str, max_request_bytes: int) -> dict[str, Any]:
    """What ``<key>/info`` answers: the model's metadata plus what a client needs to talk to it."""
    meta = policy.meta
    return {
        "wire_version": wire.WIRE_VERSION,
        "key": key,
        "model": str(policy_path),
        "model_sha256": model_sha256,
        "kind": meta["kind"],
        "method": meta["method"],
        "env": meta["env"],
        "control_dt": float(policy.dt),
        "obs_key": meta.get("obs_key"),
        "horizon": meta["horizon"],
        "obs_shape": [int(policy.obs_steps), int(policy.obs_dim)],
        "dof": int(policy.dof),
        "initial_state": meta.get("action_mapping", {}).get("initial_state", "commanded"),
        "max_request_bytes": max_request_bytes,
        "request_seeds": "a request's optional 'seed' seeds that plan's noise; without one the server's stream is used",
        "decoder": decoder_info(policy),
        "metadata": meta,
    }


class ServeLog:
    """One line per ``every`` requests, and per error code its first and every ``every``-th occurrence."""

    def __init__(self, every: int, write: Callable[[str], None]) -> None:
        self.every = max(1, every)
        self.write = write
        self.requests = 0
        self.plans = 0
        self.errors: dict[str, int] = {}
        self._window: list[float] = []
        self._window_start = time.perf_counter()

    def plan(self, compute_ms: float) -> None:
        self.plans += 1
        self._window.append(compute_ms)
        self._count()

    def error(self, code: str, frame: bytes) -> None:
        n = self.errors[code] = self.errors.get(code, 0) + 1
        if n == 1 or n % self.every == 0:
            message = wire.decode_reply(frame).message if frame else ""
            self.write(f"fodmp serve: error {code} (#{n}): {message}")
        self._count()

    def _count(self) -> None:
        self.requests += 1
        if self.requests % self.every:
            return
        now = time.perf_counter()
        window = np.asarray(self._window) if self._window else np.zeros(1)
        self.write(
            f"fodmp serve: {self.requests} requests ({self.plans} plans, {sum(self.errors.values())} errors), "
            f"{self.every / (now - self._window_start):.0f} req/s, compute p50 {np.percentile(window, 50):.2f} ms "
            f"p99 {np.percentile(window, 99):.2f} ms"
        )
        self._window.clear()
        self._window_start = now

    def summary(self) -> dict[str, Any]:
        return {"requests": self.requests, "plans": self.plans, "errors": dict(self.errors)}


def answer(query: Any, service: PlanService, log: ServeLog, plan_key: str, say: Callable[[str], None]) -> None:
    """One query's reply. Nothing one request does stops the plan worker: a reply zenoh cannot send (the robot gone,
    the query timed out) is logged and the next request served."""
    ok, frame, code = service.handle(query.payload, time.time())
    try:
        if ok:
            query.reply(plan_key, frame)
        else:
            query.reply_err(frame)
    except Exception as exc:  # zenoh.ZError: the message is all it says
        say(f"fodmp serve: could not send a reply: {exc}")
    finally:
        # Dropping the query sends the final reply marker: without it the robot waits for its timeout.
        with contextlib.suppress(Exception):
            query.drop()
    if ok:
        log.plan(service.last_compute_ms)
    else:
        log.error(code or "internal", frame)


class PolicyServer:
    """A policy on zenoh. ``start()`` declares everything, ``close()`` undeclares and closes (idempotent)."""

    def __init__(
        self,
        policy: Any,
        policy_path: Path,
        model_sha256: str,
        zenoh_settings: ZenohSettings,
        key: str = "fodmp/policy",
        max_request_bytes: int = wire.DEFAULT_MAX_REQUEST_BYTES,
        log_every: int = 1000,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.key = check_key_prefix(key)
        self.zenoh_settings = zenoh_settings
        self.service = PlanService(policy, model_sha256, max_request_bytes)
        self.info = server_info(policy, policy_path, model_sha256, self.key, max_request_bytes)
        self._log_line = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.log = ServeLog(log_every, self._log_line)
        self._session: Any = None
        self._declared: list[Any] = []
        self._worker: threading.Thread | None = None
        self._closed = False
        self.failure: BaseException | None = None

    def _warm_up(self) -> None:
        """First plans pay for allocation, kernel selection and torch's per-thread setup (~50 ms for a
        first plan on a fresh thread), so the worker thread pays them before the first robot asks."""
        obs = np.zeros(self.service.obs_shape, np.float32)
        state = np.zeros(self.service.dof, np.float32)
        for i in range(WARMUP_PLANS):
            request = wire.encode_plan_request(wire.PlanRequest(i, 0.0, obs, state, state, seed=i))
            ok, frame, _ = self.service.handle(request, time.time())
            if not ok:
                raise RuntimeError(f"warm-up plan failed: {wire.decode_reply(frame).message}")

    def start(self, ready_timeout: float = 60.0) -> PolicyServer:
        """Open the session, declare ``plan`` and ``info``, warm the worker up, then declare ``alive``:
        the token means the node answers at full speed (requests sent earlier wait in the queue)."""

        self._session = open_session(self.zenoh_settings, "server")
        try:
            info_json = json.dumps(self.info).encode()

            def answer_info(query: zenoh.Query) -> None:
                query.reply(query.key_expr, info_json, encoding=zenoh.Encoding.APPLICATION_JSON)

            plan = self._session.declare_queryable(f"{self.key}/plan")
            self._declared.append(plan)
            self._declared.append(self._session.declare_queryable(f"{self.key}/info", answer_info))
            ready = threading.Event()
            self._worker = threading.Thread(
                target=self._serve, args=(plan, ready), name="fodmp-plan-worker", daemon=True
            )
            self._worker.start()
            if not ready.wait(ready_timeout) or self.failure is not None:
                raise StageError(f"the plan worker did not start: {self.failure!r}")
            self._declared.append(self._session.liveliness().declare_token(f"{self.key}/alive"))
        except BaseException:
            self.close()
            raise
        return self

    def _serve(self, queryable: Any, ready: threading.Event) -> None:
        plan_key = f"{self.key}/plan"
        try:
            self._warm_up()
            ready.set()
            for query in queryable:  # ends when the queryable is undeclared
                answer(query, self.service, self.log, plan_key, self._log_line)
        except BaseException as exc:  # surfaced through is_alive()/failure
            self.failure = exc
            self._log_line(f"fodmp serve: plan worker stopped: {type(exc).__name__}: {exc}")
        finally:
            ready.set()

    def is_alive(self) -> bool:
        return self._worker is not None and self._worker.is_alive()

    def close(self) -> None:
        """Undeclare the token and queryables, let the worker finish its plan, close the session."""
        if self._closed:
            return
        self._closed = True
        for entity in reversed(self._declared):
            with contextlib.suppress(Exception):  # already gone with a closing session: nothing to release
                entity.undeclare()
        self._declared.clear()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        if self._session is not None:
            self._session.close()

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
