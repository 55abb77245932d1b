"""A pickle-free byte format for one message of named arrays plus JSON-able fields.

Collect workers send finished episodes to the writer process with it (``Connection.send_bytes``), so
nothing of ours crosses a process boundary as a pickle. Layout::

    [8 bytes: little-endian header length H][H bytes: UTF-8 JSON header][array bytes, back to back]

The header holds the caller's fields and, per array, its name, dtype string, shape and byte length.
Only plain numeric/bool dtypes are accepted (object arrays would need pickle).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

_LENGTH = struct.Struct("<Q")
_ALLOWED_KINDS = frozenset("biuf")  # bool, signed, unsigned, float


def encode(fields: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """Pack JSON-able ``fields`` and numeric ``arrays`` into one byte string."""
    layout = []
    blobs = []
    for name, value in arrays.items():
        array = np.asarray(value)  # tobytes() below is C-ordered whatever the layout
        if array.dtype.kind not in _ALLOWED_KINDS:
            raise ValueError(f"array {name!r} has dtype {array.dtype}, expected a bool, int or float dtype")
        blob = array.tobytes()
        layout.append({"name": name, "dtype": array.dtype.str, "shape": list(array.shape), "nbytes": len(blob)})
        blobs.append(blob)
    header = json.dumps({"fields": dict(fields), "arrays": layout}).encode("utf-8")
    return b"".join([_LENGTH.pack(len(header)), header, *blobs])


def decode(message: bytes) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Inverse of :func:`encode`; raises ValueError on a truncated or malformed message."""
    if len(message) < _LENGTH.size:
        raise ValueError(f"message of {len(message)} bytes is too short for a header")
    (header_length,) = _LENGTH.unpack_from(message)
    start = _LENGTH.size + header_length
    if start > len(message):
        raise ValueError(f"message header claims {header_length} bytes, only {len(message)} in total")
    header = json.loads(message[_LENGTH.size : start].decode("utf-8"))
    arrays: dict[str, np.ndarray] = {}
    offset = start
    for item in header["arrays"]:
        end = offset + item["nbytes"]
        if end > len(message):
            raise ValueError(f"message is truncated inside array {item['name']!r}")
        dtype = np.dtype(item["dtype"])
        if dtype.kind not in _ALLOWED_KINDS:
            raise ValueError(f"array {item['name']!r} has disallowed dtype {dtype}")
        count = int(np.prod(item["shape"], dtype=np.int64))
        if count * dtype.itemsize != item["nbytes"]:
            raise ValueError(f"array {item['name']!r}: {item['nbytes']} bytes do not fit shape {item['shape']}")
        # copy: a view would keep the whole message alive and be read-only
        flat = np.frombuffer(message, dtype=dtype, count=count, offset=offset)
        arrays[item["name"]] = flat.reshape(item["shape"]).copy()
        offset = end
    if offset != len(message):
        raise ValueError(f"message has {len(message) - offset} trailing bytes")
    return header["fields"], arrays
