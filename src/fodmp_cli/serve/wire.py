"""The fodmp wire format, version 1: a small JSON header plus raw little-endian float32 arrays.

One frame::

    offset 0   4 bytes   magic b"FDMP"
    offset 4   u16 LE    wire version (1)
    offset 6   u16 LE    reserved, 0
    offset 8   u32 LE    header length H in bytes
    offset 12  H bytes   UTF-8 JSON object; "type" names the message, "arrays" lists [{"name", "shape"}]
    12 + H     ...       the arrays' float32 little-endian bytes, C order, back to back in "arrays" order

Three message types travel on ``<key>/plan``: ``plan_request`` (robot -> policy node), ``plan`` (the
reply) and ``error`` (sent with zenoh's ``reply_err``; every malformed request gets one, with a code and
a reason). docs/wire-format.md is the full specification, for clients in other languages. This module
needs numpy only (no torch, no zenoh): a robot-side client can import it alone. Nothing is pickled.
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

MAGIC = b"FDMP"
WIRE_VERSION = 1
PREFIX = struct.Struct("<4sHHI")
#: largest JSON header accepted (a plan request's header is ~200 bytes)
MAX_HEADER_BYTES = 64 * 1024
#: default cap on a whole request frame; a server may configure another
DEFAULT_MAX_REQUEST_BYTES = 1 << 20
#: no message of version 1 carries more arrays, or arrays of higher rank, than this
MAX_ARRAYS = 8
MAX_RANK = 4
#: request ids and seeds stay below 2**53 so every JSON implementation reads them exactly
MAX_JSON_INT = 2**53 - 1
MAX_REQUEST_ID_CHARS = 128
#: deepest nesting of arrays and objects a header may have (a plan request's is 4); checked before parsing, so a
#: header of 60,000 brackets is refused instead of exhausting the parser's recursion
MAX_HEADER_DEPTH = 32
#: longest number literal a header may hold (2^53 has 16 digits); a 5000-digit integer is refused before Python
#: converts it (which costs quadratic time, and raises past 4300 digits)
MAX_NUMBER_CHARS = 64
F32 = np.dtype("<f4")

#: error codes a policy node answers with, and what each means
ERROR_CODES: dict[str, str] = {
    "too_large": "the request frame is larger than the server's cap",
    "bad_frame": "not a fodmp frame: missing magic, truncated, wrong header length or array byte count",
    "unsupported_version": "the frame's wire version is not one the server speaks",
    "bad_header": "the JSON header is not valid JSON, not an object, or a field is missing or mistyped",
    "bad_type": "the message type is not plan_request",
    "bad_shape": "an array is missing, unexpected, or its shape does not match the model",
    "non_finite": "an array or the client timestamp contains NaN or Inf",
    "non_finite_plan": "the model planned NaN or Inf from this request (inputs far outside what it was trained on)",
    "internal": "the server failed on this request for a reason of its own; it keeps serving",
}


class WireError(ValueError):
    """A frame that cannot be accepted; ``code`` is one of :data:`ERROR_CODES`."""

    def __init__(self, code: str, message: str, request_id: int | str | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.request_id = request_id


@dataclass(frozen=True)
class Frame:
    header: dict[str, Any]
    arrays: dict[str, np.ndarray]


@dataclass(frozen=True)
class PlanRequest:
    """``obs[T_obs, O]``: the observation window, oldest first; ``y0, dy0[D]``: the decoder's initial state."""

    request_id: int | str
    client_time: float
    obs: np.ndarray
    y0: np.ndarray
    dy0: np.ndarray
    seed: int | None = None


@dataclass(frozen=True)
class PlanReply:
    """A plan: ``pos/vel[T, D]`` at ``times[T]`` seconds after the request's state, from ``params[P]``."""

    request_id: int | str
    client_time: float
    server_received: float
    server_sent: float
    compute_ms: float
    model_sha256: str
    seed: int | None
    params: np.ndarray
    times: np.ndarray
    pos: np.ndarray
    vel: np.ndarray


@dataclass(frozen=True)
class ErrorReply:
    code: str
    message: str
    request_id: int | str | None
    server_received: float | None = None
    server_sent: float | None = None


# ---------------------------------------------------------------------------------------------- frames


