"""Helpers for the serving tests: one tiny trained student per test process, free ports, zenoh sessions.

Not a conftest (``tests/conftest.py`` is imported by name elsewhere, and a second ``conftest`` module would
shadow it); test modules import these functions and wrap them in their own fixtures.
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
RECIPE = REPO / "recipes" / "metaworld-reach-tiny.yaml"
_BUILT: dict[str, Path] = {}
_LOCK = threading.Lock()

BUILD_SCRIPT = """
import sys
from fodmp_cli.cli import main
recipe = sys.argv[1]
for args in (
    ["collect", recipe],
    ["train-teacher", recipe, "--set", "teacher.steps=10"],
    ["distill", recipe, "--set", "distill.steps=10"],
):
    code = main([*args, "--quiet"])
    if code:
        sys.exit(code)
"""


def tiny_student(factory: pytest.TempPathFactory) -> Path:
    """``policy.safetensors`` of a barely trained MetaWorld reach student (built once per process, ~20 s)."""
    with _LOCK:
        if "student" not in _BUILT:
            root = factory.mktemp("serve-tiny")
            # One subprocess for the three stages: one interpreter start, and the stages' global state
            # (torch threads, RNGs) stays out of the test process.
            subprocess.run([sys.executable, "-c", BUILD_SCRIPT, str(RECIPE)], cwd=root, check=True, timeout=300)
            _BUILT["student"] = root / "runs" / "metaworld-reach-tiny" / "student" / "policy.safetensors"
        return _BUILT["student"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def client_config(endpoint: str, **extra: str) -> Any:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", f'["{endpoint}"]')
    for key, value in extra.items():
        config.insert_json5(key.replace("__", "/"), value)
    return config


@contextlib.contextmanager
def client_session(endpoint: str, **extra: str) -> Iterator[Any]:
    import zenoh

    session = zenoh.open(client_config(endpoint, **extra))
    try:
        yield session
    finally:
        session.close()


def get_all(session: Any, key: str, payload: bytes | None = None, timeout: float = 2.0) -> list[tuple[str, bytes]]:
    """Every reply to one query as ``("ok"|"err", bytes)``."""
    out = []
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            out.append(("ok", reply.ok.payload.to_bytes()))
        else:
            out.append(("err", reply.err.payload.to_bytes()))
    return out


def wait_for(predicate: Any, timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


class ServeProcess:
    """``fodmp serve`` in a subprocess; :meth:`wait_ready` waits for its 'listening on' line on stderr."""

    def __init__(self, model: Path, port: int, *extra: str) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port}"
        cmd = [sys.executable, "-m", "fodmp_cli", "serve", str(model), "--zenoh", "--listen", self.endpoint, *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr_lines: list[str] = []
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr_lines.append(line)
            if "listening on" in line:
                self._ready.set()

    def wait_ready(self, timeout: float = 60.0) -> None:
        if not self._ready.wait(timeout):
            self.stop()
            raise AssertionError(f"fodmp serve did not start: {''.join(self.stderr_lines)[-2000:]}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self._reader.join(timeout=5)
