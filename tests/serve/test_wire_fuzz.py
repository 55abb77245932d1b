"""Frames built to break the reader: bounds checked before parsing (nesting, number sizes), every failure of one
request becoming that request's error reply, plans that are not finite refused, and a fuzz of random and mutated
frames (bounded in count and time) through the request handler and through a live node on loopback."""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from serve_support import client_session, free_port, get_all, tiny_student
from test_wire_format import DOF, OBS_DIM, OBS_STEPS, FakePolicy, raw_frame, request

from fodmp_cli.artifacts import file_sha256
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.serve import wire
from fodmp_cli.serve.server import PlanService, PolicyServer, ServeLog, answer
from fodmp_cli.serve.zenoh_config import ZenohSettings

#: fuzz bounds: at most this many frames, and never longer than this many seconds, per fuzz test
FUZZ_FRAMES = 3000
FUZZ_SECONDS = 8.0
NETWORK_FUZZ_FRAMES = 150

SPECS = (
    f'[{{"name":"obs","shape":[{OBS_STEPS},{OBS_DIM}]}},{{"name":"y0","shape":[{DOF}]}},'
    f'{{"name":"dy0","shape":[{DOF}]}}]'
)
ZEROS = b"\x00" * 4 * (OBS_STEPS * OBS_DIM + 2 * DOF)


def with_header(text: str) -> bytes:
    return raw_frame(text.encode()) + ZEROS


BOUNDS: list[tuple[str, bytes, str]] = [
    # Unclosed, so they fit the 64 KiB header limit: the parser would recurse before it found the syntax error.
    ("60000 nested lists", with_header('{"x":' + "[" * 60000), "bad_header"),
    ("12000 nested objects", with_header('{"x":' + '{"a":' * 12000), "bad_header"),
    (
        "5000-digit request id",
        with_header(f'{{"type":"plan_request","request_id":{"9" * 5000},"client_time":1,"arrays":{SPECS}}}'),
        "bad_header",
    ),
    (
        "5000-digit seed",
        with_header(f'{{"type":"plan_request","request_id":1,"client_time":1,"seed":{"7" * 5000},"arrays":{SPECS}}}'),
        "bad_header",
    ),
    (
        "5000-digit fraction",
        with_header(f'{{"type":"plan_request","request_id":1,"client_time":0.{"1" * 5000},"arrays":{SPECS}}}'),
        "bad_header",
    ),
    (
        "1e400 client time",
        with_header(f'{{"type":"plan_request","request_id":1,"client_time":1e400,"arrays":{SPECS}}}'),
        "non_finite",
    ),
    (
        "integral float seed",
        with_header(f'{{"type":"plan_request","request_id":1,"client_time":1,"seed":7.0,"arrays":{SPECS}}}'),
        "bad_header",
    ),
]


@pytest.mark.parametrize(("label", "payload", "code"), BOUNDS, ids=[b[0] for b in BOUNDS])
def test_headers_past_the_bounds_get_an_error_reply(label: str, payload: bytes, code: str) -> None:
    service = PlanService(FakePolicy(), "m")
    ok, data, got = service.handle(payload, 0.0)
    reply = wire.decode_reply(data)
    assert not ok and got == code and isinstance(reply, wire.ErrorReply) and reply.code == code, (label, reply)
    assert service.handle(wire.encode_plan_request(request()), 0.0)[0]


def test_brackets_inside_strings_and_deep_but_allowed_nesting_are_accepted() -> None:
    header = {"type": "plan_request", "request_id": "[[[", "client_time": 1.0, "note": "[{" * 20000}
    nested: Any = 1
    for _ in range(wire.MAX_HEADER_DEPTH - 1):  # inside the header object: the deepest nesting allowed
        nested = [nested]
    data = wire.encode_frame(
        {**header, "deep": nested}, [("obs", request().obs), ("y0", request().y0), ("dy0", request().dy0)]
    )
    assert wire.header_depth(data[12 : 12 + struct.unpack_from("<I", data, 8)[0]]) == wire.MAX_HEADER_DEPTH
    ok, frame, _ = PlanService(FakePolicy(), "m").handle(data, 0.0)
    assert ok, wire.decode_reply(frame)