def encode_frame(header: Mapping[str, Any], arrays: Sequence[tuple[str, np.ndarray]] = ()) -> bytes:
    """One frame; ``header`` must not contain ``arrays`` (it is written from ``arrays``)."""
    data = [np.ascontiguousarray(array, dtype=F32) for _, array in arrays]
    specs = [{"name": name, "shape": list(array.shape)} for (name, _), array in zip(arrays, data, strict=True)]
    head = json.dumps({**header, "arrays": specs}, separators=(",", ":"), allow_nan=False).encode()
    # Spaces (valid trailing JSON whitespace) align the array data to 8 bytes for readers that map it in place.
    head += b" " * (-(PREFIX.size + len(head)) % 8)
    return b"".join([PREFIX.pack(MAGIC, WIRE_VERSION, 0, len(head)), head, *data])


def _reject_constant(name: str) -> Any:
    raise WireError("non_finite", f"header contains {name}; JSON numbers must be finite")


def _bounded_number(convert: Callable[[str], int | float]) -> Callable[[str], int | float]:
    def parse(text: str) -> int | float:
        if len(text) > MAX_NUMBER_CHARS:
            raise WireError(
                "bad_header", f"header holds a number of {len(text)} characters (at most {MAX_NUMBER_CHARS})"
            )
        return convert(text)

    return parse


_PARSE_INT, _PARSE_FLOAT = _bounded_number(int), _bounded_number(float)


# JSON strings (escapes included): brackets inside them do not nest
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def header_depth(raw: bytes) -> int:
    """The deepest nesting of arrays and objects in the JSON text ``raw`` (0 for a bare number or string)."""
    stripped = np.frombuffer(_JSON_STRING.sub(b'""', raw), dtype=np.uint8)
    steps = np.isin(stripped, (ord("["), ord("{"))).astype(np.int64) - np.isin(stripped, (ord("]"), ord("}")))
    return int(np.cumsum(steps).max(initial=0))


def _parse_header(raw: bytes) -> Any:
    # A header cannot nest deeper than it has brackets: the exact scan runs only for unusual headers.
    if raw.count(b"[") + raw.count(b"{") > MAX_HEADER_DEPTH and header_depth(raw) > MAX_HEADER_DEPTH:
        raise WireError("bad_header", f"header nests arrays or objects deeper than {MAX_HEADER_DEPTH} levels")
    try:
        return json.loads(
            raw.decode("utf-8"),
            parse_constant=_reject_constant,
            parse_int=_PARSE_INT,
            parse_float=_PARSE_FLOAT,
        )
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WireError("bad_header", f"header is not UTF-8 JSON ({exc})") from None


def decode_frame(data: bytes | bytearray | memoryview, max_bytes: int | None = None) -> Frame:
    """Parse and check a frame's structure (not what its message type requires); raises :class:`WireError`."""
    size = len(data)
    if max_bytes is not None and size > max_bytes:
        raise WireError("too_large", f"frame of {size} bytes exceeds the {max_bytes}-byte limit")
    if size < PREFIX.size:
        raise WireError("bad_frame", f"frame of {size} bytes is shorter than the {PREFIX.size}-byte prefix")
    magic, version, reserved, header_len = PREFIX.unpack_from(data)
    if magic != MAGIC:
        raise WireError("bad_frame", f"frame does not start with the magic {MAGIC!r} (got {bytes(magic)!r})")
    if version != WIRE_VERSION:
        raise WireError(
            "unsupported_version", f"wire version {version} is not supported (this side speaks {WIRE_VERSION})"
        )
    if reserved != 0:
        raise WireError("bad_frame", f"reserved prefix field is {reserved}, must be 0")
    if header_len > MAX_HEADER_BYTES or PREFIX.size + header_len > size:
        raise WireError(
            "bad_frame", f"header length {header_len} does not fit a {size}-byte frame (limit {MAX_HEADER_BYTES})"
        )
    header = _parse_header(bytes(data[PREFIX.size : PREFIX.size + header_len]))
    if not isinstance(header, dict):
        raise WireError("bad_header", f"header must be a JSON object, got {type(header).__name__}")
    specs = _array_specs(header)
    offset = PREFIX.size + header_len
    expected = offset + sum(4 * math.prod(shape) for _, shape in specs)
    if expected != size:
        raise WireError(
            "bad_frame",
            f"frame carries {size - offset} bytes of array data, its header declares {expected - offset}",
            _request_id_or_none(header),
        )
    arrays: dict[str, np.ndarray] = {}
    for name, shape in specs:
        count = math.prod(shape)
        arrays[name] = np.frombuffer(data, dtype=F32, count=count, offset=offset).reshape(shape)
        offset += 4 * count
    return Frame(header, arrays)


