"""The robot process: a simulated env stepped in real time against a remote policy node.

Sim time follows the wall clock: tick ``k`` of an episode is due ``k * control_dt / realtime_factor``
seconds after the episode's first plan arrived. Plan requests never block the control loop: they go out
through a zenoh querier with callbacks, and replies land in an inbox the loop drains at every tick.

Execution is ``fodmp eval``'s: the one executor (:class:`~fodmp_cli.runtime.executor.PlanExecutor`) on the one
episode loop (:func:`~fodmp_cli.runtime.episode.run_episode`), this robot being the loop's plan source, with what
real time forces: a plan is indexed by the ticks elapsed since the tick it starts at, and the robot never waits
for the network. A request goes out ``lead_ticks`` before its plan is to take over (default ``auto``: the measured
round trip in ticks, the rule of ``fodmp eval --latency``), made as ``lead_state`` says (the executor's rule, shared
with eval): by default from the state at the request and indexed by the ticks since it, so a reply within the lead
takes over at its point ``lead``; with ``predicted`` from the commanded state the robot will have reached by then
(the plan in force is deterministic), taking over at its first point. A later reply takes over at the point for the
current tick. The newest plan wins; a reply not newer than the plan in force is discarded as stale, one whose
horizon has already passed as expired. When no plan covers the tick (server absent, slow or dead) the robot holds
the last commanded position at zero velocity through ``plugin.action_from_plan`` and keeps retrying.

``lockstep=True`` waits for every reply before stepping (no real time, no lead): then the executed plans
are the ones ``fodmp eval`` would execute, which the tests use to check the plumbing exactly.
"""

from __future__ import annotations

import hashlib
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from fodmp_cli.errors import StageError, UserError
from fodmp_cli.latency import lead_ticks, parse_lead_state, parse_lead_ticks
from fodmp_cli.runtime.episode import run_episode
from fodmp_cli.runtime.executor import ActivePlan, EpisodeTrace, PlanExecutor, RequestState
from fodmp_cli.runtime.metrics import percentile_summary, wilson_interval
from fodmp_cli.runtime.policy import resolve_act_steps
from fodmp_cli.serve import wire
from fodmp_cli.serve.plan_client import Outcome, PlanClient, SentRequest, fetch_info
from fodmp_cli.serve.zenoh_config import ZenohSettings, check_key_prefix, open_session


@dataclass
class RobotSettings:
    key: str = "fodmp/policy"
    episodes: int = 1
    seed: int = 1_000_000
    max_steps: int | None = None
    realtime_factor: float = 1.0
    lockstep: bool = False
    #: seconds a request may stay unanswered; default: one plan's horizon in wall time (a later reply is useless)
    request_timeout_s: float | None = None
    #: pause between attempts while requests fail (server absent or refusing)
    retry_interval_s: float = 0.05
    #: how long to wait for ``<key>/info`` at start and for the first plan of each episode
    start_timeout_s: float = 10.0
    #: ask for each plan this many ticks before it is to take over (0: when the plan in force has run its act steps)
    lead_ticks: int | Literal["auto"] = "auto"
    #: what a plan asked for ahead is made from: ``current`` (the state at the request, indexed from it) or
    #: ``predicted`` (the state predicted for its takeover); the executor's rule (docs/latency.md)
    lead_state: str = "current"
    #: steps of each plan to execute before the next one takes over (``--act-steps``); default: ``recipe_act_steps``
    act_steps: int | None = None
    #: the recipe's horizon.act, executed when ``act_steps`` is unset, as ``fodmp run``'s evals do, whatever act the
    #: served policy was trained under; None: the served policy's own
    recipe_act_steps: int | None = None
    quiet: bool = False


