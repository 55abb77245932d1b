"""The policy node on zenoh (in this process, loopback, explicit port, multicast off): info, liveliness,
plans equal to local planning, a flood of bad requests, and several clients at once."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from serve_support import client_session, free_port, get_all, tiny_student, wait_for

from fodmp_cli.artifacts import file_sha256
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.serve import wire
from fodmp_cli.serve.server import PolicyServer
from fodmp_cli.serve.zenoh_config import ZenohSettings

KEY = "test/server"


@pytest.fixture(scope="module")
def student(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_student(tmp_path_factory)


@pytest.fixture(scope="module")
def served(student: Path) -> Iterator[tuple[PolicyServer, str, list[str]]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    lines: list[str] = []
    server = PolicyServer(
        Policy.from_file(student, seed=0),
        student,
        file_sha256(student),
        ZenohSettings("peer", (endpoint,)),
        key=KEY,
        log_every=50,
        log=lines.append,
    )
    with server:
        yield server, endpoint, lines


@pytest.fixture(scope="module")
def client(served: tuple[PolicyServer, str, list[str]]) -> Iterator[Any]:
    with client_session(served[1]) as session:
        yield session


def good_request(policy: Policy, request_id: int | str, seed: int | None = None) -> wire.PlanRequest:
    rng = np.random.default_rng(abs(hash(request_id)) % 2**32)
    return wire.PlanRequest(
        request_id,
        123.0,
        rng.normal(size=(policy.obs_steps, policy.obs_dim)).astype(np.float32),
        rng.normal(size=policy.dof).astype(np.float32),
        rng.normal(size=policy.dof).astype(np.float32),
        seed,
    )


def ask(session: Any, request: wire.PlanRequest) -> wire.PlanReply | wire.ErrorReply:
    replies = get_all(session, f"{KEY}/plan", wire.encode_plan_request(request))
    assert len(replies) == 1, replies
    return wire.decode_reply(replies[0][1])


def test_info_answers_the_model_metadata(
    served: tuple[PolicyServer, str, list[str]], client: Any, student: Path
) -> None:
    replies = get_all(client, f"{KEY}/info")
    assert [kind for kind, _ in replies] == ["ok"]
    info = json.loads(replies[0][1])
    assert info["wire_version"] == wire.WIRE_VERSION and info["key"] == KEY
    assert info["model_sha256"] == file_sha256(student)
    assert info["env"]["name"] == "metaworld" and info["env"]["config"]["task"] == "reach-v3"
    assert info["obs_shape"] == [2, 39] and info["dof"] == 4 and info["horizon"] == {"obs": 2, "pred": 16, "act": 8}
    assert info["metadata"]["kind"] == "student"


def test_liveliness_token_is_declared(served: tuple[PolicyServer, str, list[str]], client: Any) -> None:
    tokens = [str(reply.ok.key_expr) for reply in client.liveliness().get(f"{KEY}/alive", timeout=2.0) if reply.ok]
    assert tokens == [f"{KEY}/alive"]


def test_a_seeded_plan_equals_planning_locally(
    served: tuple[PolicyServer, str, list[str]], client: Any, student: Path
) -> None:
    local = Policy.from_file(student)
    request = good_request(local, "local-check", seed=99)
    reply = ask(client, request)
    assert isinstance(reply, wire.PlanReply), reply
    local.reseed(99)
    params, pos, vel = local.plan_batch(request.obs[None].copy(), request.y0[None].copy(), request.dy0[None].copy())
    np.testing.assert_array_equal(reply.params, params[0])
    np.testing.assert_array_equal(reply.pos, pos[0].astype(np.float32))
    np.testing.assert_array_equal(reply.vel, vel[0].astype(np.float32))
    np.testing.assert_allclose(reply.times, local.times, rtol=1e-6)
    assert reply.request_id == "local-check" and reply.client_time == 123.0 and reply.seed == 99
    assert reply.model_sha256 == file_sha256(student) and reply.compute_ms > 0
    assert reply.server_received <= reply.server_sent


def test_a_flood_of_bad_requests_is_answered_and_the_server_keeps_serving(
    served: tuple[PolicyServer, str, list[str]], client: Any
) -> None:
    server, _, lines = served
    good = wire.encode_plan_request(good_request(server.service.policy, 0))
    bad = [
        b"",
        b"\x80\x04pickle",
        good[:-8],
        good.replace(b'"plan_request"', b'"plan_requesX"'),
        good + b"\x00" * (1 << 20),
        wire.encode_plan_request(wire.PlanRequest(1, 0.0, np.full((2, 39), np.nan), np.zeros(4), np.zeros(4))),
        wire.encode_plan_request(wire.PlanRequest(2, 0.0, np.zeros((2, 38)), np.zeros(4), np.zeros(4))),
    ]
    count = 200
    results: list[list[tuple[str, bytes]]] = [[] for _ in range(count)]
    done = threading.Semaphore(0)
    errors_before = sum(server.log.errors.values())
    for i in range(count):  # all in flight at once: the server queues and answers each

        def on_reply(reply: Any, slot: list[tuple[str, bytes]] = results[i]) -> None:
            slot.append(("ok", reply.ok.payload.to_bytes()) if reply.ok else ("err", reply.err.payload.to_bytes()))

        handler = zenoh.handlers.Callback(on_reply, done.release)
        client.get(f"{KEY}/plan", handler, payload=bad[i % len(bad)] or None, timeout=10)
    for _ in range(count):
        assert done.acquire(timeout=30)
    codes = []
    for slot in results:
        assert len(slot) == 1 and slot[0][0] == "err", slot
        reply = wire.decode_reply(slot[0][1])
        assert isinstance(reply, wire.ErrorReply)
        codes.append(reply.code)
    assert set(codes) == {"bad_frame", "bad_type", "too_large", "non_finite", "bad_shape"}
    # The worker counts a request after its reply went out (logging stays off the latency path).
    assert wait_for(lambda: sum(server.log.errors.values()) - errors_before == count, 5)
    assert len([line for line in lines if "error" in line]) <= 30  # logged per code, not per request
    assert isinstance(ask(client, good_request(server.service.policy, "after-flood")), wire.PlanReply)
    assert server.is_alive()


def test_several_clients_at_once_each_get_their_own_plans(
    served: tuple[PolicyServer, str, list[str]], student: Path
) -> None:
    server, endpoint, _ = served
    policy = server.service.policy
    failures: list[str] = []

    def robot(name: str) -> None:
        try:
            with client_session(endpoint) as session:
                for i in range(15):
                    request = good_request(policy, f"{name}-{i}", seed=i)
                    reply = ask(session, request)
                    if not isinstance(reply, wire.PlanReply) or reply.request_id != request.request_id:
                        failures.append(f"{name}: {reply}")
        except Exception as exc:  # surfaced below; a thread's exception would otherwise vanish
            failures.append(f"{name}: {exc!r}")

    threads = [threading.Thread(target=robot, args=(f"robot{k}",)) for k in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert not failures and not any(t.is_alive() for t in threads)