def _array_specs(header: dict[str, Any]) -> list[tuple[str, tuple[int, ...]]]:
    specs = header.get("arrays")
    rid = _request_id_or_none(header)
    if not isinstance(specs, list) or len(specs) > MAX_ARRAYS:
        raise WireError("bad_header", f"header 'arrays' must be a list of at most {MAX_ARRAYS} entries", rid)
    out: list[tuple[str, tuple[int, ...]]] = []
    for i, spec in enumerate(specs):
        name = spec.get("name") if isinstance(spec, dict) else None
        shape = spec.get("shape") if isinstance(spec, dict) else None
        if not isinstance(name, str) or not isinstance(shape, list) or len(shape) > MAX_RANK:
            raise WireError(
                "bad_header", f"arrays[{i}] must be {{'name': str, 'shape': [int, ...]}} of rank <= {MAX_RANK}", rid
            )
        if not all(type(d) is int and 0 <= d <= MAX_JSON_INT for d in shape):
            raise WireError("bad_header", f"arrays[{i}] ({name!r}) shape {shape} must hold non-negative integers", rid)
        if any(name == other for other, _ in out):
            raise WireError("bad_header", f"array {name!r} is listed twice", rid)
        out.append((name, tuple(shape)))
    return out


def _request_id_or_none(header: Mapping[str, Any]) -> int | str | None:
    try:
        return _request_id(header)
    except WireError:
        return None


def _request_id(header: Mapping[str, Any]) -> int | str:
    rid = header.get("request_id")
    if type(rid) is int and 0 <= rid <= MAX_JSON_INT:
        return rid
    if isinstance(rid, str) and 1 <= len(rid) <= MAX_REQUEST_ID_CHARS:
        return rid
    raise WireError(
        "bad_header",
        f"'request_id' must be an integer in [0, 2^53) or a string of 1-{MAX_REQUEST_ID_CHARS} characters, got {rid!r}"[
            :300
        ],
    )


def _finite_number(header: Mapping[str, Any], key: str, rid: int | str | None) -> float:
    value = header.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise WireError("bad_header", f"{key!r} must be a number (seconds), got {value!r}"[:300], rid)
    if not math.isfinite(value):
        raise WireError("non_finite", f"{key!r} is not finite", rid)
    return float(value)


def _optional_seed(header: Mapping[str, Any], rid: int | str | None) -> int | None:
    seed = header.get("seed")
    if seed is None or (type(seed) is int and 0 <= seed <= MAX_JSON_INT):
        return seed
    raise WireError("bad_header", f"'seed' must be null or an integer in [0, 2^53), got {seed!r}"[:300], rid)


# ---------------------------------------------------------------------------------------------- requests


def encode_plan_request(request: PlanRequest) -> bytes:
    header: dict[str, Any] = {
        "type": "plan_request",
        "request_id": request.request_id,
        "client_time": request.client_time,
    }
    if request.seed is not None:
        header["seed"] = request.seed
    return encode_frame(header, [("obs", request.obs), ("y0", request.y0), ("dy0", request.dy0)])


def decode_plan_request(
    data: bytes | bytearray | memoryview, max_bytes: int | None = DEFAULT_MAX_REQUEST_BYTES
) -> PlanRequest:
    """A request whose structure is valid: ``obs`` 2-D, ``y0``/``dy0`` 1-D of one length, all finite.

    Whether the shapes fit a particular model is the server's check (:func:`check_plan_shapes`).
    """
    frame = decode_frame(data, max_bytes)
    header = frame.header
    kind = header.get("type")
    rid_guess = _request_id_or_none(header)
    if kind != "plan_request":
        raise WireError("bad_type", f"message type {kind!r} is not 'plan_request'"[:300], rid_guess)
    rid = _request_id(header)
    client_time = _finite_number(header, "client_time", rid)
    seed = _optional_seed(header, rid)
    names = set(frame.arrays)
    if names != {"obs", "y0", "dy0"}:
        raise WireError("bad_shape", f"a plan request carries arrays obs, y0, dy0; got {sorted(names)}", rid)
    obs, y0, dy0 = frame.arrays["obs"], frame.arrays["y0"], frame.arrays["dy0"]
    if obs.ndim != 2 or y0.ndim != 1 or dy0.shape != y0.shape:
        raise WireError(
            "bad_shape",
            f"expected obs [T_obs, O], y0 [D], dy0 [D]; got obs {list(obs.shape)}, y0 {list(y0.shape)}, "
            f"dy0 {list(dy0.shape)}",
            rid,
        )
    for name, array in (("obs", obs), ("y0", y0), ("dy0", dy0)):
        if not np.isfinite(array).all():
            raise WireError("non_finite", f"{name} contains NaN or Inf", rid)
    return PlanRequest(rid, client_time, obs, y0, dy0, seed)


