"""``fodmp collect``: run an env plugin's scripted expert and store its episodes in a replay buffer.

Episodes are *attempts* ``0, 1, 2, ...`` of one seed sequence (:mod:`fodmp_cli.data.seeds`). Attempts
run in ``data.workers`` processes, in any order, but are decided strictly in attempt order: a success
(or, with ``data.keep_failures``, any attempt) is appended to the store, a failure is recorded as
dropped. Collection stops once ``data.episodes`` successful episodes are stored, or fails after
``5 * data.episodes`` attempts. Deciding in attempt order is what makes the dataset independent of the
worker count and lets ``--resume`` continue the same sequence after a crash.

Workers are fresh interpreters (multiprocessing's ``spawn`` context: forking a parent that has
imported torch, mujoco or an OpenGL context is unsafe). They rebuild the plugin from its name and its
JSON config, and send finished episodes back as bytes in the pickle-free
:mod:`fodmp_cli.data.episode_codec` format.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import multiprocessing.connection
import platform
import re
import signal
import time
import traceback
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from fodmp_cli import __version__, registry
from fodmp_cli.api import EnvPlugin, EnvSpec, PluginConfig
from fodmp_cli.data import episode_codec
from fodmp_cli.data.replay_buffer import ReplayBuffer, ReplayBufferError, ReplayBufferWriter
from fodmp_cli.data.seeds import SEED_SCHEME, episode_seed
from fodmp_cli.errors import StageError, UserError
from fodmp_cli.progress import ProgressBar
from fodmp_cli.recipe import Recipe

#: attempts allowed per requested successful episode before collect gives up
MAX_ATTEMPTS_PER_EPISODE = 5
_LABEL = re.compile(r"^[A-Za-z0-9_.-]+$")
#: attributes that must match for --resume to append to a store (dotted paths into the attrs)
_RESUME_KEYS = (
    "env.name",
    "env.config",
    "collect.seed",
    "collect.keep_failures",
    "collect.seed_scheme",
    "collect.max_episode_steps",
)


# --------------------------------------------------------------------------------------------------
# One episode
# --------------------------------------------------------------------------------------------------


@dataclass
class EpisodeResult:
    attempt: int
    seed: int
    success: bool
    #: index of the first step after which ``plugin.is_success(info)`` held; -1 if never
    success_step: int
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.arrays["action"])


class EpisodeRunner:
    """Owns one plugin's env and expert and rolls out seeded episodes with them."""

    def __init__(self, plugin: EnvPlugin) -> None:
        self.plugin = plugin
        self.spec: EnvSpec = plugin.spec()
        trajectory = self.spec.action_mapping.trajectory
        clashes = (
            {"action", trajectory} & set(self.spec.record_shapes)
            if trajectory != "action"
            else ({"action"} & set(self.spec.record_shapes))
        )
        if clashes:
            raise ValueError(f"record key(s) {sorted(clashes)} clash with the action/trajectory keys")
        self.env = plugin.make_env()
        self.expert = plugin.make_expert()

    def _check_shape(self, what: str, value: np.ndarray, expected: tuple[int, ...]) -> None:
        if value.shape != expected:
            raise ValueError(f"{type(self.plugin).__name__}: {what} has shape {value.shape}, spec says {expected}")

    def run(self, attempt: int, seed: int) -> EpisodeResult:
        spec, plugin = self.spec, self.plugin
        trajectory = spec.action_mapping.trajectory
        columns: dict[str, list[np.ndarray]] = {key: [] for key in spec.record_shapes}
        actions: list[np.ndarray] = []
        targets: list[np.ndarray] = []
        success_step = -1
        obs, info = self.env.reset(seed=seed)
        self.expert.reset(self.env, seed)
        for step in range(spec.max_episode_steps):
            record = plugin.record(obs, info)
            if set(record) != set(spec.record_shapes):
                raise ValueError(
                    f"{type(plugin).__name__}.record() returned keys {sorted(record)}, "
                    f"spec.record_shapes has {sorted(spec.record_shapes)}"
                )
            for key, value in record.items():
                array = np.array(value, copy=True)  # envs may hand out views of buffers they reuse
                self._check_shape(f"record[{key!r}]", array, tuple(spec.record_shapes[key]))
                columns[key].append(array)
            action = np.array(self.expert.act(obs, info, self.env), copy=True)
            self._check_shape("the expert's action", action, (spec.action_dim,))
            actions.append(action)
            if trajectory != "action":
                target = np.asarray(plugin.trajectory_target(record, action))
                self._check_shape(f"trajectory_target ({trajectory!r})", target, (spec.action_mapping.trajectory_dim,))
                targets.append(target)
            obs, _reward, terminated, truncated, info = self.env.step(action)
            if success_step < 0 and plugin.is_success(info):
                success_step = step
            if terminated or truncated:
                break
        arrays = {key: np.stack(values) for key, values in columns.items()}
        arrays["action"] = np.stack(actions)
        if trajectory != "action":
            arrays[trajectory] = np.stack(targets)
        return EpisodeResult(attempt, seed, success_step >= 0, success_step, arrays)

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if callable(close):
            close()


