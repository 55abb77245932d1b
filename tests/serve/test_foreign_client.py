"""A robot written from docs/wire-format.md alone: frames with struct and json, arrays with numpy, zenoh for the
transport, no fodmp code on its side. It decodes a plan's ``params`` on board as the document says ("Decoding
params on board") and matches the served ``pos`` and ``vel``; it also relies on the document's smaller promises
(times from dt, the seed echoed as null, arrays in any order, unknown keys ignored, integers strictly integers)."""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from serve_support import client_session, free_port, tiny_student

from fodmp_cli.artifacts import file_sha256
from fodmp_cli.runtime.policy import Policy
from fodmp_cli.serve.server import PolicyServer
from fodmp_cli.serve.zenoh_config import ZenohSettings

KEY = "foreign/policy"


# ---------------------------------------------------------------------------------------------- the client


def frame(header: dict[str, Any], arrays: list[tuple[str, np.ndarray]], extra: dict[str, Any] | None = None) -> bytes:
    data = [np.ascontiguousarray(a, dtype="<f4") for _, a in arrays]
    specs = [{"name": n, "shape": list(a.shape), **(extra or {})} for (n, _), a in zip(arrays, data, strict=True)]
    head = json.dumps({**header, "arrays": specs}).encode()
    return struct.pack("<4sHHI", b"FDMP", 1, 0, len(head)) + head + b"".join(a.tobytes() for a in data)


def parse(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    magic, version, _, n = struct.unpack_from("<4sHHI", data)
    assert magic == b"FDMP" and version == 1
    header, offset, arrays = json.loads(data[12 : 12 + n]), 12 + n, {}
    for spec in header["arrays"]:
        count = int(np.prod(spec["shape"]))
        arrays[spec["name"]] = np.frombuffer(data, "<f4", count, offset).reshape(spec["shape"])
        offset += 4 * count
    return header, arrays


def decode_on_board(info: dict[str, Any], params: np.ndarray, y0: np.ndarray, dy0: np.ndarray) -> tuple[Any, Any]:
    """The document's formula, in float64."""
    decoder = info["decoder"]
    offset = np.asarray(decoder["trajectory_normalizer"]["offset"])
    scale = np.asarray(decoder["trajectory_normalizer"]["scale"])
    basis = {name: np.asarray(values) for name, values in decoder["linear_basis"].items()}
    dof = info["dof"]
    k = decoder["num_params"] // dof
    y0n, dy0n = (y0 - offset) / scale, dy0 / scale
    pos = np.empty((decoder["steps"], dof))
    vel = np.empty_like(pos)
    for d in range(dof):
        w = params[d * k : (d + 1) * k].astype(np.float64)
        pos[:, d] = scale[d] * (basis["pos_w"] @ w + basis["pos_y0"] * y0n[d] + basis["pos_dy0"] * dy0n[d]) + offset[d]
        vel[:, d] = scale[d] * (basis["vel_w"] @ w + basis["vel_y0"] * y0n[d] + basis["vel_dy0"] * dy0n[d])
    return pos, vel


# ---------------------------------------------------------------------------------------------- the node


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    student: Path = tiny_student(tmp_path_factory)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = PolicyServer(
        Policy.from_file(student), student, file_sha256(student), ZenohSettings("peer", (endpoint,)), key=KEY
    )
    with server, client_session(endpoint) as client:
        yield client


def ask(session: Any, payload: bytes) -> tuple[str, dict[str, Any], dict[str, np.ndarray]]:
    replies = list(session.get(f"{KEY}/plan", payload=payload, timeout=5.0))
    assert len(replies) == 1
    reply = replies[0]
    kind, body = ("ok", reply.ok.payload.to_bytes()) if reply.ok is not None else ("err", reply.err.payload.to_bytes())
    return (kind, *parse(body))


@pytest.fixture(scope="module")
def info(session: Any) -> dict[str, Any]:
    return json.loads(next(iter(session.get(f"{KEY}/info", timeout=5.0))).ok.payload.to_bytes())


def request_arrays(info: dict[str, Any], seed: int) -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    (t_obs, o), d = info["obs_shape"], info["dof"]
    offset = np.asarray(info["decoder"]["trajectory_normalizer"]["offset"])
    return [
        ("obs", rng.normal(size=(t_obs, o))),
        ("y0", offset + rng.normal(size=d) * 0.05),
        ("dy0", rng.normal(size=d)),
    ]


def test_params_decoded_on_board_match_the_served_plan(session: Any, info: dict[str, Any]) -> None:
    assert info["decoder"]["params_space"] == "normalized" and info["decoder"]["linear_basis"] is not None
    for seed in range(3):
        arrays = request_arrays(info, seed)
        kind, header, reply = ask(session, frame({"type": "plan_request", "request_id": seed, "client_time": 1.0},
                                                 arrays))  # fmt: skip
        assert kind == "ok" and header["type"] == "plan", header
        y0, dy0 = (np.asarray(a, np.float32).astype(np.float64) for _, a in arrays[1:])
        pos, vel = decode_on_board(info, reply["params"], y0, dy0)
        size = float(np.abs(reply["pos"]).max()) + 1.0
        np.testing.assert_allclose(pos, reply["pos"], atol=1e-5 * size)
        np.testing.assert_allclose(vel, reply["vel"], atol=1e-4 * (float(np.abs(reply["vel"]).max()) + 1.0))


def test_times_start_at_dt_and_a_missing_seed_is_echoed_as_null(session: Any, info: dict[str, Any]) -> None:
    kind, header, reply = ask(session, frame({"type": "plan_request", "request_id": "r", "client_time": 2.5},
                                             request_arrays(info, 7)))  # fmt: skip
    assert kind == "ok" and header["seed"] is None and header["client_time"] == 2.5
    steps, dt = info["horizon"]["pred"], info["control_dt"]
    np.testing.assert_allclose(reply["times"], dt * np.arange(1, steps + 1), rtol=1e-6)
    assert header["compute_ms"] > 0


def test_array_order_and_unknown_keys_do_not_matter(session: Any, info: dict[str, Any]) -> None:
    arrays = request_arrays(info, 3)
    header = {"type": "plan_request", "request_id": 1, "client_time": 0.0, "seed": 11, "robot": {"arm": "left"}}
    _, _, in_order = ask(session, frame(header, arrays))
    kind, _, reordered = ask(session, frame(header, arrays[::-1], extra={"unit": "m"}))
    assert kind == "ok"
    np.testing.assert_array_equal(in_order["pos"], reordered["pos"])  # the same seed: the same plan


@pytest.mark.parametrize(
    ("change", "code"),
    [({"seed": 7.0}, "bad_header"), ({"request_id": 1.0}, "bad_header"), ({"type": None}, "bad_type")],
)
def test_integers_must_be_integers_and_type_is_required(
    session: Any, info: dict[str, Any], change: dict[str, Any], code: str
) -> None:
    header = {"type": "plan_request", "request_id": 1, "client_time": 0.0, **change}
    kind, reply, _ = ask(session, frame({k: v for k, v in header.items() if v is not None}, request_arrays(info, 0)))
    assert kind == "err" and reply["code"] == code
