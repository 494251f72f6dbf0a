"""The ``hil.CanFrame`` payload: encoding one frame, decoding and checking a recorded one.

A recording is untrusted input, so :func:`decode_frame` checks each payload against
:data:`~hil.recording.schemas.CAN_FRAME_SCHEMA` (types, ranges, strict base64) and ISO
11898-1 (DLC matches the data, at most 8 or 64 bytes, no FD remote frames, BRS only in
FD) before anything uses it.
"""

from __future__ import annotations

import binascii
import json
from pathlib import Path
from typing import Iterator

from hil.recording.mcap_reader import McapFile, McapMessage, ReadLimits, RecordingFormatError
from hil.recording.schemas import CAN_FRAME_SCHEMA, CAN_SCHEMA_NAME


def b64(data: bytes) -> bytes:
    return binascii.b2a_base64(data, newline=False)


def dlc_code(n_bytes: int) -> int:
    """The ISO 11898-1 DLC of a payload of ``n_bytes`` (9..15 for the CAN FD sizes)."""
    if n_bytes <= 8:
        return n_bytes
    for code, size in enumerate((12, 16, 20, 24, 32, 48, 64), start=9):
        if n_bytes <= size:
            return code
    return 15


def frame_payload(
    bus: str,
    direction: str,
    can_id: int,
    data: bytes,
    *,
    extended=False,
    remote=False,
    error=False,
    fd=False,
    brs=False,
    dlc: int | None = None,
) -> bytes:
    """The JSON payload of one frame (what the writer thread produces, in readable form)."""
    return json.dumps(
        {
            "bus": bus,
            "direction": direction,
            "id": can_id,
            "extended": extended,
            "remote": remote,
            "error": error,
            "fd": fd,
            "brs": brs,
            "dlc": dlc_code(len(data)) if dlc is None else dlc,
            "data": b64(bytes(data)).decode(),
        },
        separators=(",", ":"),
    ).encode()


_FRAME_BOOLS = ("extended", "remote", "error", "fd", "brs")
_FRAME_KEYS = frozenset(CAN_FRAME_SCHEMA["properties"])


def _frame_problem(obj) -> str | None:
    """What is wrong with a decoded ``hil.CanFrame`` object against its schema, or None."""
    if not isinstance(obj, dict):
        return f"is a JSON {type(obj).__name__}, not an object"
    missing = [k for k in CAN_FRAME_SCHEMA["required"] if k not in obj]
    if missing:
        return f"lacks {', '.join(map(repr, missing))}"
    extra = sorted(set(obj) - _FRAME_KEYS)
    if extra:
        return f"has unknown key {extra[0][:40]!r} (accepted: {', '.join(sorted(_FRAME_KEYS))})"
    for key in ("bus", "direction", "data"):
        if not isinstance(obj[key], str):
            return f"{key!r}: expected a string, got {json.dumps(obj[key])[:40]}"
    for key in ("id", "dlc"):
        if type(obj[key]) is not int:
            return f"{key!r}: expected an integer, got {json.dumps(obj[key])[:40]}"
    for key in _FRAME_BOOLS:
        if type(obj[key]) is not bool:
            return f"{key!r}: expected true or false, got {json.dumps(obj[key])[:40]}"
    if obj["direction"] not in ("rx", "tx"):
        return f'\'direction\': expected "rx" or "tx", got {json.dumps(obj["direction"])[:40]}'
    top = 0x1FFFFFFF if obj["extended"] else 0x7FF
    if not 0 <= obj["id"] <= top:
        return (
            f"'id': expected 0..0x{top:X} ({'29' if obj['extended'] else '11'}-bit), "
            f"got {obj['id']}"
        )
    if not 0 <= obj["dlc"] <= 15:
        return f"'dlc': expected 0..15, got {obj['dlc']}"
    if obj["fd"] and obj["remote"]:
        return "is a CAN FD remote frame (CAN FD has no remote frames)"
    if obj["brs"] and not obj["fd"]:
        return "'brs' is set on a classic frame (bit rate switch exists only in CAN FD)"
    if len(obj["data"]) > 88:  # base64 of 64 bytes
        return f"'data': {len(obj['data'])} base64 characters, more than a 64-byte payload"
    return None


def decode_frame(payload: bytes, where: str | None = None) -> dict:
    """A ``hil.CanFrame`` JSON payload as a dict with ``data`` as bytes, checked against
    :data:`CAN_FRAME_SCHEMA` and ISO 11898-1 (DLC against the payload); RecordingFormatError
    (prefixed by ``where``) otherwise."""
    try:
        obj = json.loads(payload)
    except (ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError, depth
        problem = f"is not JSON ({str(err).splitlines()[0][:80]})"
    else:
        problem = _frame_problem(obj)
        if problem is None:
            try:
                data = binascii.a2b_base64(obj["data"], strict_mode=True)
            except binascii.Error as err:
                problem = f"'data': not base64 ({err})"
            else:
                problem = _payload_problem(obj, data)
                obj["data"] = data
    if problem is not None:
        raise RecordingFormatError(
            f"{where + ': ' if where else ''}{CAN_SCHEMA_NAME} payload {problem}"
        )
    return obj


def _payload_problem(obj: dict, data: bytes) -> str | None:
    if len(data) > (64 if obj["fd"] else 8):
        return (
            f"'data': {len(data)} bytes, more than a "
            f"{'CAN FD' if obj['fd'] else 'classic'} frame carries "
            f"({64 if obj['fd'] else 8})"
        )
    if obj["remote"]:
        if data or obj["dlc"] > 8:
            return "remote frame with data or a DLC above 8"
    elif obj["dlc"] != dlc_code(len(data)):
        return (
            f"'dlc' {obj['dlc']} does not match its {len(data)} data bytes "
            f"(expected {dlc_code(len(data))})"
        )
    return None


def iter_frames(
    path: str | Path, limits: ReadLimits | None = None
) -> Iterator[tuple[McapMessage, dict]]:
    """(message, decoded frame) of every CAN frame channel of a recording, in file order."""
    with McapFile(path, limits) as mcap:
        for msg in mcap.messages(CAN_SCHEMA_NAME):
            yield msg, decode_frame(msg.data, f"{mcap.path}: {msg.where}")
