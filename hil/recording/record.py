"""Recording every frame of a bus (and host values, telemetry) to MCAP; reading it back.

File layout (MCAP, https://mcap.dev/spec; profile "" with JSON messages):

- a Header (library ``hil-record <version>``), then, outside any chunk, the
  Schemas and one Metadata record ``hil.recording`` (cell, nodes, scenario,
  seed, duration, time mode, versions, command line: see
  :func:`base_metadata`), flushed at once;
- zstd-compressed Chunks (``compression="none"`` writes them uncompressed);
  Message Index records are left out by default (the spec makes them
  optional: the chunk index then has an empty offset map). They would cost 16
  uncompressed bytes per message, twice what a compressed frame takes;
  readers find their time range through the chunk index (a chunk holds at most
  1 MiB or 0.25 s). ``message_index=True`` writes them. Channel records go
  into the chunk stream just before their first message, so a file cut short
  still defines the channel of every message it keeps;
- on :meth:`Recorder.close` (SIGINT/SIGTERM in ``hil up``/``hil run``): a
  second Metadata record ``hil.recording.end`` (:data:`END_METADATA_NAME`:
  ``end`` = ``complete`` when its owner closed it after the run's last cycle,
  ``interrupted`` when an exception such as SIGINT unwound the run, ``stopped``
  when ``hil up`` stopped, whatever cycle a host was in; ``syncs``, ``frames``; in real
  time also ``timing.<count>``, the ticker's account: ``timing.ticks``, ``timing.overruns``,
  ``timing.slots``, ``timing.cpu_us``, ``timing.sync_overruns``... of
  :meth:`hil.clock.Ticker.counts`),
  then Data End (with the data-section CRC), a Summary (schemas, channels,
  statistics, chunk and metadata indexes, summary offsets) and the Footer. A
  replay compares the last cycle of a recording only as far as it goes unless
  it ended ``complete`` (:mod:`hil.recording.replay`).

Channels. One per bus, topic ``/can/<bus>``, schema ``hil.CanFrame``
(:data:`CAN_FRAME_SCHEMA`; there is no standard MCAP schema for CAN frames):
``bus``, ``direction`` (``rx`` = host → devices, received by the device side;
``tx`` = sent by the devices), ``id``, ``extended``, ``remote``, ``error``,
``fd``, ``brs``, ``dlc`` (the ISO 11898-1 DLC code: the byte count for classic
data frames, the requested length for remote frames) and ``data`` (base64, as
JSON-schema MCAP files carry bytes). Message ``log_time`` is the device-side
clock in ns (virtual in stepped time: exactly cycle·period after each SYNC),
``publish_time`` the wall clock in ns since the Unix epoch, ``sequence`` the
frame's index on its channel (mod 2³²); file order is the order in which the
devices processed the frames (read with ``log_time_order=False`` to keep it:
frames of one cycle share a virtual time stamp). Host-loop values go on
``/host/values`` (schema ``hil.HostValues``: ``cycle``, ``t_s``, ``values``:
name → number; log_time = the cycle's time), telemetry on topics of its own
(:meth:`Recorder.channel`).

Throughput. The frame tap (it runs in the dispatcher's per-frame path) only
appends a tuple to a deque; a writer thread encodes JSON, builds chunks,
compresses (zstd releases the GIL) and writes. The deque is bounded: when the
writer falls ``max_queue`` frames behind, the tap waits (back-pressure, counted
in ``Recorder.stats["backpressure_waits"]``); frames are never dropped. This
writer encodes a frame in ~2 µs, several times faster than the reference
``mcap.writer.Writer`` (``python bench/bench_record.py``).

What a SIGKILL can lose. A chunk is closed and written (and flushed to the
OS) when its uncompressed size reaches ``chunk_size`` (1 MiB) or when its
first message is ``chunk_max_age_s`` (0.25 s) of wall time old; the writer
looks every ``POLL_S`` (10 ms). After a SIGKILL the file is readable up to
its last complete chunk (:class:`McapFile` tolerates the missing summary and
footer), so at most the last ``chunk_max_age_s + POLL_S`` ≈ 0.26 s of wall
time is lost: at most ~2.4k frames of a saturated 1 Mbit/s bus (~9k
frames/s), or 1 MiB of records (~7k frames) when frames come faster (stepped
time), plus the writer's backlog if it was behind (at most ``max_queue``).
``tests/test_record.py`` kills a recording process under load and checks it.

Reading untrusted files (:class:`McapFile`, :func:`decode_frame`). A
recording may come from anywhere, so the reader checks every length against
the record holding it and refuses, with one line naming the record and its
byte offset (:class:`RecordingFormatError`; ``hil dump``/``hil replay`` exit
2), instead of allocating or raising anything else. Limits: a chunk may
declare at most ``MAX_CHUNK_BYTES`` (64 MiB) uncompressed, 64 times the 1 MiB
this writer closes a chunk at (plus one record); any other record at most
``MAX_RECORD_BYTES`` (16 MiB; ours are a few KiB). ``--max-chunk-mib`` and
``--max-record-mib`` raise them (:class:`ReadLimits`). zstd and lz4 chunks
are inflated by streaming and never past their declared size + 1 byte, so a
zip bomb costs at most that much memory and time whatever it would inflate to. Each ``hil.CanFrame`` payload is checked
against :data:`CAN_FRAME_SCHEMA` (types, ranges, strict base64) and ISO
11898-1 (DLC matches the data, at most 8 or 64 bytes, no FD remote frames, BRS
only in FD).
"""

from __future__ import annotations

import binascii
import collections
import json
import logging
import math
import os
import struct
import sys
import threading
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from hil.protocols.cia301 import SYNC_ID

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
FORMAT_VERSION = "1"
CAN_SCHEMA_NAME = "hil.CanFrame"
HOST_VALUES_SCHEMA_NAME = "hil.HostValues"
HOST_VALUES_TOPIC = "/host/values"
METADATA_NAME = "hil.recording"
#: written on close: how the recording ended (see the module docstring)
END_METADATA_NAME = "hil.recording.end"
RECORDING_ENDS = ("complete", "interrupted", "stopped")
COMPRESSIONS = ("zstd", "none")

WORLD_SCHEMA_NAME = "hil.WorldState"
WORLD_RATE_HZ = 50.0  # device-time rate of the /world/<node> channels

