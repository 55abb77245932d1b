"""Where ``fodmp collect`` runs episodes: in this process (1 worker) or in spawned worker processes.

Both pools have one interface: ``configure(config)`` (re)builds the env plugin for a store (workers stay
up across the members of a suite, so the interpreter start and imports are paid once), ``submit``
hands an ``(attempt, seed)`` to an idle worker, ``wait`` returns the next finished episode (in whatever
order they finish), ``drain`` discards episodes still running, ``close`` ends the workers.

Workers are fresh interpreters (multiprocessing's ``spawn`` context): forking a parent that has
imported torch (thread pools), mujoco or an OpenGL context is unsafe. Messages are bytes, never
pickles: JSON tasks down, :mod:`fodmp_cli.data.episode_codec` episodes up.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import multiprocessing.connection
import os
import signal
import time
import traceback
from collections.abc import Iterator, Mapping
from typing import Any

from fodmp_cli.data import episode_codec
from fodmp_cli.data.rollout import EpisodeResult, EpisodeRunner, build_plugin
from fodmp_cli.registry import PluginError
from fodmp_cli.threads import set_threads  # torch is already imported through fodmp_cli.api

#: thread-pool variables set for workers (unless the user set them), so W workers on C cores do not
#: each start C BLAS/OpenMP threads
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class EpisodeFailed(Exception):
    """An episode (``attempt`` set) or a worker's plugin setup (``attempt`` None) raised or died."""

    def __init__(self, fields: Mapping[str, Any]) -> None:
        self.fields = dict(fields)
        super().__init__(self.fields.get("error", "unknown error"))


def _error_fields(exc: BaseException) -> dict[str, str]:
    frames = traceback.extract_tb(exc.__traceback__)
    where = f"{frames[-1].filename}:{frames[-1].lineno}" if frames else "?"
    return {"error": f"{type(exc).__name__}: {exc}", "where": where}


def _send(conn: multiprocessing.connection.Connection, fields: Mapping[str, Any], arrays: Any = None) -> None:
    conn.send_bytes(episode_codec.encode(fields, arrays or {}))


def _worker_main(conn: multiprocessing.connection.Connection, env_name: str, threads: int) -> None:
    """A collect worker: answers ``configure``, ``attempt`` and ``stop`` messages until stopped."""
    # Ctrl-C reaches the whole process group; the parent decides what happens and closes the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    set_threads(threads)
    runner: EpisodeRunner | None = None
    try:
        while True:
            message = json.loads(conn.recv_bytes().decode("utf-8"))
            if message.get("stop"):
                break
            if "configure" in message:
                if runner is not None:
                    runner.close()
                    runner = None
                try:
                    runner = EpisodeRunner(build_plugin(env_name, message["configure"]))
                except Exception as exc:
                    _send(conn, {"attempt": None, **_error_fields(exc)})
                else:
                    _send(conn, {"ready": True})
                continue
            attempt, seed = message["attempt"], message["seed"]
            if runner is None:
                _send(conn, {"attempt": attempt, "seed": seed, "error": "worker was not configured", "where": "?"})
                continue
            try:
                result = runner.run(attempt, seed)
            except Exception as exc:
                _send(conn, {"attempt": attempt, "seed": seed, **_error_fields(exc)})
                continue
            fields = {"attempt": attempt, "seed": seed, "success": result.success, "success_step": result.success_step}
            _send(conn, fields, result.arrays)
    except (EOFError, BrokenPipeError, ConnectionResetError):
        pass  # the parent went away (killed or finished): nothing left to report to
    finally:
        if runner is not None:
            runner.close()


class InProcessPool:
    """One worker, in this process: no start-up cost, the same episodes as a spawned worker."""

    def __init__(self, env_name: str) -> None:
        self._env_name = env_name
        self._runner: EpisodeRunner | None = None
        self._queue: list[tuple[int, int]] = []

    def configure(self, config: Mapping[str, Any]) -> None:
        self.close()
        try:
            self._runner = EpisodeRunner(build_plugin(self._env_name, config))
        except PluginError:  # unknown or broken plugin: the registry's message says it all
            raise
        except Exception as exc:
            raise EpisodeFailed({"attempt": None, **_error_fields(exc)}) from exc

    @property
    def idle(self) -> int:
        return 1 - len(self._queue)

    def submit(self, attempt: int, seed: int) -> None:
        self._queue.append((attempt, seed))

    def wait(self) -> EpisodeResult:
        attempt, seed = self._queue.pop(0)
        if self._runner is None:
            raise RuntimeError("configure() the pool before running episodes")
        try:
            return self._runner.run(attempt, seed)
        except Exception as exc:
            raise EpisodeFailed({"attempt": attempt, "seed": seed, **_error_fields(exc)}) from exc

    def drain(self) -> None:
        self._queue.clear()

    def close(self) -> None:
        self._queue.clear()
        if self._runner is not None:
            self._runner.close()
            self._runner = None