def build_plugin(env_name: str, config: Mapping[str, Any]) -> EnvPlugin:
    """The env plugin ``env_name`` with a JSON config, as collect workers rebuild it."""
    cls = registry.load_env(env_name)
    return cls(cls.Config.model_validate(dict(config)))


# --------------------------------------------------------------------------------------------------
# Worker pools: the same interface in-process (1 worker) and over spawned processes (>1)
# --------------------------------------------------------------------------------------------------


def _error_fields(exc: BaseException) -> dict[str, str]:
    frames = traceback.extract_tb(exc.__traceback__)
    where = f"{frames[-1].filename}:{frames[-1].lineno}" if frames else "?"
    return {"error": f"{type(exc).__name__}: {exc}", "where": where}


def _worker_main(conn: multiprocessing.connection.Connection, env_name: str, config_json: str) -> None:
    """Collect worker: build the plugin, then answer ``{"attempt", "seed"}`` tasks until told to stop."""
    # Ctrl-C reaches the whole process group; the parent decides what happens, workers just get closed.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        try:
            runner = EpisodeRunner(build_plugin(env_name, json.loads(config_json)))
        except Exception as exc:
            conn.send_bytes(episode_codec.encode({"attempt": None, **_error_fields(exc)}, {}))
            return
        while True:
            task = json.loads(conn.recv_bytes().decode("utf-8"))
            if task.get("stop"):
                break
            try:
                result = runner.run(task["attempt"], task["seed"])
            except Exception as exc:
                conn.send_bytes(episode_codec.encode({**task, **_error_fields(exc)}, {}))
                continue
            fields = {
                "attempt": result.attempt,
                "seed": result.seed,
                "success": result.success,
                "success_step": result.success_step,
            }
            conn.send_bytes(episode_codec.encode(fields, result.arrays))
        runner.close()
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass  # the parent went away (killed or finished): nothing left to report to


class _EpisodeFailed(Exception):
    def __init__(self, fields: Mapping[str, Any]) -> None:
        self.fields = dict(fields)
        super().__init__(fields.get("error", "unknown error"))


class _InProcessPool:
    """One worker, in this process: no start-up cost, same results as a spawned worker."""

    def __init__(self, env_name: str, config: Mapping[str, Any]) -> None:
        try:
            self._runner = EpisodeRunner(build_plugin(env_name, config))
        except registry.PluginError:
            raise
        except Exception as exc:
            raise _EpisodeFailed({"attempt": None, **_error_fields(exc)}) from exc
        self._queue: list[tuple[int, int]] = []

    @property
    def idle(self) -> int:
        return 1 - len(self._queue)

    def submit(self, attempt: int, seed: int) -> None:
        self._queue.append((attempt, seed))

    def wait(self) -> EpisodeResult:
        attempt, seed = self._queue.pop(0)
        try:
            return self._runner.run(attempt, seed)
        except Exception as exc:
            raise _EpisodeFailed({"attempt": attempt, "seed": seed, **_error_fields(exc)}) from exc

    def close(self) -> None:
        self._runner.close()