CHUNK_SIZE = 1 << 20  # uncompressed bytes of records per chunk
CHUNK_MAX_AGE_S = 0.25  # wall time after which a non-empty chunk is closed
POLL_S = 0.01  # writer thread wake-up period
MAX_QUEUE = 50_000  # frames the writer may fall behind before the tap waits

WORLD_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": WORLD_SCHEMA_NAME,
    "description": "A device's physical truth, which the bus does not carry (the same values "
                   "telemetry publishes under hil/<cell>/<node>/<signal>); MCAP log_time: "
                   "device time in ns.",
    "type": "object",
    "properties": {
        "node": {"type": "integer", "description": "node ID"},
        "kind": {"type": "string", "description": "device kind"},
        "values": {"type": "object", "additionalProperties": {"type": "number"},
                   "description": "signal name -> value"},
    },
    "required": ["node", "kind", "values"],
}

CAN_FRAME_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": CAN_SCHEMA_NAME,
    "description": (
        "One CAN or CAN FD frame as the device side of a hil bus saw it. MCAP log_time: "
        "device-side clock in ns (virtual in stepped time); publish_time: wall clock in ns "
        "since the Unix epoch; sequence: index of the frame on its channel."),
    "type": "object",
    "properties": {
        "bus": {"type": "string", "description": "the bus (spec string, e.g. virtual:cell)"},
        "direction": {"type": "string", "enum": ["rx", "tx"],
                      "description": "rx: host to devices (received by the device side); "
                                     "tx: sent by the devices"},
        "id": {"type": "integer", "minimum": 0, "maximum": 0x1FFFFFFF,
               "description": "arbitration ID (11 bits, or 29 bits when extended)"},
        "extended": {"type": "boolean", "description": "29-bit identifier"},
        "remote": {"type": "boolean", "description": "remote transmission request (RTR)"},
        "error": {"type": "boolean", "description": "error frame"},
        "fd": {"type": "boolean", "description": "CAN FD frame"},
        "brs": {"type": "boolean", "description": "CAN FD bit rate switch"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 15,
                "description": "data length code (ISO 11898-1): byte count of a classic data "
                               "frame, requested length of a remote frame, 9..15 = 12..64 "
                               "bytes in CAN FD"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "payload"},
    },
    "required": ["bus", "direction", "id", "extended", "remote", "error", "fd", "brs", "dlc",
                 "data"],
    "additionalProperties": False,
}

HOST_VALUES_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": HOST_VALUES_SCHEMA_NAME,
    "description": "State values the host program saw in one cycle of the host loop "
                   "(MCAP log_time: the cycle's time, cycle x period, in ns).",
    "type": "object",
    "properties": {
        "cycle": {"type": "integer", "minimum": 0, "description": "host-loop cycle (SYNC count)"},
        "t_s": {"type": "number", "description": "cycle time in seconds"},
        "values": {"type": "object", "additionalProperties": {"type": "number"},
                   "description": "name -> value"},
    },
    "required": ["cycle", "t_s", "values"],
}

_MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
_OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F


class RecordError(RuntimeError):
    """The recording could not be written (disk full, closed file, ...)."""


class RecordingFormatError(ValueError):
    """A file that is not a readable MCAP recording (the CLI answers exit code 2)."""


