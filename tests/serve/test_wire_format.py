"""The wire format and the transport-free request handler: every malformed-request class gets an error
frame naming it, the handler never raises, and a good request after bad ones still plans."""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np
import pytest
import torch

from fodmp_cli.serve import wire
from fodmp_cli.serve.server import PlanService

OBS_STEPS, OBS_DIM, DOF, PRED = 2, 5, 3, 4


class FakePolicy:
    """Stands in for a Policy: plans ``pos = y0 + t * (obs mean + noise)`` so replies are checkable."""

    obs_steps, obs_dim, dof, pred_steps = OBS_STEPS, OBS_DIM, DOF, PRED

    def __init__(self, fail: bool = False) -> None:
        self.times = 0.1 * np.arange(1, PRED + 1)
        self.generator = torch.Generator().manual_seed(0)
        self.fail = fail
        self.calls: list[np.ndarray] = []

    def plan_batch(self, obs: np.ndarray, y0: np.ndarray, dy0: np.ndarray) -> tuple[np.ndarray, ...]:
        if self.fail:
            raise RuntimeError("model exploded")
        self.calls.append(obs.copy())
        noise = torch.randn(1, generator=self.generator).item()
        rate = obs.mean() + noise
        pos = y0[:, None, :] + self.times[None, :, None] * rate
        vel = np.broadcast_to(dy0[:, None, :], pos.shape).copy()
        return np.full((1, 7), noise, np.float32), pos.astype(np.float64), vel.astype(np.float64)


def request(**overrides: Any) -> wire.PlanRequest:
    fields: dict[str, Any] = dict(
        request_id=7,
        client_time=1234.5,
        obs=np.arange(OBS_STEPS * OBS_DIM, dtype=np.float32).reshape(OBS_STEPS, OBS_DIM),
        y0=np.array([0.1, 0.2, 0.3], np.float32),
        dy0=np.array([1.0, -1.0, 0.5], np.float32),
        seed=None,
    )
    fields.update(overrides)
    return wire.PlanRequest(**fields)


def frame(header: dict[str, Any], arrays: list[tuple[str, np.ndarray]] | None = None) -> bytes:
    default = request()
    arrays = arrays if arrays is not None else [("obs", default.obs), ("y0", default.y0), ("dy0", default.dy0)]
    return wire.encode_frame(header, arrays)


def raw_frame(header_bytes: bytes, version: int = 1, reserved: int = 0, magic: bytes = b"FDMP") -> bytes:
    return struct.pack("<4sHHI", magic, version, reserved, len(header_bytes)) + header_bytes


GOOD_HEADER = {"type": "plan_request", "request_id": 7, "client_time": 1.0}
OBS, STATE = np.zeros((OBS_STEPS, OBS_DIM)), np.zeros(DOF)


def with_arrays(obs: np.ndarray = OBS, y0: np.ndarray = STATE, dy0: np.ndarray = STATE) -> bytes:
    return frame(GOOD_HEADER, [("obs", obs), ("y0", y0), ("dy0", dy0)])


def test_request_round_trip_keeps_every_field_and_array() -> None:
    sent = request(request_id="robot-1/42", seed=2**53 - 1)
    data = wire.encode_plan_request(sent)
    assert data[:4] == b"FDMP" and struct.unpack_from("<H", data, 4)[0] == 1
    header_len = struct.unpack_from("<I", data, 8)[0]
    assert (12 + header_len) % 8 == 0  # arrays start aligned
    got = wire.decode_plan_request(data)
    assert got.request_id == sent.request_id and got.client_time == sent.client_time and got.seed == sent.seed
    for name in ("obs", "y0", "dy0"):
        np.testing.assert_array_equal(getattr(got, name), getattr(sent, name))
        assert getattr(got, name).dtype == np.float32


