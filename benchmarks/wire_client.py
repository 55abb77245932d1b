"""A policy-node client written from docs/wire-format.md alone ("Frames"): ``struct``, ``json`` and numpy, no fodmp
code, so the benchmarks that speak to ``fodmp serve`` test the document as much as the node."""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

PREFIX = "<4sHHI"  # magic, version, reserved, header length
MAGIC = b"FDMP"


def frame(header: dict[str, Any] | str | bytes, arrays: list[tuple[str, np.ndarray]], version: int = 1) -> bytes:
    """A frame: the prefix, the JSON header (a dict gets its ``arrays`` specs added; text or bytes go as they are,
    to send headers the node must refuse) and the arrays as little-endian float32."""
    data = [np.ascontiguousarray(a, dtype="<f4") for _, a in arrays]
    if isinstance(header, dict):
        specs = [{"name": n, "shape": list(a.shape)} for (n, _), a in zip(arrays, data, strict=True)]
        head = json.dumps({**header, "arrays": specs}).encode()
    else:
        head = header.encode() if isinstance(header, str) else header
    return struct.pack(PREFIX, MAGIC, version, 0, len(head)) + head + b"".join(a.tobytes() for a in data)


def parse(data: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A reply's header and arrays."""
    magic, version, _, n = struct.unpack_from(PREFIX, data)
    if magic != MAGIC or version != 1:
        raise ValueError(f"not a version-1 fodmp frame (magic {magic!r}, version {version})")
    header, offset, arrays = json.loads(data[12 : 12 + n]), 12 + n, {}
    for spec in header["arrays"]:
        count = int(np.prod(spec["shape"]))
        arrays[spec["name"]] = np.frombuffer(data, "<f4", count, offset).reshape(spec["shape"])
        offset += 4 * count
    return header, arrays


def client_config(endpoint: str) -> Any:
    """A zenoh peer that talks to ``endpoint`` only: no listening, no multicast scouting (loopback tests)."""
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return config