def check_plan_shapes(request: PlanRequest, obs_shape: tuple[int, int], dof: int) -> None:
    """Raise ``bad_shape`` unless the request fits a model observing ``obs_shape`` and planning ``dof`` DoF."""
    if request.obs.shape != obs_shape or request.y0.shape != (dof,):
        raise WireError(
            "bad_shape",
            f"this model needs obs {list(obs_shape)}, y0 [{dof}], dy0 [{dof}]; got obs {list(request.obs.shape)}, "
            f"y0 {list(request.y0.shape)}",
            request.request_id,
        )


# ---------------------------------------------------------------------------------------------- replies


def encode_plan_reply(
    request: PlanRequest,
    server_received: float,
    server_sent: float,
    compute_ms: float,
    model_sha256: str,
    params: np.ndarray,
    times: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
) -> bytes:
    header = {
        "type": "plan",
        "request_id": request.request_id,
        "client_time": request.client_time,
        "server_received": server_received,
        "server_sent": server_sent,
        "compute_ms": compute_ms,
        "model_sha256": model_sha256,
        "seed": request.seed,
    }
    return encode_frame(header, [("params", params), ("times", times), ("pos", pos), ("vel", vel)])


def encode_error(
    code: str,
    message: str,
    request_id: int | str | None = None,
    server_received: float | None = None,
    server_sent: float | None = None,
) -> bytes:
    if code not in ERROR_CODES:
        raise ValueError(f"unknown wire error code {code!r}; known: {sorted(ERROR_CODES)}")
    header = {
        "type": "error",
        "code": code,
        "message": message,
        "request_id": request_id,
        "server_received": server_received,
        "server_sent": server_sent,
    }
    return encode_frame(header)


def decode_reply(data: bytes | bytearray | memoryview) -> PlanReply | ErrorReply:
    """A ``plan`` or ``error`` frame from a policy node; raises :class:`WireError` for anything else."""
    frame = decode_frame(data)
    header = frame.header
    kind = header.get("type")
    if kind == "error":
        code, message = header.get("code"), header.get("message")
        if not isinstance(code, str) or not isinstance(message, str):
            raise WireError("bad_header", "an error reply needs string 'code' and 'message'")
        return ErrorReply(
            code, message, _request_id_or_none(header), header.get("server_received"), header.get("server_sent")
        )
    if kind != "plan":
        raise WireError("bad_type", f"reply type {kind!r} is neither 'plan' nor 'error'"[:300])
    rid = _request_id(header)
    arrays = frame.arrays
    if set(arrays) != {"params", "times", "pos", "vel"}:
        raise WireError("bad_shape", f"a plan carries params, times, pos, vel; got {sorted(arrays)}", rid)
    pos, vel, times = arrays["pos"], arrays["vel"], arrays["times"]
    if pos.ndim != 2 or vel.shape != pos.shape or times.shape != pos.shape[:1] or arrays["params"].ndim != 1:
        raise WireError("bad_shape", "a plan needs params [P], times [T], pos [T, D], vel [T, D]", rid)
    model = header.get("model_sha256")
    return PlanReply(
        request_id=rid,
        client_time=_finite_number(header, "client_time", rid),
        server_received=_finite_number(header, "server_received", rid),
        server_sent=_finite_number(header, "server_sent", rid),
        compute_ms=_finite_number(header, "compute_ms", rid),
        model_sha256=model if isinstance(model, str) else "",
        seed=_optional_seed(header, rid),
        params=arrays["params"],
        times=times,
        pos=pos,
        vel=vel,
    )