# --- small MCAP serialisation helpers ---------------------------------------------------------
def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _map(d: dict[str, str]) -> bytes:
    body = b"".join(_s(k) + _s(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _schema_record(schema_id: int, name: str, data: bytes) -> bytes:
    return _record(_OP_SCHEMA, struct.pack("<H", schema_id) + _s(name) + _s("jsonschema")
                   + struct.pack("<I", len(data)) + data)


def _channel_record(channel_id: int, schema_id: int, topic: str, metadata: dict) -> bytes:
    return _record(_OP_CHANNEL, struct.pack("<HH", channel_id, schema_id) + _s(topic) + _s("json")
                   + _map(metadata))


def _b64(data: bytes) -> bytes:
    return binascii.b2a_base64(data, newline=False)


def _dlc_code(n_bytes: int) -> int:
    if n_bytes <= 8:
        return n_bytes
    for code, size in enumerate((12, 16, 20, 24, 32, 48, 64), start=9):
        if n_bytes <= size:
            return code
    return 15


def frame_payload(bus: str, direction: str, can_id: int, data: bytes, *, extended=False,
                  remote=False, error=False, fd=False, brs=False, dlc: int | None = None) -> bytes:
    """The JSON payload of one frame (what the writer thread produces, in readable form)."""
    return json.dumps({
        "bus": bus, "direction": direction, "id": can_id, "extended": extended, "remote": remote,
        "error": error, "fd": fd, "brs": brs,
        "dlc": _dlc_code(len(data)) if dlc is None else dlc,
        "data": _b64(bytes(data)).decode()}, separators=(",", ":")).encode()


# --- the writer (writer thread only) ----------------------------------------------------------
class _ChunkedWriter:
    """A lean MCAP writer: top-level records, chunks with message indexes, summary, footer."""

    def __init__(self, stream, compression: str, chunk_size: int, message_index: bool = False):
        if compression not in COMPRESSIONS:
            raise ValueError(f"unknown compression {compression!r}; accepted: "
                             f"{', '.join(COMPRESSIONS)}")
        self.stream = stream
        self.compression = compression
        self.chunk_size = chunk_size
        self.message_index = message_index
        self._compressor = None
        if compression == "zstd":
            import zstandard

            self._compressor = zstandard.ZstdCompressor(level=1)  # level 3 is no smaller here
        self.offset = 0
        self.crc = 0
        self.schemas: list[bytes] = []
        self.channels: list[bytes] = []
        self.metadata_index: list[tuple[int, int, str]] = []
        self.chunk_indexes: list[bytes] = []
        self.channel_counts: dict[int, int] = collections.Counter()
        self.message_count = 0
        self.chunk_count = 0
        self.start_time: int | None = None
        self.end_time = 0
        # the open chunk
        self.buf = bytearray()
        self.index: dict[int, list[int]] = {}
        self.n_in_chunk = 0
        self.chunk_opened_at = 0.0
        self.c_start = 0
        self.c_end = 0

    def _write(self, data: bytes) -> None:
        self.stream.write(data)
        self.crc = zlib.crc32(data, self.crc)
        self.offset += len(data)

    def start(self, library: str) -> None:
        self._write(MAGIC)
        self._write(_record(_OP_HEADER, _s("") + _s(library)))

    def top_level(self, record: bytes) -> None:
        """A record outside chunks (only between chunks: the open chunk is closed first)."""
        self.finish_chunk()
        self._write(record)

    def add_schema(self, schema_id: int, name: str, schema: dict, in_chunk: bool) -> None:
        record = _schema_record(schema_id, name, json.dumps(schema, indent=1).encode())
        self.schemas.append(record)
        self.buf.extend(record) if in_chunk else self.top_level(record)

    def add_channel(self, channel_id: int, schema_id: int, topic: str, in_chunk: bool) -> None:
        record = _channel_record(channel_id, schema_id, topic, {})
        self.channels.append(record)
        self.buf.extend(record) if in_chunk else self.top_level(record)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.finish_chunk()
        record = _record(_OP_METADATA, _s(name) + _map(data))
        self.metadata_index.append((self.offset, len(record), name))
        self._write(record)

    def add_message(self, channel_id: int, sequence: int, log_time: int, publish_time: int,
                    payload: bytes) -> None:
        buf = self.buf
        if not self.n_in_chunk:
            self.chunk_opened_at = time.monotonic()
            self.c_start = self.c_end = log_time
        elif log_time < self.c_start:
            self.c_start = log_time
        elif log_time > self.c_end:
            self.c_end = log_time
        if self.message_index:
            entries = self.index.get(channel_id)
            if entries is None:
                entries = self.index[channel_id] = []
            entries.append(log_time)
            entries.append(len(buf))
        buf += _MSG_HEADER.pack(_OP_MESSAGE, 22 + len(payload), channel_id, sequence, log_time,
                                publish_time)
        buf += payload
        self.n_in_chunk += 1
        self.channel_counts[channel_id] += 1

    def finish_chunk(self) -> None:
        if not self.n_in_chunk:
            if self.buf:  # channel/schema records only: write them top-level
                data, self.buf = bytes(self.buf), bytearray()
                self._write(data)
            return
        data = bytes(self.buf)
        compressed = self._compressor.compress(data) if self._compressor else data
        name = b"zstd" if self._compressor else b""
        body = (struct.pack("<QQQI", self.c_start, self.c_end, len(data), zlib.crc32(data))
                + struct.pack("<I", len(name)) + name + struct.pack("<Q", len(compressed)))
        header = struct.pack("<BQ", _OP_CHUNK, len(body) + len(compressed))
        chunk_start = self.offset
        self._write(header + body)
        self._write(compressed)
        chunk_length = self.offset - chunk_start
        index_start = self.offset
        offsets = {}
        parts = []
        pos = index_start
        for channel_id, entries in sorted(self.index.items()) if self.message_index else ():
            rec = _record(_OP_MESSAGE_INDEX, struct.pack("<HI", channel_id, 8 * len(entries))
                          + struct.pack(f"<{len(entries)}Q", *entries))
            offsets[channel_id] = pos
            pos += len(rec)
            parts.append(rec)
        if parts:
            self._write(b"".join(parts))
        self.stream.flush()
        offsets_body = b"".join(struct.pack("<HQ", k, v) for k, v in offsets.items())
        self.chunk_indexes.append(_record(_OP_CHUNK_INDEX, struct.pack(
            "<QQQQ", self.c_start, self.c_end, chunk_start, chunk_length)
            + struct.pack("<I", len(offsets_body)) + offsets_body
            + struct.pack("<Q", pos - index_start) + struct.pack("<I", len(name)) + name
            + struct.pack("<QQ", len(compressed), len(data))))
        self.chunk_count += 1
        self.message_count += self.n_in_chunk
        self.start_time = self.c_start if self.start_time is None else min(self.start_time,
                                                                              self.c_start)
        self.end_time = max(self.end_time, self.c_end)
        self.buf = bytearray()
        self.index = {}
        self.n_in_chunk = 0

    def finish(self) -> None:
        self.finish_chunk()
        self._write(_record(_OP_DATA_END, struct.pack("<I", self.crc)))
        summary_start = self.offset
        groups: list[tuple[int, bytes]] = [
            (_OP_SCHEMA, b"".join(self.schemas)),
            (_OP_CHANNEL, b"".join(self.channels)),
            (_OP_STATISTICS, _record(_OP_STATISTICS, struct.pack(
                "<QHIIIIQQ", self.message_count, len(self.schemas), len(self.channels), 0,
                len(self.metadata_index), self.chunk_count, self.start_time or 0, self.end_time)
                + struct.pack("<I", 10 * len(self.channel_counts))
                + b"".join(struct.pack("<HQ", k, v)
                           for k, v in sorted(self.channel_counts.items())))),
            (_OP_CHUNK_INDEX, b"".join(self.chunk_indexes)),
            (_OP_METADATA_INDEX, b"".join(_record(_OP_METADATA_INDEX, struct.pack("<QQ", o, n)
                                                  + _s(name))
                                          for o, n, name in self.metadata_index)),
        ]
        summary = bytearray()
        offsets = bytearray()
        for opcode, data in groups:
            if data:
                offsets += _record(_OP_SUMMARY_OFFSET, struct.pack(
                    "<BQQ", opcode, summary_start + len(summary), len(data)))
                summary += data
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = struct.pack("<BQQQ", _OP_FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(bytes(summary)))
        self.stream.write(bytes(summary) + footer_head + struct.pack("<I", crc) + MAGIC)
        self.stream.flush()


# --- the recorder -----------------------------------------------------------------------------
@dataclass
class _Channel:
    id: int
    topic: str
    schema_name: str
    seq: int = 0


class Recorder:
    """Records frames (taps), host values and telemetry to one MCAP file, via a writer thread.

    ``tap = recorder.bus_tap("virtual:cell")`` gives a dispatcher tap; or
    :meth:`attach` a :class:`hil.device_side.DeviceSide` (tap + the flags of
    received frames: the tap alone sees no RTR/extended/FD bits). Thread-safe;
    :meth:`close` finalises the file (summary and footer).
    """

    def __init__(self, path: str | Path, *, metadata: dict[str, Any] | None = None,
                 compression: str = "zstd", chunk_size: int = CHUNK_SIZE,
                 chunk_max_age_s: float = CHUNK_MAX_AGE_S, max_queue: int = MAX_QUEUE,
                 message_index: bool = False):
        self.path = Path(path)
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        except OSError as err:
            raise RecordError(f"{path}: cannot write the recording: {err.strerror}") from None
        self._writer = _ChunkedWriter(self._file, compression, chunk_size, message_index)
        self.chunk_max_age_s = chunk_max_age_s
        self.max_queue = max_queue
        self._q: collections.deque = collections.deque()
        self._lock = threading.Lock()
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, int] = {}
        self._prefixes: dict[int, tuple[bytes, bytes]] = {}
        self._closed = False
        self._error: BaseException | None = None
        self._detach: list[Callable[[], None]] = []
        self._sides: list = []  # device sides attached (their real-time account, on close)
        self.stats = {"frames": 0, "messages": 0, "backpressure_waits": 0, "syncs": 0}
        self._writer.start(f"hil-record {_version('hil-fieldbus')}")
        self._add_schema(CAN_SCHEMA_NAME, CAN_FRAME_SCHEMA, in_chunk=False)
        self._add_schema(HOST_VALUES_SCHEMA_NAME, HOST_VALUES_SCHEMA, in_chunk=False)
        meta = {k: v if isinstance(v, str) else json.dumps(v)
                for k, v in (metadata or {}).items()}
        self._writer.add_metadata(METADATA_NAME, {"format_version": FORMAT_VERSION, **meta})
        self._file.flush()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hil-record", daemon=True)
        self._thread.start()

    # --- channels --------------------------------------------------------------------------
    def record_world(self, side, rate_hz: float = WORLD_RATE_HZ) -> None:
        """Record each device's physical truth (``world_state()``, what telemetry
        publishes) on ``/world/<node>`` at ``rate_hz`` of device time, after each step."""
        writers = [(device, self.channel(f"/world/{device.node_id}", WORLD_SCHEMA_NAME,
                                         WORLD_SCHEMA)) for device in side.devices]
        period_us = round(1e6 / rate_hz)
        due = [0]

        def record(now_us: int) -> None:
            if now_us < due[0]:
                return
            due[0] = now_us + period_us
            for device, write in writers:
                write(now_us * 1000, {"node": device.node_id, "kind": device.kind,
                                      "values": device.world_state()})

        side.observers.append(record)


    def _add_schema(self, name: str, schema: dict, in_chunk: bool) -> int:
        if name not in self._schemas:
            self._schemas[name] = len(self._schemas) + 1
            self._writer.add_schema(self._schemas[name], name, schema, in_chunk)
        return self._schemas[name]

    def _channel(self, topic: str, schema_name: str, schema: dict) -> _Channel:
        """Register a channel: through the queue, so it precedes its first message in the file."""
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                channel = _Channel(len(self._channels) + 1, topic, schema_name)
                self._channels[topic] = channel
                self._q.append(("channel", channel, schema))
            elif channel.schema_name != schema_name:
                raise ValueError(f"topic {topic} already has schema {channel.schema_name}")
            return channel

    def bus_tap(self, bus: str, dispatcher=None) -> Callable[[int, str, int, bytes], None]:
        """A dispatcher tap ``tap(t_us, direction, can_id, data)`` recording onto ``/can/<bus>``.

        With the ``dispatcher`` it taps, received frames keep their flags
        (extended, RTR, error, FD: ``dispatcher.current_rx``); frames recorded
        by a bare tap are classic data frames with 11-bit IDs.
        """
        channel = self._channel(f"/can/{bus}", CAN_SCHEMA_NAME, CAN_FRAME_SCHEMA)
        self._prefixes[channel.id] = tuple(
            b'{"bus":%s,"direction":"%s","id":' % (json.dumps(bus).encode(), d)
            for d in (b"rx", b"tx"))
        append, now, q, limit = self._q.append, time.time_ns, self._q, self.max_queue
        ch = channel.id
        wait = self._backpressure
        if dispatcher is None:
            def tap(t_us: int, direction: str, can_id: int, data: bytes) -> None:
                append((ch, t_us, now(), direction, can_id, data, None))
                if len(q) > limit:
                    wait()
        else:
            def tap(t_us: int, direction: str, can_id: int, data: bytes) -> None:
                append((ch, t_us, now(), direction, can_id, data,
                        dispatcher.current_rx if direction == "rx" else None))
                if len(q) > limit:
                    wait()
        return tap

    def attach(self, side, bus: str) -> None:
        """Record every frame of a device side, flags included (call before ``side.start()``)."""
        dispatcher = side.dispatcher
        self._sides.append(side)  # its real-time account goes into the end record
        tap = self.bus_tap(bus, dispatcher)
        dispatcher.taps.append(tap)

        def detach() -> None:
            if tap in dispatcher.taps:
                dispatcher.taps.remove(tap)

        self._detach.append(detach)

    def channel(self, topic: str, schema_name: str, schema: dict
                ) -> Callable[[int, Any], None]:
        """A JSON channel of its own (telemetry): returns ``write(log_time_ns, obj)``."""
        ch = self._channel(topic, schema_name, schema).id

        def write(log_time_ns: int, obj: Any) -> None:
            payload = obj if isinstance(obj, bytes) else json.dumps(
                obj, separators=(",", ":")).encode()
            self._q.append((ch, int(log_time_ns), time.time_ns(), payload))
            if len(self._q) > self.max_queue:
                self._backpressure()

        return write

    def host_values_writer(self) -> Callable[[int, float, dict], None]:
        """``write(cycle, t_s, values)`` onto ``/host/values`` (for ``HostLoop.observers``).

        Encoded with a template per key set (a cycle's values cost ~2 µs, not a
        json.dumps); non-finite values go through json.dumps (as NaN/Infinity).
        """
        ch = self._channel(HOST_VALUES_TOPIC, HOST_VALUES_SCHEMA_NAME, HOST_VALUES_SCHEMA).id
        cache: dict = {"keys": None, "template": b""}
        append, now, q = self._q.append, time.time_ns, self._q

        def host_values(cycle: int, t_s: float, values: dict) -> None:
            keys = tuple(values)
            if keys != cache["keys"]:
                body = b",".join(json.dumps(k).encode().replace(b"%", b"%%") + b":%r"
                                 for k in keys)
                cache["keys"] = keys
                cache["template"] = b'{"cycle":%d,"t_s":%r,"values":{' + body + b"}}"
            nums = tuple(values.values())
            try:
                if not all(map(math.isfinite, nums)):
                    raise ValueError
                payload = cache["template"] % (cycle, float(t_s), *map(float, nums))
            except (TypeError, ValueError):
                payload = json.dumps({"cycle": cycle, "t_s": t_s, "values": values},
                                     separators=(",", ":")).encode()
            append((ch, round(t_s * 1e9), now(), payload))
            if len(q) > self.max_queue:
                self._backpressure()

        return host_values

    # --- writer thread ---------------------------------------------------------------------
    def _backpressure(self) -> None:
        self.stats["backpressure_waits"] += 1
        low = self.max_queue // 2
        while len(self._q) > low and self._thread.is_alive() and self._error is None:
            time.sleep(0.0005)

    def _run(self) -> None:
        try:
            while not self._stop.wait(POLL_S):
                self._drain()
                w = self._writer
                if w.n_in_chunk and time.monotonic() - w.chunk_opened_at >= self.chunk_max_age_s:
                    w.finish_chunk()
            self._drain()
        except BaseException as err:  # noqa: BLE001 - reported by close()
            self._error = err
            log.exception("recording to %s failed", self.path)

    def _drain(self) -> None:
        q, w = self._q, self._writer
        popleft, add, b64 = q.popleft, w.add_message, _b64
        prefixes = self._prefixes
        channels = {c.id: c for c in self._channels.values()}
        seqs: dict[int, int] = {}
        n_frames = n_other = n_syncs = 0
        chunk_size = w.chunk_size
        while q:
            item = popleft()
            if len(item) == 7:
                ch, t_us, wall, direction, can_id, data, msg = item
                if msg is None or not (msg.is_extended_id or msg.is_remote_frame
                                       or msg.is_error_frame or msg.is_fd):
                    payload = b'%s%d,"extended":false,"remote":false,"error":false,"fd":false,' \
                              b'"brs":false,"dlc":%d,"data":"%s"}' % (
                                  prefixes[ch][direction == "tx"], can_id, len(data), b64(data))
                else:
                    payload = b'%s%d,"extended":%s,"remote":%s,"error":%s,"fd":%s,"brs":%s,' \
                              b'"dlc":%d,"data":"%s"}' % (
                                  prefixes[ch][direction == "tx"], can_id,
                                  *(b"true" if f else b"false" for f in (
                                      msg.is_extended_id, msg.is_remote_frame,
                                      msg.is_error_frame, msg.is_fd, msg.bitrate_switch)),
                                  _dlc_code(msg.dlc), b64(b"" if msg.is_remote_frame else data))
                seq = seqs.get(ch)
                if seq is None:
                    seq = channels[ch].seq
                add(ch, seq & 0xFFFFFFFF, t_us * 1000, wall, payload)
                seqs[ch] = seq + 1
                n_frames += 1
                if can_id == SYNC_ID and direction == "rx":
                    n_syncs += 1
            elif item[0] == "channel":
                _tag, channel, schema = item
                schema_id = self._add_schema(channel.schema_name, schema, in_chunk=True)
                w.add_channel(channel.id, schema_id, channel.topic, in_chunk=True)
                channels[channel.id] = channel
                continue
            else:
                ch, log_ns, wall, payload = item
                seq = seqs.get(ch, channels[ch].seq)
                add(ch, seq & 0xFFFFFFFF, log_ns, wall, payload)
                seqs[ch] = seq + 1
                n_other += 1
            if len(w.buf) >= chunk_size:
                w.finish_chunk()
        for ch, seq in seqs.items():
            channels[ch].seq = seq
        self.stats["frames"] += n_frames
        self.stats["syncs"] += n_syncs
        self.stats["messages"] += n_frames + n_other

    def close(self, end: str | None = None) -> None:
        """Write the rest, how the recording ended, the summary and the footer; raises
        RecordError if writing failed. ``end`` (one of :data:`RECORDING_ENDS`) defaults to
        ``interrupted`` while an exception unwinds the caller, else ``complete``."""
        if self._closed:
            return
        if end is None:
            end = "interrupted" if sys.exc_info()[0] is not None else "complete"
        if end not in RECORDING_ENDS:
            raise ValueError(f"end {end!r}; accepted: {', '.join(RECORDING_ENDS)}")
        self._closed = True
        for detach in self._detach:
            detach()
        self._stop.set()
        self._thread.join()
        try:
            if self._error is None:
                self._drain()
                self._writer.add_metadata(END_METADATA_NAME, {
                    "end": end, "syncs": str(self.stats["syncs"]),
                    "frames": str(self.stats["frames"]), **self._timing_fields()})
                self._writer.finish()
                os.fsync(self._file.fileno())
        except OSError as err:
            self._error = err
        finally:
            self._file.close()
        if self._error is not None:
            raise RecordError(f"{self.path}: recording failed: {self._error}; the file holds "
                              "the chunks written before") from self._error

    def _timing_fields(self) -> dict[str, str]:
        """``timing.<count>`` of the real-time ticker of the first side attached (none in
        stepped time): :meth:`hil.clock.Ticker.counts`, as MCAP metadata strings."""
        for side in self._sides:
            ticker = getattr(side, "ticker", None)
            if ticker is not None:
                return {f"timing.{k}": str(v) for k, v in ticker.counts().items()}
        return {}

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close("interrupted" if exc[0] is not None else None)


# --- metadata ---------------------------------------------------------------------------------
def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


REPO_ROOT = Path(__file__).resolve().parents[2]


def portable_path(path: str | Path) -> str:
    """A path as recorded: relative to the repository when inside it, else absolute."""
    p = Path(path).resolve()
    try:
        return p.relative_to(REPO_ROOT).as_posix()
    except ValueError:
        return str(p)


def base_metadata(*, cell, stepped: bool, bus: str, command_line: list[str] | None = None,
                  scenario=None, cell_file: str | Path | None = None, seed: int | None = None,
                  duration_s: float | None = None) -> dict[str, str]:
    """The ``hil.recording`` metadata: what a replay needs to rebuild the run."""
    import hashlib
    import platform

    meta = {
        "cell": cell.name,
        "cycle_us": str(cell.cycle_us),
        "time_mode": "stepped" if stepped else "realtime",
        "bus": bus,
        "nodes": json.dumps({str(d.node_id): d.kind for d in cell.devices}),
        "command_line": json.dumps(sys.argv if command_line is None else command_line),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "versions": json.dumps({
            "hil-fieldbus": _version("hil-fieldbus"), "python": platform.python_version(),
            "python-can": _version("python-can"), "canopen": _version("canopen"),
            "mcap": _version("mcap"), "zstandard": _version("zstandard"),
            "numpy": _version("numpy")}),
    }
    source = scenario.path if scenario is not None else cell_file
    if source is not None:
        meta["scenario" if scenario is not None else "cell_file"] = portable_path(source)
        meta["source_sha256"] = hashlib.sha256(Path(source).read_bytes()).hexdigest()
    if scenario is not None:
        meta["scenario_name"] = scenario.name
        meta["program"] = scenario.program
        meta["seed"] = str(scenario.seed if seed is None else seed)
        meta["duration_s"] = repr(float(scenario.duration_s if duration_s is None else duration_s))
    return meta


# --- reading ----------------------------------------------------------------------------------
MAX_CHUNK_BYTES = 64 << 20  # uncompressed bytes of one chunk a reader accepts (--max-chunk-mib)
MAX_RECORD_BYTES = 16 << 20  # bytes of any other record (--max-record-mib)
_OP_NAMES = {_OP_HEADER: "Header", _OP_FOOTER: "Footer", _OP_SCHEMA: "Schema",
             _OP_CHANNEL: "Channel", _OP_MESSAGE: "Message", _OP_CHUNK: "Chunk",
             _OP_MESSAGE_INDEX: "Message Index", _OP_CHUNK_INDEX: "Chunk Index",
             _OP_STATISTICS: "Statistics", _OP_METADATA: "Metadata",
             _OP_METADATA_INDEX: "Metadata Index", _OP_SUMMARY_OFFSET: "Summary Offset",
             _OP_DATA_END: "Data End"}
_OP_ATTACHMENT, _OP_ATTACHMENT_INDEX = 0x09, 0x0A
# records this reader never uses: skipped unread (an attachment may be large and is no frame)
_SKIPPED_IN_DATA = frozenset((_OP_MESSAGE_INDEX, _OP_ATTACHMENT))
_SKIPPED_IN_SUMMARY = frozenset((_OP_CHUNK_INDEX, _OP_MESSAGE_INDEX, _OP_SUMMARY_OFFSET,
                                 _OP_ATTACHMENT_INDEX))


def _mib(n: int) -> str:
    return f"{n / (1 << 20):g} MiB"


@dataclass(frozen=True)
class ReadLimits:
    """How large a record a reader accepts from a file (see the module docstring)."""

    chunk_bytes: int = MAX_CHUNK_BYTES  # declared uncompressed size of one chunk
    record_bytes: int = MAX_RECORD_BYTES  # any other record, in the file or in a chunk


@dataclass
class McapMessage:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes
    offset: int = 0  # byte of the file: the Message record, or the Chunk holding it
    chunk_pos: int | None = None  # byte of the uncompressed chunk where the record starts

    @property
    def where(self) -> str:
        """Where the record is, for error messages."""
        if self.chunk_pos is None:
            return f"Message record at byte {self.offset}"
        return (f"Message record at byte {self.chunk_pos} of the chunk at byte {self.offset} "
                "(uncompressed)")


class _Fields:
    """Bounds-checked little-endian fields of one record body (MCAP serialisation)."""

    def __init__(self, body, where: str):
        self.body, self.pos, self.where = body, 0, where

    def _take(self, n: int, what: str):
        if n > len(self.body) - self.pos:
            raise RecordingFormatError(
                f"{self.where}: {what} ({n} bytes at byte {self.pos} of the body) runs past "
                f"the end of the record ({len(self.body)} bytes)")
        start = self.pos
        self.pos += n
        return self.body[start:self.pos]

    def number(self, fmt: str, what: str) -> int:
        return struct.unpack("<" + fmt, self._take(struct.calcsize(fmt), what))[0]

    def blob(self, what: str, prefix: str = "I"):
        return self._take(self.number(prefix, f"the length of {what}"), what)

    def text(self, what: str) -> str:
        raw = self.blob(what)
        try:
            return bytes(raw).decode()
        except UnicodeDecodeError:
            raise RecordingFormatError(f"{self.where}: {what} is not UTF-8") from None

    def mapping(self, what: str) -> dict[str, str]:
        inner = _Fields(self.blob(what), f"{self.where}, {what}")
        out = {}
        while inner.pos < len(inner.body):
            key = inner.text("a key")
            out[key] = inner.text(f"the value of {key!r}")
        return out


def _decompress(where: str, compression: str, data, size: int, limit: int) -> bytes:
    """A chunk's records, inflated at most to ``size`` (its declared size) + 1 byte: a chunk
    that inflates further is refused after that one byte, whatever its real size."""
    if size > limit:
        raise RecordingFormatError(
            f"{where}: declares {size} uncompressed bytes, past the limit of {_mib(limit)} "
            "(raise it with --max-chunk-mib)")
    if compression == "":
        out = bytes(data)
    elif compression == "zstd":
        import zstandard

        try:
            reader = zstandard.ZstdDecompressor(max_window_size=max(limit, 8 << 20)).stream_reader(
                bytes(data), read_across_frames=True)
            parts, n = [], 0
            while n <= size:
                part = reader.read(size + 1 - n)
                if not part:
                    break
                parts.append(part)
                n += len(part)
            out = b"".join(parts)
        except zstandard.ZstdError as err:
            raise RecordingFormatError(f"{where}: corrupt zstd data ({err})") from None
    elif compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise RecordingFormatError(f"{where}: lz4-compressed chunk; reading it needs the "
                                       "lz4 package (pip install lz4)") from None
        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1)
        except RuntimeError as err:
            raise RecordingFormatError(f"{where}: corrupt lz4 data ({err})") from None
    else:
        raise RecordingFormatError(f"{where}: unsupported chunk compression {compression[:40]!r}"
                                   "; accepted: zstd, lz4, none")
    if len(out) > size:
        raise RecordingFormatError(f"{where}: inflates past the {size} uncompressed bytes it "
                                   "declares (refused there)")
    if len(out) < size:
        raise RecordingFormatError(f"{where}: inflates to {len(out)} bytes, not the {size} "
                                   "uncompressed bytes it declares")
    return out


