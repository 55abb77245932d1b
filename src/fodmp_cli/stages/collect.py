"""``fodmp collect``: run an env plugin's scripted expert and store its episodes in a replay buffer.

Episodes are *attempts* ``0, 1, 2, ...`` of one seed sequence (:mod:`fodmp_cli.data.seeds`). Attempts
run in ``data.workers`` processes, in any order, but are decided strictly in attempt order: a success
(or, with ``data.keep_failures``, any attempt) is appended to the store, a failure is recorded as
dropped. Collection stops once ``data.episodes`` successful episodes are stored, or fails after
``5 * data.episodes`` attempts. Deciding in attempt order is what makes the dataset independent of the
worker count and lets ``--resume`` continue the same sequence after a crash.

Episodes are rolled out by :mod:`fodmp_cli.data.rollout` in the pools of
:mod:`fodmp_cli.data.collect_pool` (spawned worker processes that rebuild the plugin from its name and
JSON config); this module decides, stores and reports.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import platform
import re
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from fodmp_cli import __version__, registry
from fodmp_cli.api import EnvSpec, PluginConfig
from fodmp_cli.artifacts import check_output_path, try_lock, writing
from fodmp_cli.data.collect_pool import EpisodeFailed, InProcessPool, ProcessPool, make_pool
from fodmp_cli.data.replay_buffer import ReplayBuffer, ReplayBufferError, ReplayBufferWriter
from fodmp_cli.data.rollout import EpisodeResult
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


@contextlib.contextmanager
def _store_lock(path: Path) -> Iterator[None]:
    """The one writer of a store, fresh or resumed: a lock file beside it (outside the store, whose files are
    hashed), taken before the store is looked at and held until the collection ends."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = try_lock(path.with_name(f".{path.name}.lock"))
    if lock is None:
        raise StageError(
            f"{path}: another fodmp collect is writing this store; wait for it to finish (then --resume), or choose "
            "another --out"
        )
    with lock:
        yield


def _describe_failure(env_name: str, fields: Mapping[str, Any]) -> str:
    if fields.get("attempt") is None:
        return f"env plugin {env_name!r} failed to start: {fields.get('error')} (at {fields.get('where')})"
    return (
        f"env plugin {env_name!r} failed in attempt {fields.get('attempt')} (seed {fields.get('seed')}): "
        f"{fields.get('error')} (at {fields.get('where')})"
    )


def _open_writer(member: _Member, attrs: dict[str, Any], wanted: int, progress: ProgressBar) -> ReplayBufferWriter:
    if not member.path.exists():
        return ReplayBufferWriter.create(member.path, attrs)
    writer = ReplayBufferWriter.open_append(member.path)
    if writer.repair.anything:
        progress.log(
            f"{member.path}: discarded an interrupted episode ({writer.repair.discarded_rows} uncommitted rows)"
        )
    writer.update_attrs({"collect": {**writer.attrs["collect"], "episodes": wanted}})
    return writer


def _commit(writer: ReplayBufferWriter, episode: EpisodeResult, keep: bool, env_name: str) -> None:
    if not keep:
        writer.record_dropped(episode.attempt, episode.seed)
        return
    try:
        writer.append(
            episode.arrays,
            seed=episode.seed,
            success=episode.success,
            success_step=episode.success_step,
            attempt=episode.attempt,
        )
    except ReplayBufferError as exc:
        raise StageError(
            f"env plugin {env_name!r} produced an episode (attempt {episode.attempt}) that {writer.path} "
            f"cannot store: {exc}"
        ) from None


class _Pools:
    """One worker pool for all members of a collection, started when first needed."""

    def __init__(self, env_name: str, workers: int) -> None:
        self._env_name = env_name
        self._workers = workers
        self._pool: InProcessPool | ProcessPool | None = None

    def configured(self, config: Mapping[str, Any]) -> InProcessPool | ProcessPool:
        if self._pool is None:
            self._pool = make_pool(self._env_name, self._workers)
        try:
            self._pool.configure(config)
        except EpisodeFailed as exc:
            raise StageError(_describe_failure(self._env_name, exc.fields)) from None
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None