def request_seed(episode_seed: int, request_index: int) -> int:
    """The noise seed sent with the ``request_index``-th request of an episode: plans are reproducible
    per episode seed whichever server answers and however many robots share it."""
    digest = hashlib.sha256(f"fodmp-plan:{episode_seed}:{request_index}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & wire.MAX_JSON_INT


@dataclass
class RobotStats:
    latency_ms: list[float] = field(default_factory=list)
    compute_ms: list[float] = field(default_factory=list)
    age_ms: list[float] = field(default_factory=list)
    index_at_use: list[int] = field(default_factory=list)
    late_at_use: list[int] = field(default_factory=list)  # ticks after the one it was to take over at
    lateness_ms: list[float] = field(default_factory=list)
    ticks: int = 0
    missed_ticks: int = 0
    held_ticks: int = 0
    requests: int = 0
    plans_used: int = 0
    discarded: dict[str, int] = field(default_factory=lambda: {"stale": 0, "expired": 0, "other_model": 0})
    errors: dict[str, int] = field(default_factory=dict)
    no_reply: int = 0
    outages: int = 0
    outage_s: float = 0.0


class Robot:
    """Runs episodes of one env against a policy node; see the module docstring."""

    def __init__(
        self,
        plugin: Any,
        env_name: str,
        env_config: dict[str, Any],
        zenoh_settings: ZenohSettings,
        settings: RobotSettings,
        log: Callable[[str], None] | None = None,
    ) -> None:
        if not settings.realtime_factor > 0:
            raise UserError(f"--realtime-factor {settings.realtime_factor}: must be > 0")
        parse_lead_ticks(settings.lead_ticks)  # refused here, by name, before any connection
        parse_lead_state(settings.lead_state)
        self.plugin = plugin
        self.env_name = env_name
        self.env_config = env_config
        self.spec = plugin.spec()
        self.settings = settings
        self.key = check_key_prefix(settings.key)
        self.zenoh_settings = zenoh_settings
        self._log = log or ((lambda line: None) if settings.quiet else _stderr)
        self.stats = RobotStats()
        self._next_id = 0
        self._in_flight: SentRequest | None = None
        self._retry_at = 0.0
        self._failing_since: float | None = None
        self._logged_codes: set[str] = set()

    # -------------------------------------------------------------- setup

    def check_info(self, info: dict[str, Any]) -> None:
        """Refuse a server whose model was trained for another env (UserError names the difference)."""
        if info.get("wire_version") != wire.WIRE_VERSION:
            raise UserError(
                f"policy node speaks wire version {info.get('wire_version')!r}, this robot {wire.WIRE_VERSION}"
            )
        served = info.get("env", {})
        if served.get("name") != self.env_name:
            raise UserError(
                f"recipe env {self.env_name!r} does not match the served policy's env {served.get('name')!r}"
            )
        theirs = served.get("config", {})
        diffs = [
            f"{k}: recipe {self.env_config.get(k)!r}, policy {theirs.get(k)!r}"
            for k in sorted(set(self.env_config) | set(theirs))
            if self.env_config.get(k) != theirs.get(k)
        ]
        if diffs:
            raise UserError("recipe env config does not match the served policy's env: " + "; ".join(diffs))
        obs_dim = int(np.prod(self.spec.record_shapes[self.spec.obs_key]))
        if abs(float(info["control_dt"]) - self.spec.control_dt) > 1e-9 or info["obs_shape"][1] != obs_dim:
            raise UserError(
                f"served policy expects control_dt {info['control_dt']} s and {info['obs_shape'][1]}-dim observations; "
                f"the env steps {self.spec.control_dt} s with {obs_dim}-dim {self.spec.obs_key!r}"
            )
        if info["dof"] != self.spec.action_mapping.trajectory_dim:
            raise UserError(
                f"served policy plans {info['dof']} DoF, the env's trajectory has "
                f"{self.spec.action_mapping.trajectory_dim}"
            )

    def run(self) -> dict[str, Any]:
        settings = self.settings
        seeds = [settings.seed + i for i in range(settings.episodes)]
        session = open_session(self.zenoh_settings, "client")
        _quick_gil_handoff(True)
        env = None
        client: PlanClient | None = None
        started = time.time()
        try:
            info = self._wait_for_info(session)
            self.check_info(info)
            overlap = sorted(set(seeds) & set(info.get("metadata", {}).get("dataset_seeds", [])))
            if overlap:
                raise UserError(
                    f"episode seeds overlap the training episodes' seeds (e.g. {overlap[:3]}); choose another --seed"
                )
            self.info = info
            horizon = info["horizon"]
            self.act_steps, self.act_override = resolve_act_steps(
                horizon, settings.act_steps, settings.recipe_act_steps
            )
            self.pred_steps = int(horizon["pred"])
            self.dt = float(info["control_dt"])
            self.tick_s = self.dt / settings.realtime_factor
            timeout = settings.request_timeout_s or max(self.pred_steps * self.tick_s, 0.05)
            client = self._client = PlanClient(session, self.key, timeout)
            executor = self.executor = PlanExecutor(
                self.plugin,
                int(horizon["obs"]),
                self.act_steps,
                self.pred_steps,
                self.dt,
                info["initial_state"],
                settings.lead_state,
            )
            env = self.plugin.make_env()
            limit = settings.max_steps or self.spec.max_episode_steps
            episodes = []
            self.traces: list[EpisodeTrace] = []
            self.first_trace: dict[str, Any] | None = None
            for index, seed in enumerate(seeds):
                self._episode_index = index
                episode = run_episode(env, self.plugin, executor, self, seed, limit)
                trace = episode.pop("trace")  # the report keeps the first episode's motion, not every one's
                self.first_trace = self.first_trace or {"seed": seed, **trace}
                self.stats.ticks += episode["steps"]
                self.stats.held_ticks += episode["held_ticks"]
                self.stats.missed_ticks += episode["missed_ticks"]
                episodes.append(episode)
                self.traces.append(executor.trace)
                self._log(
                    f"fodmp robot: episode {index + 1}/{len(seeds)} seed {seed}: "
                    f"{'success' if episodes[-1]['success'] else 'failure'} in {episodes[-1]['steps']} steps"
                )
        finally:
            if env is not None:
                env.close()
            if client is not None:
                client.close()
            session.close()
            _quick_gil_handoff(False)
        if self._failing_since is not None:
            self.stats.outage_s += time.perf_counter() - self._failing_since
        return self._report(episodes, time.time() - started)

    def _wait_for_info(self, session: Any) -> dict[str, Any]:
        deadline = time.perf_counter() + self.settings.start_timeout_s
        while True:
            info = fetch_info(session, self.key, min(1.0, max(0.05, deadline - time.perf_counter())))
            if info is not None:
                return info
            if time.perf_counter() >= deadline:
                where = ", ".join(self.zenoh_settings.connect) or "the configured endpoints"
                raise StageError(
                    f"no policy node answered {self.key}/info at {where} within {self.settings.start_timeout_s:g} s "
                    "(is `fodmp serve MODEL --zenoh` running with that --key and --listen?)"
                )
            time.sleep(self.settings.retry_interval_s)

    # -------------------------------------------------------------- episodes

    # -------------------------------------------------------------- the plan source of the episode loop

    @property
    def lead_ticks(self) -> int:
        """The one lead rule (``fodmp_cli.latency.lead_ticks``), ``auto`` from the round trips measured so far (the
        first plans'), as ``fodmp eval --latency`` takes it from the latency model."""
        if self.settings.lockstep:
            return 0
        round_trip = float(np.median(self.stats.latency_ms)) / 1000.0 if self.stats.latency_ms else 0.0
        return lead_ticks(self.settings.lead_ticks, round_trip, self.dt)

    def begin_episode(self, seed: int, record: Mapping[str, np.ndarray], executor: PlanExecutor) -> None:
        self._episode_seed, self._request_index = seed, 0
        self._in_flight = None
        self._missed = 0
        self._first_plan(record)
        self._clock_start = time.perf_counter()

    def before_tick(self, tick: int, executor: PlanExecutor) -> None:
        if not self.settings.lockstep:
            due = self._clock_start + tick * self.tick_s
            now = time.perf_counter()
            if now < due:
                time.sleep(due - now)
                now = time.perf_counter()
            lateness = now - due
            self.stats.lateness_ms.append(lateness * 1000.0)
            if lateness > self.tick_s:
                self._missed += 1
        self._drain(tick)

    def can_request(self, tick: int) -> bool:
        return self._may_send()

    def request(self, tick: int, state: RequestState, executor: PlanExecutor) -> None:
        self._send(state)
        if self.settings.lockstep:
            self._await_outcome(tick, time.perf_counter() + self._client.timeout_s + 1.0)

    def after_command(self, tick: int, executor: PlanExecutor) -> None:
        activated = executor.activated
        if activated is not None:
            self.stats.plans_used += 1
            self.stats.age_ms.append((time.perf_counter() - activated.sent) * 1000.0)
            self.stats.index_at_use.append(tick - activated.start_tick)
            self.stats.late_at_use.append(tick - activated.takeover_tick)

    def episode_summary(self) -> dict[str, Any]:
        return {"missed_ticks": self._missed}

    def _first_plan(self, record: Mapping[str, np.ndarray]) -> None:
        """Before the clock starts, wait (bounded) for the episode's first plan, as a real robot waits for
        its policy to be ready; without one the episode starts anyway and holds until a plan arrives."""
        deadline = time.perf_counter() + self.settings.start_timeout_s
        executor = self.executor
        while executor.pending is None and time.perf_counter() < deadline:
            if self._may_send():
                self._send(executor.request_state(record, 0, 0))
            self._await_outcome(0, deadline)
            if executor.pending is None:
                time.sleep(min(self.settings.retry_interval_s, max(0.0, deadline - time.perf_counter())))
        if executor.pending is None:
            self._log(f"fodmp robot: no first plan within {self.settings.start_timeout_s:g} s; starting on hold")

    def _may_send(self) -> bool:
        now = time.perf_counter()
        if self._in_flight is not None and now - self._in_flight.sent > self._client.timeout_s + 1.0:
            self._in_flight = None  # zenoh always reports completion; this only guards against a lost callback
        return self._in_flight is None and now >= self._retry_at

    def _send(self, state: RequestState) -> None:
        obs, y0, dy0 = state.inputs
        seed = request_seed(self._episode_seed, self._request_index)
        self._request_index += 1
        self._next_id += 1
        sent = SentRequest(
            self._next_id, self._episode_index, state.start_tick, time.perf_counter(), seed, state.takeover_tick
        )
        payload = wire.encode_plan_request(
            wire.PlanRequest(
                sent.request_id,
                time.time(),
                obs.astype(np.float32),
                y0.astype(np.float32),
                dy0.astype(np.float32),
                seed,
            )
        )
        self._in_flight = sent
        self.stats.requests += 1
        self._client.send(sent, payload)

    def _await_outcome(self, tick: int, deadline: float) -> None:
        """Block until the request in flight has an outcome (lockstep and first plan only)."""
        while self._in_flight is not None:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return
            try:
                outcome = self._client.inbox.get(timeout=remaining)
            except queue.Empty:
                return
            self._handle(outcome, tick)

    def _drain(self, tick: int) -> None:
        inbox = self._client.inbox
        while True:
            try:
                outcome = inbox.get_nowait()
            except queue.Empty:
                return
            self._handle(outcome, tick)

    def _handle(self, outcome: Outcome, tick: int) -> None:
        stats, sent = self.stats, outcome.request
        if self._in_flight is not None and sent.request_id == self._in_flight.request_id:
            self._in_flight = None
        if outcome.kind != "plan":
            self._retry_at = time.perf_counter() + self.settings.retry_interval_s
            if outcome.kind == "no_reply":
                stats.no_reply += 1
                if self._failing_since is None:
                    self._failing_since = outcome.arrived
                    stats.outages += 1
                    self._log(
                        f"fodmp robot: no plan from {self.key}/plan ({outcome.message}); executing the current plan, "
                        "then holding the last commanded position; retrying"
                    )
            else:
                code = outcome.code or "error"
                stats.errors[code] = stats.errors.get(code, 0) + 1
                if code not in self._logged_codes:
                    self._logged_codes.add(code)
                    self._log(f"fodmp robot: server refused a plan request ({code}): {outcome.message}")
            return
        reply = outcome.reply
        assert reply is not None
        if self._failing_since is not None:
            gap = outcome.arrived - self._failing_since
            stats.outage_s += gap
            self._failing_since = None
            self._log(f"fodmp robot: policy node answered again after {gap:.2f} s")
        stats.latency_ms.append((outcome.arrived - sent.sent) * 1000.0)
        stats.compute_ms.append(reply.compute_ms)
        if reply.model_sha256 != self.info["model_sha256"] or reply.pos.shape != (self.pred_steps, self.info["dof"]):
            stats.discarded["other_model"] += 1
            if "other_model" not in self._logged_codes:
                self._logged_codes.add("other_model")
                self._log("fodmp robot: a reply came from another model than the one checked at start; discarded")
            return
        if sent.episode != self._episode_index:
            stats.discarded["stale"] += 1
            return
        pos, vel = reply.pos.astype(np.float64), reply.vel.astype(np.float64)
        plan = ActivePlan(sent.request_id, sent.start_tick, pos, vel, sent.sent, sent.takeover_tick)
        verdict = self.executor.offer(plan, tick)
        if verdict != "accepted":
            stats.discarded[verdict] += 1

    # -------------------------------------------------------------- report

    def _report(self, episodes: list[dict[str, Any]], seconds: float) -> dict[str, Any]:
        stats, settings = self.stats, self.settings
        n = len(episodes)
        successes = sum(e["success"] for e in episodes)
        low, high = wilson_interval(successes, n)
        return {
            "env": self.env_name,
            "env_config": self.env_config,
            "method": self.info["method"],
            "kind": self.info["kind"],
            "model": self.info["model"],
            "model_sha256": self.info["model_sha256"],
            "key": self.key,
            "endpoints": list(self.zenoh_settings.connect),
            "mode": "lockstep" if settings.lockstep else "realtime",
            "realtime_factor": settings.realtime_factor,
            "control_dt": self.dt,
            "tick_ms": self.tick_s * 1000.0,
            "initial_state": self.info["initial_state"],  # where each plan's y0, dy0 came from
            "lead_setting": "lockstep" if settings.lockstep else settings.lead_ticks,
            "lead_ticks": self.lead_ticks,
            "lead_state": settings.lead_state,
            "act_steps": self.act_steps,
            "act_steps_override": self.act_override,  # None: the served policy's horizon.act
            "episodes": n,
            "seeds": [e["seed"] for e in episodes],
            "success_rate": successes / n if n else 0.0,
            "success_ci95": [low, high],
            "success_definition": self.info["metadata"].get(
                "success_definition", "plugin is_success(info) at any step of the episode"
            ),
            "successes_by_seed": {str(e["seed"]): e["success"] for e in episodes},
            "scores_by_seed": {str(e["seed"]): float(e["score"]) for e in episodes},
            "mean_score": float(np.mean([e["score"] for e in episodes])) if n else 0.0,
            "episode_steps": [e["steps"] for e in episodes],
            "latency_ms": {
                "request_to_reply": percentile_summary(stats.latency_ms),
                "server_compute": percentile_summary(stats.compute_ms),
                "plan_age_at_use": percentile_summary(stats.age_ms),
                "tick_lateness": percentile_summary(stats.lateness_ms),
            },
            "plan_index_at_use": percentile_summary([float(i) for i in stats.index_at_use]),
            "ticks": {"total": stats.ticks, "missed": stats.missed_ticks, "held": stats.held_ticks},
            "plans": {
                "requested": stats.requests,
                "used": stats.plans_used,
                "late": sum(1 for late in stats.late_at_use if late > 0),
                "discarded": dict(stats.discarded),
                "refused": dict(stats.errors),
                "no_reply": stats.no_reply,
            },
            "server_outages": stats.outages,
            "outage_seconds": stats.outage_s,
            "smoothness": {k: float(np.mean([e["smoothness"][k] for e in episodes])) for k in episodes[0]["smoothness"]}
            if n
            else {},
            "per_episode": episodes,
            "trace": getattr(self, "first_trace", None),
            "definitions": {
                "request_to_reply": "robot clock, request sent to reply decoded (includes server compute)",
                "plan_age_at_use": "request sent to the tick that first executes the plan",
                "plan_index_at_use": "the plan's point that tick executes: its lead when on time (lead state "
                "current), 0 under predicted, more when late",
                "late": "plans that took over after the tick they were to take over at",
                "missed": "ticks started more than one tick period after they were due",
                "held": "ticks with no plan covering them: last commanded position held at zero velocity",
            },
            "seconds": seconds,
        }


_GIL_LOCK = threading.Lock()
_GIL_USERS = [0, 0.005]  # robots running in this process, the switch interval to restore after the last


def _quick_gil_handoff(enter: bool) -> None:
    """Reply callbacks run on zenoh's threads and need the GIL; a 0.5 ms switch interval lets them in that
    soon after a busy control loop instead of Python's default 5 ms. Counted, for robots sharing a process."""
    with _GIL_LOCK:
        if enter:
            if _GIL_USERS[0] == 0:
                _GIL_USERS[1] = sys.getswitchinterval()
                sys.setswitchinterval(min(_GIL_USERS[1], 0.0005))
            _GIL_USERS[0] += 1
        else:
            _GIL_USERS[0] -= 1
            if _GIL_USERS[0] == 0:
                sys.setswitchinterval(_GIL_USERS[1])


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