def test_a_version_other_than_one_is_refused_naming_both_versions() -> None:
    _, data, code = PlanService(FakePolicy(), "m").handle(raw_frame(b"{}", version=7), 0.0)
    reply = wire.decode_reply(data)
    assert code == "unsupported_version" and isinstance(reply, wire.ErrorReply)
    assert "7" in reply.message and str(wire.WIRE_VERSION) in reply.message


class OverflowingPolicy(FakePolicy):
    """Plans NaN once the observations are near float32's limit, as a real network overflows."""

    def plan_batch(self, obs: np.ndarray, y0: np.ndarray, dy0: np.ndarray) -> tuple[np.ndarray, ...]:
        with np.errstate(over="ignore"):
            params, pos, vel = super().plan_batch(obs, y0, dy0)
        if np.abs(obs).max() > 1e38:
            pos = np.full_like(pos, np.nan)
        return params, pos, vel


def test_a_plan_that_is_not_finite_is_an_error_never_ok() -> None:
    service = PlanService(OverflowingPolicy(), "m")
    huge = request(obs=np.full((OBS_STEPS, OBS_DIM), 3e38, np.float32), request_id="big")
    ok, data, code = service.handle(wire.encode_plan_request(huge), 0.0)
    reply = wire.decode_reply(data)
    assert not ok and code == "non_finite_plan" and isinstance(reply, wire.ErrorReply)
    assert reply.request_id == "big" and "pos" in reply.message
    assert service.handle(wire.encode_plan_request(request()), 0.0)[0]


class ExplodingPolicy(FakePolicy):
    def __init__(self, error: BaseException) -> None:
        super().__init__()
        self.error = error

    def plan_batch(self, obs: np.ndarray, y0: np.ndarray, dy0: np.ndarray) -> tuple[np.ndarray, ...]:
        raise self.error


@pytest.mark.parametrize("error", [RecursionError("deep"), ValueError("odd"), MemoryError(), KeyError("k")])
def test_any_exception_while_planning_is_that_requests_internal_error(error: BaseException) -> None:
    ok, data, code = PlanService(ExplodingPolicy(error), "m").handle(wire.encode_plan_request(request()), 0.0)
    reply = wire.decode_reply(data)
    assert not ok and code == "internal" and isinstance(reply, wire.ErrorReply) and reply.request_id == 7
    assert type(error).__name__ in reply.message


def test_an_exception_while_reading_a_request_is_an_internal_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_: Any, **__: Any) -> Any:
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(wire, "decode_plan_request", broken)
    ok, data, code = PlanService(FakePolicy(), "m").handle(wire.encode_plan_request(request()), 0.0)
    reply = wire.decode_reply(data)
    assert not ok and code == "internal" and isinstance(reply, wire.ErrorReply)
    assert "reading the request failed: RecursionError" in reply.message and reply.request_id is None


def mutations(rng: np.random.Generator, good: bytes) -> Iterator[bytes]:
    """Random frames, and good ones with bytes flipped, inserted, cut or their header fields rewritten."""
    header_len = struct.unpack_from("<I", good, 8)[0]
    header = json.loads(good[12 : 12 + header_len])
    values: list[Any] = [None, True, -1, 2**53, 1.5, "x" * 200, [], {}, [[1]], "NaN", 1e308, -0.0]
    while True:
        kind = rng.integers(7)
        if kind == 0:
            yield rng.bytes(int(rng.integers(0, 200)))
        elif kind == 1:
            yield b"FDMP" + rng.bytes(int(rng.integers(0, 300)))
        elif kind == 2:
            data = bytearray(good)
            for _ in range(int(rng.integers(1, 8))):
                data[int(rng.integers(len(data)))] = int(rng.integers(256))
            yield bytes(data)
        elif kind == 3:
            cut = int(rng.integers(len(good)))
            yield good[:cut] + rng.bytes(int(rng.integers(0, 16))) + good[cut + int(rng.integers(0, 16)) :]
        elif kind == 4:
            mutated = dict(header)
            key = str(rng.choice(["type", "request_id", "client_time", "seed", "arrays", "extra"]))
            mutated[key] = values[int(rng.integers(len(values)))]
            head = json.dumps(mutated).encode()
            yield struct.pack("<4sHHI", b"FDMP", 1, 0, len(head)) + head + good[12 + header_len :]
        elif kind == 5:
            specs = [dict(s) for s in header["arrays"]]
            spec = specs[int(rng.integers(len(specs)))]
            spec["shape"] = [int(d) for d in rng.integers(-2, 50, size=int(rng.integers(0, 6)))]
            head = json.dumps({**header, "arrays": specs}).encode()
            yield struct.pack("<4sHHI", b"FDMP", 1, 0, len(head)) + head + good[12 + header_len :]
        else:
            data = bytearray(good)
            struct.pack_into("<HHI", data, 4, *(int(x) for x in rng.integers(0, [4, 3, 2**32])))
            yield bytes(data)


