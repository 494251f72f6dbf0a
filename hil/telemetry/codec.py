"""Telemetry payloads: JSON for humans, a compact float64 form for high-rate signals.

Every sample is put with a declared Zenoh encoding:

``application/json`` (``zenoh.Encoding.APPLICATION_JSON``), one sample per message::

    {"t_s": 0.0124, "value": 1536.0}                       (a signal; NaN/inf -> null)
    {"t_s": 0.0124, "value": 127, "state": "PRE_OPERATIONAL"}   (hil/<cell>/<node>/nmt)

``application/x-hil-f64`` (:data:`F64_ENCODING`), one or more samples of one
signal per message, all little-endian::

    offset  type      field
    0       uint16    version = 1
    2       uint16    columns k (2: t_s, value)
    4       uint32    rows n
    8       float64   n*k values, row-major: t_s[0], value[0], t_s[1], value[1], ...

i.e. ``struct.unpack_from("<HHI", p)`` then
``numpy.frombuffer(p, "<f8", offset=8).reshape(n, k)``. The publisher packs
every sample of a signal that is waiting in its queue into one message (at
most :data:`MAX_ROWS` rows), so a 2.5 kHz signal costs a few messages per
second, not 2500.

``t_s`` is the sample's own clock in seconds: device time (``now_us`` / 1e6)
for devices, host-loop time (``HostLoop.t_s``) for the host, seconds since
the session opened for the publisher's own counters.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

JSON_ENCODING = "application/json"
F64_ENCODING = "application/x-hil-f64"
F64_VERSION = 1
F64_HEADER = struct.Struct("<HHI")
MAX_ROWS = 512


def encode_json(t_s: float, value: float, state: str | None = None) -> bytes:
    """One JSON sample; a non-finite value is sent as ``null`` (strict JSON has no NaN)."""
    if state is None and math.isfinite(value) and math.isfinite(t_s):
        return b'{"t_s": %r, "value": %r}' % (float(t_s), float(value))  # 5x json.dumps
    sample: dict[str, Any] = {"t_s": t_s, "value": value if math.isfinite(value) else None}
    if state is not None:
        sample["state"] = state
    return json.dumps(sample).encode()


def encode_f64(flat: list[float], columns: int = 2) -> bytes:
    """``flat`` = t_s[0], value[0], t_s[1], value[1], ... (row-major, ``columns`` per row)."""
    rows = len(flat) // columns
    return F64_HEADER.pack(F64_VERSION, columns, rows) + struct.pack(f"<{rows * columns}d", *flat)


def decode_f64(payload: bytes) -> list[tuple[float, ...]]:
    """Rows of an ``application/x-hil-f64`` payload; ValueError names what is wrong."""
    if len(payload) < F64_HEADER.size:
        raise ValueError(
            f"x-hil-f64 payload of {len(payload)} bytes is shorter than its "
            f"{F64_HEADER.size}-byte header"
        )
    version, columns, rows = F64_HEADER.unpack_from(payload)
    if version != F64_VERSION or columns == 0:
        raise ValueError(
            f"x-hil-f64 version {version} with {columns} columns; accepted: "
            f"version {F64_VERSION}, at least one column"
        )
    expected = F64_HEADER.size + 8 * rows * columns
    if len(payload) != expected:
        raise ValueError(
            f"x-hil-f64 header says {rows}x{columns} values ({expected} bytes), "
            f"payload has {len(payload)} bytes"
        )
    values = struct.unpack_from(f"<{rows * columns}d", payload, F64_HEADER.size)
    return [tuple(values[i : i + columns]) for i in range(0, rows * columns, columns)]


def decode(encoding: str, payload: bytes) -> list[dict[str, Any]]:
    """Samples of one message as ``{"t_s": ..., "value": ...}`` dicts, whatever the encoding.

    Unknown encodings give one sample with the raw text (or hex) in ``"raw"``.
    """
    base = str(encoding).split(";", 1)[0]
    if base == F64_ENCODING:
        return [
            {"t_s": row[0], "value": row[1] if len(row) > 1 else None}
            for row in decode_f64(payload)
        ]
    if base == JSON_ENCODING:
        sample = json.loads(payload)
        return [sample if isinstance(sample, dict) else {"value": sample}]
    try:
        return [{"raw": payload.decode()}]
    except UnicodeDecodeError:
        return [{"raw": payload.hex()}]