@contextlib.contextmanager
def _thread_limits(threads: int) -> Iterator[None]:
    """Environment for starting workers: thread-pool sizes, unless the user chose them."""
    added = [name for name in _THREAD_VARIABLES if name not in os.environ]
    for name in added:
        os.environ[name] = str(threads)
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


class ProcessPool:
    """``workers`` spawned processes, one episode each at a time."""

    def __init__(self, env_name: str, workers: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        threads = max(1, (os.cpu_count() or 1) // workers)
        self._procs: list[multiprocessing.process.BaseProcess] = []
        self._conns: list[multiprocessing.connection.Connection] = []
        self._busy: dict[int, tuple[int, int]] = {}  # worker index -> (attempt, seed)
        with _thread_limits(threads):
            for index in range(workers):
                parent_conn, child_conn = ctx.Pipe(duplex=True)
                proc = ctx.Process(
                    target=_worker_main,
                    args=(child_conn, env_name, threads),
                    name=f"fodmp-collect-{index}",
                    daemon=True,
                )
                proc.start()
                child_conn.close()  # only the worker holds its end: its death reads as EOF here
                self._procs.append(proc)
                self._conns.append(parent_conn)

    def _died(self, index: int, attempt: int | None, seed: int | None) -> EpisodeFailed:
        self._procs[index].join(timeout=5)
        code = self._procs[index].exitcode
        return EpisodeFailed(
            {"attempt": attempt, "seed": seed, "error": f"collect worker {index} exited with code {code}", "where": "?"}
        )

    def _receive(self, index: int, attempt: int | None, seed: int | None) -> tuple[dict[str, Any], dict]:
        try:
            return episode_codec.decode(self._conns[index].recv_bytes())
        except (EOFError, OSError):
            raise self._died(index, attempt, seed) from None

    def configure(self, config: Mapping[str, Any]) -> None:
        self.drain()
        message = json.dumps({"configure": dict(config)}).encode("utf-8")
        for conn in self._conns:
            conn.send_bytes(message)
        failure: EpisodeFailed | None = None
        for index in range(len(self._conns)):  # every worker answers, so no reply is left unread
            try:
                fields, _ = self._receive(index, None, None)
            except EpisodeFailed as exc:
                failure = failure or exc
                continue
            if "error" in fields and failure is None:
                failure = EpisodeFailed(fields)
        if failure is not None:
            raise failure

    @property
    def idle(self) -> int:
        return len(self._procs) - len(self._busy)

    def submit(self, attempt: int, seed: int) -> None:
        index = next(i for i in range(len(self._procs)) if i not in self._busy)
        self._conns[index].send_bytes(json.dumps({"attempt": attempt, "seed": seed}).encode("utf-8"))
        self._busy[index] = (attempt, seed)

    def wait(self) -> EpisodeResult:
        if not self._busy:
            raise RuntimeError("wait() with no episode running")
        ready = multiprocessing.connection.wait([self._conns[i] for i in self._busy])
        index = self._conns.index(ready[0])  # a dead worker's connection is ready too (EOF)
        attempt, seed = self._busy.pop(index)
        fields, arrays = self._receive(index, attempt, seed)
        if "error" in fields:
            raise EpisodeFailed({**fields, "attempt": attempt, "seed": seed})
        return EpisodeResult(attempt, seed, bool(fields["success"]), int(fields["success_step"]), arrays)

    def drain(self) -> None:
        """Wait for and discard episodes still running (speculative ones a finished store did not need)."""
        while self._busy:
            index, (attempt, seed) = next(iter(self._busy.items()))
            del self._busy[index]
            with contextlib.suppress(EpisodeFailed):
                self._receive(index, attempt, seed)

    def close(self) -> None:
        for index, conn in enumerate(self._conns):
            if index not in self._busy:
                with contextlib.suppress(OSError):  # a worker that already died needs no stop message
                    conn.send_bytes(b'{"stop": true}')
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
        self._busy.clear()


def make_pool(env_name: str, workers: int) -> InProcessPool | ProcessPool:
    return InProcessPool(env_name) if workers == 1 else ProcessPool(env_name, workers)