class _ProcessPool:
    """``workers`` spawned processes, one task each at a time."""

    def __init__(self, env_name: str, config: Mapping[str, Any], workers: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        config_json = json.dumps(config)
        self._procs: list[multiprocessing.process.BaseProcess] = []
        self._conns: list[multiprocessing.connection.Connection] = []
        self._busy: dict[int, tuple[int, int]] = {}  # worker index -> (attempt, seed)
        for index in range(workers):
            parent_conn, child_conn = ctx.Pipe(duplex=True)
            proc = ctx.Process(
                target=_worker_main,
                args=(child_conn, env_name, config_json),
                name=f"fodmp-collect-{index}",
                daemon=True,
            )
            proc.start()
            child_conn.close()  # so the parent sees EOF when the worker dies
            self._procs.append(proc)
            self._conns.append(parent_conn)

    @property
    def idle(self) -> int:
        return len(self._procs) - len(self._busy)

    def submit(self, attempt: int, seed: int) -> None:
        index = next(i for i in range(len(self._procs)) if i not in self._busy)
        self._conns[index].send_bytes(json.dumps({"attempt": attempt, "seed": seed}).encode("utf-8"))
        self._busy[index] = (attempt, seed)

    def wait(self) -> EpisodeResult:
        if not self._busy:
            raise RuntimeError("wait() with no task in flight")
        waitables: dict[Any, int] = {}
        for index in self._busy:
            waitables[self._conns[index]] = index
            waitables[self._procs[index].sentinel] = index
        ready = multiprocessing.connection.wait(list(waitables))
        # a connection with data wins over its process's sentinel: a result sent just before exit counts
        conns = [w for w in ready if isinstance(w, multiprocessing.connection.Connection)]
        index = waitables[conns[0] if conns else ready[0]]
        attempt, seed = self._busy.pop(index)
        try:
            fields, arrays = episode_codec.decode(self._conns[index].recv_bytes())
        except (EOFError, OSError):
            self._procs[index].join(timeout=5)
            raise _EpisodeFailed(
                {
                    "attempt": attempt,
                    "seed": seed,
                    "error": f"collect worker {index} exited with code {self._procs[index].exitcode}",
                    "where": "?",
                }
            ) from None
        if "error" in fields:
            raise _EpisodeFailed({"attempt": attempt, "seed": seed, **fields})
        return EpisodeResult(fields["attempt"], fields["seed"], fields["success"], fields["success_step"], arrays)

    def close(self) -> None:
        for index, conn in enumerate(self._conns):
            if index not in self._busy:
                try:
                    conn.send_bytes(b'{"stop": true}')
                except OSError:
                    pass
        deadline = time.monotonic() + 5
        for index, proc in enumerate(self._procs):
            if index in self._busy:  # mid-episode and no longer needed: no reason to wait for it
                proc.terminate()
            proc.join(timeout=max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join()
        for conn in self._conns:
            conn.close()


def _make_pool(env_name: str, config: Mapping[str, Any], workers: int) -> _InProcessPool | _ProcessPool:
    return _InProcessPool(env_name, config) if workers == 1 else _ProcessPool(env_name, config, workers)


# --------------------------------------------------------------------------------------------------
# Store attributes and resume checks
# --------------------------------------------------------------------------------------------------


def _json_safe(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _package_version(name: str) -> str | None:
    try:
        return version(name)
    except PackageNotFoundError:
        return None


def env_digest(env_name: str, config: Mapping[str, Any]) -> str:
    """SHA-256 of ``{"env": {"name": ..., **config}}``, the formula of ``Recipe.section_digest(["env"])``."""
    env = {"name": env_name, **_json_safe(dict(config))}
    return hashlib.sha256(json.dumps({"env": env}, sort_keys=True).encode()).hexdigest()


def store_attrs(
    recipe: Recipe, env_name: str, label: str | None, config: Mapping[str, Any], spec: EnvSpec
) -> dict[str, Any]:
    """Attributes of a new store: what was collected, how, and with which software."""
    mapping = spec.action_mapping
    return _json_safe(
        {
            "env": {
                "name": env_name,
                "config": dict(config),
                "digest": env_digest(env_name, config),
                "suite_label": label,
                "spec": {
                    "gym_id": spec.gym_id,
                    "control_dt": spec.control_dt,
                    "max_episode_steps": spec.max_episode_steps,
                    "record_shapes": {k: list(v) for k, v in spec.record_shapes.items()},
                    "obs_key": spec.obs_key,
                    "action_dim": spec.action_dim,
                    "action_mapping": {
                        "trajectory": mapping.trajectory,
                        "trajectory_dim": mapping.trajectory_dim,
                        "command": mapping.command,
                        "initial_state": mapping.initial_state,
                    },
                    "score_name": spec.score_name,
                },
                "metadata": spec.metadata,
            },
            "recipe": {"name": recipe.name, "env_digest": recipe.section_digest(["env"])},
            "collect": {
                "seed": recipe.seed,
                "episodes": recipe.data.episodes,
                "keep_failures": recipe.data.keep_failures,
                "max_episode_steps": spec.max_episode_steps,
                "seed_scheme": SEED_SCHEME,
            },
            "versions": {
                "fodmp": __version__,
                "python": platform.python_version(),
                **{name: _package_version(name) for name in ("numpy", "zarr", "gymnasium")},
            },
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
        }
    )


def _lookup(data: Mapping[str, Any], dotted: str) -> Any:
    node: Any = data
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _differences(prefix: str, stored: Any, wanted: Any) -> list[str]:
    if isinstance(stored, Mapping) and isinstance(wanted, Mapping):
        out = []
        for key in sorted(set(stored) | set(wanted)):
            out.extend(_differences(f"{prefix}.{key}", stored.get(key), wanted.get(key)))
        return out
    return [] if stored == wanted else [f"{prefix}: store has {json.dumps(stored)}, recipe has {json.dumps(wanted)}"]


def resume_mismatches(stored: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """Human-readable differences that forbid appending to a store with attrs ``stored``."""
    problems: list[str] = []
    for key in _RESUME_KEYS:
        problems.extend(_differences(key, _lookup(stored, key), _lookup(wanted, key)))
    return problems


# --------------------------------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------------------------------


@dataclass
class _Member:
    label: str | None
    config: dict[str, Any]
    spec: EnvSpec
    path: Path


def member_path(recipe: Recipe, template: str, label: str | None) -> Path:
    """The store of one suite member: ``{task}`` replaced by its label, or ``-<label>`` before the suffix."""
    if label is None:
        if "{task}" in template:
            raise UserError(f"data.path {template!r} contains {{task}}, but env {recipe.env.name!r} is not a suite")
        return recipe.path(template)
    if not _LABEL.match(label):
        raise StageError(f"env plugin {recipe.env.name!r} named a suite member {label!r}; expected [A-Za-z0-9_.-]+")
    if "{task}" in template:
        return recipe.path(template.replace("{task}", label))
    path = recipe.path(template)
    return path.with_name(f"{path.stem}-{label}{path.suffix}")


def _members(recipe: Recipe, out: str | None) -> list[_Member]:
    plugin_cls = registry.load_env(recipe.env.name)
    plugin = plugin_cls(recipe.env_config)
    template = out if out is not None else recipe.data.path
    suite: list[tuple[str | None, PluginConfig]] = list(plugin.suite()) or [(None, recipe.env_config)]
    members = []
    for label, config in suite:
        member_plugin = plugin if label is None else plugin_cls(config)
        config_json = _json_safe(config.model_dump(mode="json"))
        members.append(_Member(label, config_json, member_plugin.spec(), member_path(recipe, template, label)))
    paths = [m.path for m in members]
    if len(set(paths)) != len(paths):
        raise UserError(f"suite members would share a store ({', '.join(map(str, paths))}); put {{task}} in data.path")
    return members


def _check_existing(member: _Member, wanted: Mapping[str, Any], resume: bool) -> None:
    if not member.path.exists():
        return
    if not resume:
        raise UserError(f"{member.path} exists; pass --resume to continue or choose another --out")
    try:
        stored = ReplayBuffer.open(member.path).attrs
    except ReplayBufferError as exc:
        raise UserError(f"cannot resume: {exc}") from None
    if stored.get("format") is None:
        raise UserError(f"cannot resume {member.path}: it was not written by fodmp collect")
    problems = resume_mismatches(stored, wanted)
    if problems:
        listing = "\n  ".join(problems)
        raise UserError(
            f"cannot resume {member.path}: it was collected with a different env or settings:\n  {listing}\n"
            "choose another --out to collect this recipe"
        )


def _describe_failure(env_name: str, fields: Mapping[str, Any]) -> str:
    if fields.get("attempt") is None:
        return f"env plugin {env_name!r} failed to start: {fields.get('error')} (at {fields.get('where')})"
    return (
        f"env plugin {env_name!r} failed in attempt {fields.get('attempt')} (seed {fields.get('seed')}): "
        f"{fields.get('error')} (at {fields.get('where')})"
    )


def _collect_member(recipe: Recipe, member: _Member, attrs: dict[str, Any], quiet: bool) -> dict[str, Any]:
    wanted = recipe.data.episodes
    keep_failures = recipe.data.keep_failures
    label = member.label or recipe.env.name
    started = time.monotonic()
    progress = ProgressBar(f"collect {label}", total=wanted, quiet=quiet)
    if member.path.exists():
        writer = ReplayBufferWriter.open_append(member.path)
        if writer.repair.anything:
            progress.log(
                f"{member.path}: discarded an interrupted episode ({writer.repair.discarded_rows} uncommitted rows)"
            )
        writer.update_attrs({"collect": {**writer.attrs["collect"], "episodes": wanted}})
    else:
        writer = ReplayBufferWriter.create(member.path, attrs)
    first_episode = writer.n_episodes
    successes = writer.n_successes
    max_attempts = MAX_ATTEMPTS_PER_EPISODE * wanted
    next_attempt = writer.next_attempt
    buffered: dict[int, EpisodeResult] = {}
    in_flight = 0

    def status() -> str:
        attempts = writer.next_attempt
        return f"attempts {attempts}, success {successes}/{attempts}" if attempts else ""

    if successes < wanted and next_attempt < max_attempts:
        workers = min(recipe.data.workers, max_attempts - next_attempt)
        with progress:
            progress.update(completed=min(successes, wanted), status=status())
            try:
                pool = _make_pool(recipe.env.name, member.config, workers)
            except _EpisodeFailed as exc:
                raise StageError(_describe_failure(recipe.env.name, exc.fields)) from None
            try:
                while successes < wanted:
                    # Keep the workers busy, but do not start attempts that will most likely be thrown
                    # away: expected successes in flight (Laplace estimate of the rate) cover the need.
                    rate = (successes + 1) / (writer.next_attempt + 1)
                    pending = sum(r.success for r in buffered.values())
                    while (
                        pool.idle > 0
                        and next_attempt < max_attempts
                        and pending + in_flight * rate < wanted - successes
                    ):
                        pool.submit(next_attempt, episode_seed(recipe.seed, next_attempt))
                        next_attempt += 1
                        in_flight += 1
                    if in_flight == 0:
                        break  # attempt cap reached and everything decided
                    try:
                        result = pool.wait()
                    except _EpisodeFailed as exc:
                        raise StageError(_describe_failure(recipe.env.name, exc.fields)) from None
                    in_flight -= 1
                    buffered[result.attempt] = result
                    while writer.next_attempt in buffered and successes < wanted:
                        decided = buffered.pop(writer.next_attempt)
                        if decided.success or keep_failures:
                            try:
                                writer.append(
                                    decided.arrays,
                                    seed=decided.seed,
                                    success=decided.success,
                                    success_step=decided.success_step,
                                    attempt=decided.attempt,
                                )
                            except ReplayBufferError as exc:
                                raise StageError(
                                    f"env plugin {recipe.env.name!r} produced an episode (attempt "
                                    f"{decided.attempt}) that {member.path} cannot store: {exc}"
                                ) from None
                        else:
                            writer.record_dropped(decided.attempt, decided.seed)
                        if decided.success:
                            successes += 1
                            progress.advance(status=status())
                        else:
                            progress.update(status=status())
            finally:
                pool.close()
    seconds = time.monotonic() - started
    attempts = writer.next_attempt
    summary = {
        "path": str(member.path),
        "label": member.label,
        "episodes": writer.n_episodes,
        "successful_episodes": successes,
        "new_episodes": writer.n_episodes - first_episode,
        "steps": writer.n_steps,
        "attempts": attempts,
        "dropped": writer.n_dropped,
        "success_rate": successes / attempts if attempts else None,
        "seconds": round(seconds, 3),
        "episodes_per_minute": round(60 * (writer.n_episodes - first_episode) / seconds, 2) if seconds > 0 else None,
    }
    if successes < wanted:
        rate = f"{successes / attempts:.1%}" if attempts else "n/a"
        raise StageError(
            f"{member.path}: only {successes} of {wanted} episodes succeeded within {attempts} attempts "
            f"(success rate {rate}, cap {MAX_ATTEMPTS_PER_EPISODE} attempts per episode); the expert of env "
            f"{recipe.env.name!r} fails too often for this config. The {writer.n_episodes} episodes so far "
            "are kept in the store."
        )
    return summary


def collect(recipe: Recipe, *, out: str | None = None, resume: bool = False, quiet: bool = False) -> dict[str, Any]:
    """Collect ``recipe.data.episodes`` successful expert episodes per env (or per suite member).

    ``out`` replaces ``data.path``. Without ``resume`` an existing store is an error; with it, a store
    of the same env and settings is completed (interrupted appends are discarded first).
    Returns a JSON-able summary.
    """
    members = _members(recipe, out)
    wanted_attrs = {m.path: store_attrs(recipe, recipe.env.name, m.label, m.config, m.spec) for m in members}
    for member in members:  # refuse before collecting anything
        _check_existing(member, wanted_attrs[member.path], resume)
    started = time.monotonic()
    stores = [_collect_member(recipe, m, wanted_attrs[m.path], quiet) for m in members]
    seconds = time.monotonic() - started
    new = sum(s["new_episodes"] for s in stores)
    attempts = sum(s["attempts"] for s in stores)
    successes = sum(s["successful_episodes"] for s in stores)
    return {
        "paths": [s["path"] for s in stores],
        "episodes": sum(s["episodes"] for s in stores),
        "new_episodes": new,
        "steps": sum(s["steps"] for s in stores),
        "attempts": attempts,
        "success_rate": successes / attempts if attempts else None,
        "seconds": round(seconds, 3),
        "episodes_per_minute": round(60 * new / seconds, 2) if seconds > 0 else None,
        "stores": stores,
    }