def test_fuzzed_frames_each_get_one_reply_and_the_service_keeps_planning() -> None:
    service = PlanService(FakePolicy(), "m")
    good = wire.encode_plan_request(request(seed=3))
    rng = np.random.default_rng(2028)
    codes: dict[str, int] = {}
    deadline = time.monotonic() + FUZZ_SECONDS
    tried = 0
    for payload in mutations(rng, good):
        if tried >= FUZZ_FRAMES or time.monotonic() > deadline:
            break
        tried += 1
        ok, data, code = service.handle(payload, 0.0)  # never raises
        reply = wire.decode_reply(data)
        if ok:
            assert isinstance(reply, wire.PlanReply) and np.isfinite(reply.pos).all()
        else:
            assert isinstance(reply, wire.ErrorReply) and reply.code == code and code in wire.ERROR_CODES
        codes[code or "plan"] = codes.get(code or "plan", 0) + 1
        if tried % 100 == 0:
            assert service.handle(good, 0.0)[0], "a good request failed in the middle of the fuzz"
    assert tried >= 200 and len(codes) >= 5, codes
    assert "internal" not in codes, codes  # every malformed frame has a code of its own


@pytest.fixture(scope="module")
def student(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_student(tmp_path_factory)


def test_a_live_node_answers_every_fuzzed_frame_and_keeps_serving(student: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    policy = Policy.from_file(student, seed=0)
    settings = ZenohSettings("peer", (endpoint,))
    lines: list[str] = []
    key = "fuzz/policy"
    obs = np.zeros((policy.obs_steps, policy.obs_dim), np.float32)
    state = np.zeros(policy.dof, np.float32)
    good = wire.encode_plan_request(wire.PlanRequest("good", 0.0, obs, state, state, seed=1))
    payloads = [
        *(payload for _, payload, _ in BOUNDS),
        wire.encode_plan_request(wire.PlanRequest(5, 0.0, np.full_like(obs, 3e38), state, state)),
    ]
    rng = np.random.default_rng(7)
    fuzzed = mutations(rng, good)
    payloads += [next(fuzzed) for _ in range(NETWORK_FUZZ_FRAMES)]
    with PolicyServer(policy, student, file_sha256(student), settings, key=key, log=lines.append) as server:
        with client_session(endpoint) as session:
            for i, payload in enumerate(payloads):
                replies = get_all(session, f"{key}/plan", payload, timeout=5.0)
                assert len(replies) == 1 and replies[0][1].startswith(wire.MAGIC), (i, replies)
                reply = wire.decode_reply(replies[0][1])
                if isinstance(reply, wire.PlanReply):
                    assert np.isfinite(reply.pos).all() and np.isfinite(reply.params).all()
            assert server.is_alive(), lines
            final = get_all(session, f"{key}/plan", good)
            assert [kind for kind, _ in final] == ["ok"]
        assert server.log.requests == len(payloads) + 1
    assert not any("plan worker stopped" in line for line in lines), lines


class FailingQuery:
    """A zenoh query whose reply cannot be sent (the robot is gone)."""

    payload = wire.encode_plan_request(request())
    dropped = False

    def reply(self, *_: Any) -> None:
        raise RuntimeError("session closed")

    reply_err = reply

    def drop(self) -> None:
        self.dropped = True


def test_a_reply_that_cannot_be_sent_is_logged_and_the_worker_goes_on() -> None:
    lines: list[str] = []
    service = PlanService(FakePolicy(), "m")
    log = ServeLog(1000, lines.append)
    query = FailingQuery()
    answer(query, service, log, "k/plan", lines.append)
    assert query.dropped and lines == ["fodmp serve: could not send a reply: session closed"]
    assert log.summary() == {"requests": 1, "plans": 1, "errors": {}}
