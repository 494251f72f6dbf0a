"""The hardened MCAP reader: every recording is untrusted input, read front to back.

Why our own reader and not the ``mcap`` library's. A recording may come from anywhere
(``hil dump``, ``hil replay``, a truth log read back), and the library cannot bound what a
file makes it allocate: its readers read a record's declared length in one piece and
inflate a chunk to the size the chunk declares. This reader checks every length against
the record holding it and refuses, with one line naming the record and its byte offset
(:class:`RecordingFormatError`; ``hil dump``/``hil replay`` exit 2), instead of allocating
or raising anything else. Limits (:class:`ReadLimits`; ``--max-chunk-mib`` and
``--max-record-mib`` raise them): a chunk may declare at most ``MAX_CHUNK_BYTES`` (64 MiB)
uncompressed, 64 times the 1 MiB the recorder closes a chunk at; any other record at most
``MAX_RECORD_BYTES`` (16 MiB; ours are a few KiB). zstd and lz4 chunks are inflated by
streaming and never past their declared size + 1 byte, so a zip bomb costs at most that
much memory and time whatever it would inflate to.

Files cut short. The recorder may be killed (SIGKILL) mid-write: without a summary and
footer the file is read record by record up to its last complete chunk, and
``truncated`` says why it stops (a record cut short, or a Chunk still marked unfinished:
:data:`UNFINISHED_LENGTH`). (The ``mcap`` library's non-seeking ``StreamReader`` reads
such files too, its default seeking reader does not; the tests use the StreamReader to
check what we write, never at run time.)
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT = 0x06, 0x07, 0x08, 0x09
OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX = 0x0A, 0x0B, 0x0C, 0x0D
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F


#: the length foxglove-sdk's writer (the mcap crate) gives a Chunk record while it streams
#: the chunk's data, patched when the chunk is finished: a file killed then ends in it
UNFINISHED_LENGTH = (1 << 64) - 1


class RecordingFormatError(ValueError):
    """A file that is not a readable MCAP recording (the CLI answers exit code 2)."""


MAX_CHUNK_BYTES = 64 << 20  # uncompressed bytes of one chunk a reader accepts (--max-chunk-mib)
MAX_RECORD_BYTES = 16 << 20  # bytes of any other record (--max-record-mib)
OP_NAMES = {
    OP_HEADER: "Header",
    OP_FOOTER: "Footer",
    OP_SCHEMA: "Schema",
    OP_CHANNEL: "Channel",
    OP_MESSAGE: "Message",
    OP_CHUNK: "Chunk",
    OP_MESSAGE_INDEX: "Message Index",
    OP_CHUNK_INDEX: "Chunk Index",
    OP_STATISTICS: "Statistics",
    OP_METADATA: "Metadata",
    OP_METADATA_INDEX: "Metadata Index",
    OP_SUMMARY_OFFSET: "Summary Offset",
    OP_DATA_END: "Data End",
}
# records this reader never uses: skipped unread (an attachment may be large and is no frame)
_SKIPPED_IN_DATA = frozenset((OP_MESSAGE_INDEX, OP_ATTACHMENT))
_SKIPPED_IN_SUMMARY = frozenset(
    (OP_CHUNK_INDEX, OP_MESSAGE_INDEX, OP_SUMMARY_OFFSET, OP_ATTACHMENT_INDEX)
)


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
        return (
            f"Message record at byte {self.chunk_pos} of the chunk at byte {self.offset} "
            "(uncompressed)"
        )


class _Fields:
    """Bounds-checked little-endian fields of one record body (MCAP serialisation)."""

    def __init__(self, body, where: str):
        self.body, self.pos, self.where = body, 0, where

    def _take(self, n: int, what: str):
        if n > len(self.body) - self.pos:
            raise RecordingFormatError(
                f"{self.where}: {what} ({n} bytes at byte {self.pos} of the body) runs past "
                f"the end of the record ({len(self.body)} bytes)"
            )
        start = self.pos
        self.pos += n
        return self.body[start : self.pos]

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
            "(raise it with --max-chunk-mib)"
        )
    if compression == "":
        out = bytes(data)
    elif compression == "zstd":
        import zstandard

        try:
            reader = zstandard.ZstdDecompressor(max_window_size=max(limit, 8 << 20)).stream_reader(
                bytes(data), read_across_frames=True
            )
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
            raise RecordingFormatError(
                f"{where}: lz4-compressed chunk; reading it needs the lz4 package (pip install lz4)"
            ) from None
        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1)
        except RuntimeError as err:
            raise RecordingFormatError(f"{where}: corrupt lz4 data ({err})") from None
    else:
        raise RecordingFormatError(
            f"{where}: unsupported chunk compression {compression[:40]!r}"
            "; accepted: zstd, lz4, none"
        )
    if len(out) > size:
        raise RecordingFormatError(
            f"{where}: inflates past the {size} uncompressed bytes it declares (refused there)"
        )
    if len(out) < size:
        raise RecordingFormatError(
            f"{where}: inflates to {len(out)} bytes, not the {size} uncompressed bytes it declares"
        )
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
                    if opcode in (OP_CHUNK, OP_MESSAGE, OP_FOOTER):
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
        return [
            cid
            for cid, (_t, sid, _e) in self.channels.items()
            if sid in self.schemas and self.schemas[sid][0] == schema_name
        ]

    def _where(self, opcode: int, at: int, chunk_at: int | None = None) -> str:
        name = OP_NAMES.get(opcode, f"opcode 0x{opcode:02X}")
        if chunk_at is None:
            return f"{self.path}: {name} record at byte {at}"
        return (
            f"{self.path}: {name} record at byte {at} of the chunk at byte {chunk_at} "
            "(uncompressed)"
        )

    def _read_summary(self) -> bool:
        if self.size < 8 + 9 + 20 + 8:
            return False
        footer_at = self.size - 37
        self._f.seek(footer_at)
        tail = self._f.read(37)
        if tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
            return False
        summary_start, _offset_start, _crc = struct.unpack_from("<QQI", tail, 9)
        if not summary_start:
            return False
        if not 8 <= summary_start <= footer_at:
            raise RecordingFormatError(
                f"{self.path}: Footer record at byte {footer_at}: summary "
                f"start {summary_start} is outside the file"
            )
        self.has_footer = True
        metadata_offsets = []
        for opcode, body, at in self._records(summary_start, footer_at, _SKIPPED_IN_SUMMARY):
            if opcode == OP_METADATA_INDEX:
                fields = _Fields(body, self._where(opcode, at))
                metadata_offsets.append(
                    (fields.number("Q", "offset"), fields.number("Q", "length"), fields.where)
                )
            else:
                self._handle(opcode, body, None, at)
        for offset, n, where in metadata_offsets:
            if not 8 <= offset <= footer_at - 9 or n < 9:
                raise RecordingFormatError(
                    f"{where}: points at byte {offset} ({n} bytes), "
                    "where the file has no Metadata record"
                )
            found = self._records(offset, offset + n, section="the length its index gives")
            opcode, body, at = next(found, (None, None, None))
            if opcode != OP_METADATA:
                raise RecordingFormatError(
                    f"{where}: points at byte {offset}, where the file has no Metadata record"
                )
            self._handle(opcode, body, None, at)
        return True

    def _records(
        self, pos: int, end: int | None = None, skip=frozenset(), section: str = "the summary"
    ) -> Iterator[tuple[int, memoryview, int]]:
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
                    raise RecordingFormatError(
                        f"{self.path}: record at byte {pos} runs past "
                        f"the end of {section} (byte {end})"
                    )
                self.truncated = "the file ends without a footer (was the recorder killed?)"
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode == OP_CHUNK and length == UNFINISHED_LENGTH and end is None:
                self.truncated = (
                    f"its last chunk (at byte {pos}) was still being written "
                    "(was the recorder killed?)"
                )
                return
            limit = (
                self.max_chunk_bytes + (self.max_chunk_bytes >> 7) + (1 << 16)
                if opcode == OP_CHUNK
                else self.max_record_bytes
            )
            if length > limit and opcode not in skip:
                flag = "--max-chunk-mib" if opcode == OP_CHUNK else "--max-record-mib"
                raise RecordingFormatError(
                    f"{self._where(opcode, pos)}: {length} bytes long, past the limit of "
                    f"{_mib(limit)} (raise it with {flag})"
                )
            if pos + 9 + length > limit_end:
                if end is not None:
                    raise RecordingFormatError(
                        f"{self._where(opcode, pos)}: {length} bytes long, runs past the end "
                        f"of {section} (byte {end})"
                    )
                self.truncated = (
                    f"its last record (opcode 0x{opcode:02X}, {length} bytes) is "
                    f"cut short at byte {self.size} (was the recorder killed?)"
                )
                return
            at = pos
            pos += 9 + length
            if opcode in skip:
                f.seek(pos)
                continue
            body = f.read(length)
            if opcode == OP_FOOTER:
                return
            yield opcode, memoryview(body), at

    def messages(self, schema_name: str | None = None) -> Iterator[McapMessage]:
        """Every message (on channels with this schema, if given) in file order."""
        self.complete_chunks = 0
        self._want = schema_name
        channels = None if schema_name is None else set(self.topics(schema_name))
        out: list[McapMessage] = []
        for opcode, body, at in self._records(8, skip=_SKIPPED_IN_DATA):
            if opcode == OP_DATA_END:
                break
            self._handle(opcode, body, out, at, channels)
            if out:
                yield from out
                out.clear()

    def _handle(
        self,
        opcode: int,
        body,
        out: list | None,
        at: int,
        channels=None,
        chunk_at: int | None = None,
    ) -> None:
        if opcode not in (OP_MESSAGE, OP_CHUNK, OP_SCHEMA, OP_CHANNEL, OP_METADATA, OP_STATISTICS):
            return
        fields = _Fields(body, self._where(opcode, at, chunk_at))
        if opcode == OP_MESSAGE:
            if out is not None:
                channel_id, seq, log_time, pub = (
                    fields.number(t, w)
                    for t, w in (
                        ("H", "channel ID"),
                        ("I", "sequence"),
                        ("Q", "log time"),
                        ("Q", "publish time"),
                    )
                )
                if channels is None or channel_id in channels:
                    out.append(
                        McapMessage(
                            channel_id,
                            seq,
                            log_time,
                            pub,
                            bytes(body[22:]),
                            at if chunk_at is None else chunk_at,
                            None if chunk_at is None else at,
                        )
                    )
        elif opcode == OP_CHUNK:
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
                raise RecordingFormatError(
                    f"{fields.where}: chunk {self.complete_chunks} fails its CRC (corrupt file)"
                )
            self._chunk(data, out, channels, at)
            self.complete_chunks += 1
        elif opcode == OP_SCHEMA:
            sid = fields.number("H", "schema ID")
            name = fields.text("the schema name")
            enc = fields.text("the schema encoding")
            self.schemas[sid] = (name, enc, bytes(fields.blob("the schema data")))
        elif opcode == OP_CHANNEL:
            cid = fields.number("H", "channel ID")
            sid = fields.number("H", "schema ID")
            topic = fields.text("the topic")
            enc = fields.text("the message encoding")
            fields.mapping("the channel metadata")
            self.channels[cid] = (topic, sid, enc)
            if channels is not None and self.schemas.get(sid, ("",))[0] == self._want:
                channels.add(cid)
        elif opcode == OP_METADATA:
            name = fields.text("the metadata name")
            self.metadata[name] = fields.mapping(f"metadata {name[:40]!r}")
            self.metadata_at[name] = at
        elif opcode == OP_STATISTICS:
            fields._take(42, "the counts and times")
            counts = _Fields(fields.blob("the channel message counts"), fields.where)
            if len(counts.body) % 10:
                raise RecordingFormatError(
                    f"{fields.where}: channel message counts of "
                    f"{len(counts.body)} bytes, not a multiple of 10"
                )
            self.channel_counts = dict(struct.iter_unpack("<HQ", counts.body))

    def _chunk(self, data: bytes, out: list, channels, chunk_at: int) -> None:
        pos, end = 0, len(data)
        unpack = struct.unpack_from
        append = out.append
        max_record = self.max_record_bytes
        while pos < end:
            if end - pos < 9:
                raise RecordingFormatError(
                    f"{self.path}: record at byte {pos} of the chunk at "
                    f"byte {chunk_at} (uncompressed) is cut short by the "
                    "chunk's end"
                )
            opcode, length = unpack("<BQ", data, pos)
            body_start = pos + 9
            if length > end - body_start or length > max_record:
                raise RecordingFormatError(
                    f"{self._where(opcode, pos, chunk_at)}: {length} bytes long, runs past the "
                    f"end of its chunk ({end} bytes)"
                    if length <= max_record
                    else f"{self._where(opcode, pos, chunk_at)}: {length} bytes long, "
                    f"past the limit of {_mib(max_record)} (raise it with --max-record-mib)"
                )
            if opcode == OP_MESSAGE and length >= 22:
                channel_id, seq, log_time, pub = unpack("<HIQQ", data, body_start)
                if channels is None or channel_id in channels:
                    append(
                        McapMessage(
                            channel_id,
                            seq,
                            log_time,
                            pub,
                            data[body_start + 22 : body_start + length],
                            chunk_at,
                            pos,
                        )
                    )
            else:
                self._handle(
                    opcode,
                    memoryview(data)[body_start : body_start + length],
                    out,
                    pos,
                    channels,
                    chunk_at,
                )
            pos = body_start + length