class McapFile:
    """An MCAP file read front to back, in file order, tolerating a missing end.

    Opening reads the summary when the file has one (channels, schemas,
    metadata, per-channel counts), else the records before the first chunk.
    :meth:`messages` then yields every message in file order. Each record is
    length-checked against the file size: a record cut short (the recorder was
    killed) ends the reading, after every complete chunk, with ``truncated``
    set to the reason; chunk CRCs are checked.

    The file is untrusted input. Every field is bounds-checked; a chunk is
    inflated by streaming, never past its declared uncompressed size, and one
    that declares more than ``limits.chunk_bytes`` (64 MiB, 64 times what our
    writer puts in a chunk) is refused before inflating; any other record
    longer than ``limits.record_bytes`` (16 MiB; our largest are a few KiB) is
    refused before it is read. Whatever is wrong raises
    :class:`RecordingFormatError`, one line naming the record and its byte
    offset (in the file, or in the uncompressed chunk and the chunk's offset).
    """

    def __init__(self, path: str | Path, limits: ReadLimits | None = None):
        self.path = Path(path)
        limits = limits or ReadLimits()
        self.max_chunk_bytes = limits.chunk_bytes
        self.max_record_bytes = limits.record_bytes
        self.channels: dict[int, tuple[str, int, str]] = {}  # id -> topic, schema id, encoding
        self.schemas: dict[int, tuple[str, str, bytes]] = {}  # id -> name, encoding, data
        self.metadata: dict[str, dict[str, str]] = {}
        self.metadata_at: dict[str, int] = {}  # name -> byte of its Metadata record
        self.channel_counts: dict[int, int] | None = None  # from the summary statistics
        self.complete_chunks = 0
        self.truncated: str | None = None
        self.has_footer = False
        self._want: str | None = None
        try:
            self._f = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        except FileNotFoundError:
            raise RecordingFormatError(f"{self.path}: file not found") from None
        except OSError as err:
            raise RecordingFormatError(f"{self.path}: cannot read: {err.strerror}") from None
        try:
            self.size = os.fstat(self._f.fileno()).st_size
            if self._f.read(8) != MAGIC:
                raise RecordingFormatError(f"{self.path}: not an MCAP file (no MCAP magic)")
            if not self._read_summary():
                for opcode, body, at in self._records(8, skip=_SKIPPED_IN_DATA):
                    if opcode in (_OP_CHUNK, _OP_MESSAGE, _OP_FOOTER):
                        break
                    self._handle(opcode, body, None, at)
                self.truncated = None  # decided by messages()
        except BaseException:
            self._f.close()
            raise

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "McapFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def topics(self, schema_name: str) -> list[int]:
        """Channel IDs whose schema has this name."""
        return [cid for cid, (_t, sid, _e) in self.channels.items()
                if sid in self.schemas and self.schemas[sid][0] == schema_name]

    def _where(self, opcode: int, at: int, chunk_at: int | None = None) -> str:
        name = _OP_NAMES.get(opcode, f"opcode 0x{opcode:02X}")
        if chunk_at is None:
            return f"{self.path}: {name} record at byte {at}"
        return f"{self.path}: {name} record at byte {at} of the chunk at byte {chunk_at} " \
               "(uncompressed)"

    def _read_summary(self) -> bool:
        if self.size < 8 + 9 + 20 + 8:
            return False
        footer_at = self.size - 37
        self._f.seek(footer_at)
        tail = self._f.read(37)
        if tail[-8:] != MAGIC or tail[0] != _OP_FOOTER:
            return False
        summary_start, _offset_start, _crc = struct.unpack_from("<QQI", tail, 9)
        if not summary_start:
            return False
        if not 8 <= summary_start <= footer_at:
            raise RecordingFormatError(f"{self.path}: Footer record at byte {footer_at}: summary "
                                       f"start {summary_start} is outside the file")
        self.has_footer = True
        metadata_offsets = []
        for opcode, body, at in self._records(summary_start, footer_at, _SKIPPED_IN_SUMMARY):
            if opcode == _OP_METADATA_INDEX:
                fields = _Fields(body, self._where(opcode, at))
                metadata_offsets.append((fields.number("Q", "offset"), fields.number("Q", "length"),
                                         fields.where))
            else:
                self._handle(opcode, body, None, at)
        for offset, n, where in metadata_offsets:
            if not 8 <= offset <= footer_at - 9 or n < 9:
                raise RecordingFormatError(f"{where}: points at byte {offset} ({n} bytes), "
                                           "where the file has no Metadata record")
            found = self._records(offset, offset + n, section="the length its index gives")
            opcode, body, at = next(found, (None, None, None))
            if opcode != _OP_METADATA:
                raise RecordingFormatError(f"{where}: points at byte {offset}, where the file "
                                           "has no Metadata record")
            self._handle(opcode, body, None, at)
        return True

    def _records(self, pos: int, end: int | None = None, skip=frozenset(),
                 section: str = "the summary") -> Iterator[tuple[int, memoryview, int]]:
        """(opcode, body, file offset) of each record from ``pos`` (to ``end``: ``section``)."""
        f = self._f
        f.seek(pos)
        limit_end = self.size if end is None else end
        while True:
            if end is not None and pos >= end:
                return
            head = f.read(9)
            if len(head) < 9:
                if end is not None:
                    raise RecordingFormatError(f"{self.path}: record at byte {pos} runs past "
                                               f"the end of {section} (byte {end})")
                self.truncated = "the file ends without a footer (was the recorder killed?)"
                return
            opcode, length = struct.unpack("<BQ", head)
            limit = (self.max_chunk_bytes + (self.max_chunk_bytes >> 7) + (1 << 16)
                     if opcode == _OP_CHUNK else self.max_record_bytes)
            if length > limit and opcode not in skip:
                flag = "--max-chunk-mib" if opcode == _OP_CHUNK else "--max-record-mib"
                raise RecordingFormatError(
                    f"{self._where(opcode, pos)}: {length} bytes long, past the limit of "
                    f"{_mib(limit)} (raise it with {flag})")
            if pos + 9 + length > limit_end:
                if end is not None:
                    raise RecordingFormatError(
                        f"{self._where(opcode, pos)}: {length} bytes long, runs past the end "
                        f"of {section} (byte {end})")
                self.truncated = (f"its last record (opcode 0x{opcode:02X}, {length} bytes) is "
                                  f"cut short at byte {self.size} (was the recorder killed?)")
                return
            at = pos
            pos += 9 + length
            if opcode in skip:
                f.seek(pos)
                continue
            body = f.read(length)
            if opcode == _OP_FOOTER:
                return
            yield opcode, memoryview(body), at

    def messages(self, schema_name: str | None = None) -> Iterator[McapMessage]:
        """Every message (on channels with this schema, if given) in file order."""
        self.complete_chunks = 0
        self._want = schema_name
        channels = None if schema_name is None else set(self.topics(schema_name))
        out: list[McapMessage] = []
        for opcode, body, at in self._records(8, skip=_SKIPPED_IN_DATA):
            if opcode == _OP_DATA_END:
                break
            self._handle(opcode, body, out, at, channels)
            if out:
                yield from out
                out.clear()

    def _handle(self, opcode: int, body, out: list | None, at: int, channels=None,
                chunk_at: int | None = None) -> None:
        if opcode not in (_OP_MESSAGE, _OP_CHUNK, _OP_SCHEMA, _OP_CHANNEL, _OP_METADATA,
                          _OP_STATISTICS):
            return
        fields = _Fields(body, self._where(opcode, at, chunk_at))
        if opcode == _OP_MESSAGE:
            if out is not None:
                channel_id, seq, log_time, pub = (fields.number(t, w) for t, w in (
                    ("H", "channel ID"), ("I", "sequence"), ("Q", "log time"),
                    ("Q", "publish time")))
                if channels is None or channel_id in channels:
                    out.append(McapMessage(channel_id, seq, log_time, pub, bytes(body[22:]),
                                           at if chunk_at is None else chunk_at, 
                                           None if chunk_at is None else at))
        elif opcode == _OP_CHUNK:
            if out is None:
                return
            if chunk_at is not None:
                raise RecordingFormatError(f"{fields.where}: a chunk inside a chunk")
            for what in ("message start time", "message end time"):
                fields.number("Q", what)
            usize = fields.number("Q", "uncompressed size")
            crc = fields.number("I", "uncompressed CRC")
            compression = fields.text("the compression name")
            records = fields.blob("the records", prefix="Q")
            data = _decompress(fields.where, compression, records, usize, self.max_chunk_bytes)
            if crc and zlib.crc32(data) != crc:
                raise RecordingFormatError(f"{fields.where}: chunk {self.complete_chunks} fails "
                                           "its CRC (corrupt file)")
            self._chunk(data, out, channels, at)
            self.complete_chunks += 1
        elif opcode == _OP_SCHEMA:
            sid = fields.number("H", "schema ID")
            name = fields.text("the schema name")
            enc = fields.text("the schema encoding")
            self.schemas[sid] = (name, enc, bytes(fields.blob("the schema data")))
        elif opcode == _OP_CHANNEL:
            cid = fields.number("H", "channel ID")
            sid = fields.number("H", "schema ID")
            topic = fields.text("the topic")
            enc = fields.text("the message encoding")
            fields.mapping("the channel metadata")
            self.channels[cid] = (topic, sid, enc)
            if channels is not None and self.schemas.get(sid, ("",))[0] == self._want:
                channels.add(cid)
        elif opcode == _OP_METADATA:
            name = fields.text("the metadata name")
            self.metadata[name] = fields.mapping(f"metadata {name[:40]!r}")
            self.metadata_at[name] = at
        elif opcode == _OP_STATISTICS:
            fields._take(42, "the counts and times")
            counts = _Fields(fields.blob("the channel message counts"), fields.where)
            if len(counts.body) % 10:
                raise RecordingFormatError(f"{fields.where}: channel message counts of "
                                           f"{len(counts.body)} bytes, not a multiple of 10")
            self.channel_counts = dict(struct.iter_unpack("<HQ", counts.body))

    def _chunk(self, data: bytes, out: list, channels, chunk_at: int) -> None:
        pos, end = 0, len(data)
        unpack = struct.unpack_from
        append = out.append
        max_record = self.max_record_bytes
        while pos < end:
            if end - pos < 9:
                raise RecordingFormatError(f"{self.path}: record at byte {pos} of the chunk at "
                                           f"byte {chunk_at} (uncompressed) is cut short by the "
                                           "chunk's end")
            opcode, length = unpack("<BQ", data, pos)
            body_start = pos + 9
            if length > end - body_start or length > max_record:
                raise RecordingFormatError(
                    f"{self._where(opcode, pos, chunk_at)}: {length} bytes long, runs past the "
                    f"end of its chunk ({end} bytes)" if length <= max_record else
                    f"{self._where(opcode, pos, chunk_at)}: {length} bytes long, past the limit "
                    f"of {_mib(max_record)} (raise it with --max-record-mib)")
            if opcode == _OP_MESSAGE and length >= 22:
                channel_id, seq, log_time, pub = unpack("<HIQQ", data, body_start)
                if channels is None or channel_id in channels:
                    append(McapMessage(channel_id, seq, log_time, pub,
                                       data[body_start + 22:body_start + length], chunk_at, pos))
            else:
                self._handle(opcode, memoryview(data)[body_start:body_start + length], out, pos,
                             channels, chunk_at)
            pos = body_start + length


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
        return f"'direction': expected \"rx\" or \"tx\", got {json.dumps(obj['direction'])[:40]}"
    top = 0x1FFFFFFF if obj["extended"] else 0x7FF
    if not 0 <= obj["id"] <= top:
        return f"'id': expected 0..0x{top:X} ({'29' if obj['extended'] else '11'}-bit), " \
               f"got {obj['id']}"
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
        raise RecordingFormatError(f"{where + ': ' if where else ''}{CAN_SCHEMA_NAME} payload "
                                   f"{problem}")
    return obj


def _payload_problem(obj: dict, data: bytes) -> str | None:
    if len(data) > (64 if obj["fd"] else 8):
        return (f"'data': {len(data)} bytes, more than a "
                f"{'CAN FD' if obj['fd'] else 'classic'} frame carries "
                f"({64 if obj['fd'] else 8})")
    if obj["remote"]:
        if data or obj["dlc"] > 8:
            return "remote frame with data or a DLC above 8"
    elif obj["dlc"] != _dlc_code(len(data)):
        return f"'dlc' {obj['dlc']} does not match its {len(data)} data bytes " \
               f"(expected {_dlc_code(len(data))})"
    return None


def iter_frames(path: str | Path, limits: ReadLimits | None = None
                ) -> Iterator[tuple[McapMessage, dict]]:
    """(message, decoded frame) of every CAN frame channel of a recording, in file order."""
    with McapFile(path, limits) as mcap:
        for msg in mcap.messages(CAN_SCHEMA_NAME):
            yield msg, decode_frame(msg.data, f"{mcap.path}: {msg.where}")