def test_arrays_are_little_endian_float32_in_header_order() -> None:
    data = wire.encode_frame({"type": "x"}, [("a", np.array([1.5, -2.0])), ("b", np.array([[3.0]]))])
    header_len = struct.unpack_from("<I", data, 8)[0]
    header = json.loads(data[12 : 12 + header_len])
    assert header["arrays"] == [{"name": "a", "shape": [2]}, {"name": "b", "shape": [1, 1]}]
    assert struct.unpack_from("<3f", data, 12 + header_len) == (1.5, -2.0, 3.0)


def test_plan_reply_answers_with_plan_times_and_timestamps() -> None:
    policy = FakePolicy()
    service = PlanService(policy, "abc123")
    ok, data, code = service.handle(wire.encode_plan_request(request()), received=100.0)
    assert ok and code is None
    reply = wire.decode_reply(data)
    assert isinstance(reply, wire.PlanReply)
    assert reply.request_id == 7 and reply.client_time == 1234.5 and reply.model_sha256 == "abc123"
    assert reply.server_received == 100.0 and reply.server_sent >= reply.server_received and reply.compute_ms >= 0
    assert reply.pos.shape == (PRED, DOF) and reply.vel.shape == (PRED, DOF) and reply.params.shape == (7,)
    np.testing.assert_allclose(reply.times, policy.times, rtol=1e-6)
    np.testing.assert_array_equal(policy.calls[-1][0], request().obs)


def test_seeded_requests_plan_the_same_whatever_came_before() -> None:
    service = PlanService(FakePolicy(), "m")

    def params(req: wire.PlanRequest) -> np.ndarray:
        ok, data, _ = service.handle(wire.encode_plan_request(req), 0.0)
        assert ok
        reply = wire.decode_reply(data)
        assert isinstance(reply, wire.PlanReply)
        return reply.params

    first = params(request(seed=5))
    params(request())  # an unseeded request in between draws from the server's own stream
    params(request(seed=6))
    np.testing.assert_array_equal(params(request(seed=5)), first)
    assert not np.array_equal(params(request()), params(request()))


BAD_REQUESTS: list[tuple[str, bytes, str, Any]] = [
    ("empty", b"", "bad_frame", None),
    ("short prefix", b"FDMP\x01", "bad_frame", None),
    ("wrong magic", raw_frame(b"{}", magic=b"JUNK"), "bad_frame", None),
    ("pickle", b"\x80\x04\x95\x0b\x00\x00\x00\x00\x00\x00\x00\x8c\x05hello\x94.", "bad_frame", None),
    ("future version", raw_frame(json.dumps(GOOD_HEADER).encode(), version=2), "unsupported_version", None),
    ("reserved bits", raw_frame(b'{"arrays":[]}', reserved=1), "bad_frame", None),
    ("header longer than frame", struct.pack("<4sHHI", b"FDMP", 1, 0, 500) + b"{}", "bad_frame", None),
    ("header not json", raw_frame(b"{not json"), "bad_header", None),
    ("header not utf-8", raw_frame(b'{"a": "\xff\xfe"}'), "bad_header", None),
    ("header a list", raw_frame(b"[1, 2]"), "bad_header", None),
    ("NaN in header", raw_frame(b'{"type": "plan_request", "client_time": NaN, "arrays": []}'), "non_finite", None),
    ("arrays missing", raw_frame(json.dumps(GOOD_HEADER).encode()), "bad_header", 7),
    ("array spec mistyped", raw_frame(b'{"request_id": 7, "arrays": [{"name": 1}]}'), "bad_header", 7),
    ("negative dim", raw_frame(b'{"arrays": [{"name": "obs", "shape": [-1]}]}'), "bad_header", None),
    ("array twice", frame(GOOD_HEADER, [("y0", np.zeros(3)), ("y0", np.zeros(3))]), "bad_header", 7),
    ("too few bytes", frame(GOOD_HEADER)[:-4], "bad_frame", 7),
    ("trailing bytes", frame(GOOD_HEADER) + b"\x00" * 4, "bad_frame", 7),
    ("huge declared shape", raw_frame(b'{"arrays": [{"name": "obs", "shape": [99999, 99999]}]}'), "bad_frame", None),
    ("wrong type", frame({**GOOD_HEADER, "type": "plan"}), "bad_type", 7),
    ("no type", frame({"request_id": 7, "client_time": 1.0}), "bad_type", 7),
    ("no request id", frame({"type": "plan_request", "client_time": 1.0}), "bad_header", None),
    ("float request id", frame({**GOOD_HEADER, "request_id": 1.5}), "bad_header", None),
    ("request id too long", frame({**GOOD_HEADER, "request_id": "x" * 200}), "bad_header", None),
    ("no client time", frame({"type": "plan_request", "request_id": 7}), "bad_header", 7),
    ("client time a string", frame({**GOOD_HEADER, "client_time": "now"}), "bad_header", 7),
    ("negative seed", frame({**GOOD_HEADER, "seed": -1}), "bad_header", 7),
    ("missing dy0", frame(GOOD_HEADER, [("obs", OBS), ("y0", STATE)]), "bad_shape", 7),
    ("extra array", frame(GOOD_HEADER, [("obs", OBS), ("y0", STATE), ("dy0", STATE), ("z", STATE)]), "bad_shape", 7),
    ("obs 1-D", with_arrays(obs=np.zeros(10)), "bad_shape", 7),
    ("dy0 length", with_arrays(dy0=np.zeros(DOF - 1)), "bad_shape", 7),
    ("obs window length", with_arrays(obs=np.zeros((OBS_STEPS + 1, OBS_DIM))), "bad_shape", 7),
    ("obs width", with_arrays(obs=np.zeros((OBS_STEPS, OBS_DIM + 4))), "bad_shape", 7),
    ("dof", with_arrays(y0=np.zeros(DOF + 1), dy0=np.zeros(DOF + 1)), "bad_shape", 7),
    ("NaN obs", with_arrays(obs=np.full((OBS_STEPS, OBS_DIM), np.nan)), "non_finite", 7),
    ("Inf dy0", with_arrays(dy0=np.array([0.0, np.inf, 0.0])), "non_finite", 7),
    ("too large", frame(GOOD_HEADER) + b"\x00" * (1 << 20), "too_large", None),
]