def _collect_member(
    recipe: Recipe, member: _Member, attrs: dict[str, Any], pools: _Pools, quiet: bool
) -> dict[str, Any]:
    wanted = recipe.data.episodes
    env_name = recipe.env.name
    started = time.monotonic()
    progress = ProgressBar(f"collect {member.label or env_name}", total=wanted, quiet=quiet)
    writer = _open_writer(member, attrs, wanted, progress)
    first_episode = writer.n_episodes
    successes = writer.n_successes
    max_attempts = MAX_ATTEMPTS_PER_EPISODE * wanted
    next_attempt = writer.next_attempt
    finished: dict[int, EpisodeResult] = {}  # done but not yet decided (an earlier attempt still runs)
    running = 0

    def status() -> str:
        attempts = writer.next_attempt
        return f"attempts {attempts}, success {successes}/{attempts}" if attempts else ""

    if successes < wanted and next_attempt < max_attempts:
        with progress:
            progress.update(completed=successes, status=status())
            pool = pools.configured(member.config)
            while successes < wanted:
                # Keep the workers busy without starting attempts that will most likely be thrown
                # away: stop once the expected successes (Laplace estimate of the rate) cover the need.
                rate = (successes + 1) / (writer.next_attempt + 1)
                expected = sum(r.success for r in finished.values()) + running * rate
                while pool.idle > 0 and next_attempt < max_attempts and expected < wanted - successes:
                    pool.submit(next_attempt, episode_seed(recipe.seed, next_attempt))
                    next_attempt += 1
                    running += 1
                    expected += rate
                if running == 0:
                    break  # attempt cap reached, every attempt decided
                try:
                    result = pool.wait()
                except EpisodeFailed as exc:
                    raise StageError(_describe_failure(env_name, exc.fields)) from None
                running -= 1
                finished[result.attempt] = result
                # decide strictly in attempt order: this is what makes the dataset worker-independent
                while writer.next_attempt in finished and successes < wanted:
                    decided = finished.pop(writer.next_attempt)
                    _commit(writer, decided, decided.success or recipe.data.keep_failures, env_name)
                    successes += int(decided.success)
                    progress.update(completed=successes, status=status())
            # attempts started speculatively and not needed: let them finish before the next member
            pool.drain()
    seconds = time.monotonic() - started
    attempts = writer.next_attempt
    new = writer.n_episodes - first_episode
    if successes < wanted:
        rate_text = f"{successes / attempts:.1%}" if attempts else "n/a"
        raise StageError(
            f"{member.path}: only {successes} of {wanted} episodes succeeded within {attempts} attempts "
            f"(success rate {rate_text}, cap {MAX_ATTEMPTS_PER_EPISODE} attempts per episode); the expert of env "
            f"{env_name!r} fails too often for this config. The {writer.n_episodes} episodes so far "
            "are kept in the store."
        )
    return {
        "path": str(member.path),
        "label": member.label,
        "episodes": writer.n_episodes,
        "successful_episodes": successes,
        "new_episodes": new,
        "steps": writer.n_steps,
        "attempts": attempts,
        "dropped": writer.n_dropped,
        "success_rate": successes / attempts if attempts else None,
        "seconds": round(seconds, 3),
        "episodes_per_minute": round(60 * new / seconds, 2) if seconds > 0 else None,
    }


def collect(recipe: Recipe, *, out: str | None = None, resume: bool = False, quiet: bool = False) -> dict[str, Any]:
    """Collect ``recipe.data.episodes`` successful expert episodes per env (or per suite member).

    ``out`` replaces ``data.path``. Without ``resume`` an existing store is an error; with it, a store
    of the same env and settings is completed (interrupted appends are discarded first).
    Returns a JSON-able summary.
    """
    members = _members(recipe, out)
    flag = "--out" if out is not None else "data.path"
    wanted_attrs = {m.path: store_attrs(recipe, recipe.env.name, m.label, m.config, m.spec) for m in members}
    with contextlib.ExitStack() as locks:
        for member in members:  # refuse before collecting anything
            check_output_path(member.path, flag, "directory")
            locks.enter_context(_store_lock(member.path))
            _check_existing(member, wanted_attrs[member.path], resume)
        started = time.monotonic()
        pools = _Pools(recipe.env.name, min(recipe.data.workers, MAX_ATTEMPTS_PER_EPISODE * recipe.data.episodes))
        try:
            stores = []
            for member in members:
                with writing(member.path, "the dataset"):
                    stores.append(_collect_member(recipe, member, wanted_attrs[member.path], pools, quiet))
        finally:
            pools.close()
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