@pytest.mark.parametrize(("label", "payload", "code", "request_id"), BAD_REQUESTS, ids=[b[0] for b in BAD_REQUESTS])
def test_every_malformed_request_is_refused_with_its_reason(
    label: str, payload: bytes, code: str, request_id: Any
) -> None:
    service = PlanService(FakePolicy(), "m")
    ok, data, got_code = service.handle(payload, received=5.0)
    assert not ok and got_code == code, label
    reply = wire.decode_reply(data)
    assert isinstance(reply, wire.ErrorReply)
    assert reply.code == code and reply.message and reply.request_id == request_id
    assert reply.server_received == 5.0
    ok, _, _ = service.handle(wire.encode_plan_request(request()), 6.0)  # the service keeps serving
    assert ok


def test_a_failing_model_is_an_internal_error_not_a_crash() -> None:
    service = PlanService(FakePolicy(fail=True), "m")
    ok, data, code = service.handle(wire.encode_plan_request(request(request_id="r")), 0.0)
    reply = wire.decode_reply(data)
    assert not ok and code == "internal" and isinstance(reply, wire.ErrorReply)
    assert reply.request_id == "r" and "model exploded" in reply.message


def test_the_size_cap_is_the_servers_choice() -> None:
    payload = wire.encode_plan_request(request())
    ok, data, code = PlanService(FakePolicy(), "m", max_request_bytes=len(payload) - 1).handle(payload, 0.0)
    assert not ok and code == "too_large"
    assert str(len(payload) - 1) in wire.decode_reply(data).message


def test_decode_reply_refuses_what_is_not_a_plan_or_error() -> None:
    with pytest.raises(wire.WireError) as exc:
        wire.decode_reply(wire.encode_plan_request(request()))
    assert exc.value.code == "bad_type"
    with pytest.raises(wire.WireError):
        wire.decode_reply(b"Timeout")
    with pytest.raises(ValueError, match="unknown wire error code"):
        wire.encode_error("nope", "x")
