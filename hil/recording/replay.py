"""Replaying a recording against the host program or the virtual devices, frame by frame.

``hil replay FILE [--against host|devices] [--timing original|fast]`` reads an
MCAP recording (:mod:`hil.recording.record`) or a python-can log (candump ``.log``,
Vector ``.asc`` and ``.blf``, and the other formats ``can.LogReader`` reads)
and re-runs one side of it:

- ``--against devices`` (default): the scenario's cell is rebuilt (same devices,
  same world seed) and the recorded host-to-device (``rx``) frames are fed to
  its device side one at a time. The dispatcher runs each frame to completion,
  so every frame the devices send in answer is emitted before the next is fed;
  each is compared with the next recorded device-to-host (``tx``) frame.
- ``--against host``: the scenario's host program (drivers and controllers)
  runs on an in-process bus whose other end is a replay peer. Each frame the
  host sends is compared with the next recorded ``rx`` frame; then the peer
  delivers the recorded ``tx`` frames that followed it, up to the next ``rx``
  frame (synchronously: the host loop's barrier finds its TPDOs). The boot-up
  frames recorded before the host's first frame are delivered first. The
  host loop runs until the recording has no more host frames.

Comparison. A stepped-time recording (the device clock is a multiple of the
cycle period at every frame) is compared exactly: same frames (CAN ID and
data), same order, same virtual time (the device clock; the host peer keeps it
like the devices do, one period per SYNC). A real-time recording is compared
by content and order within a tolerance window ``W`` (default 20 ms or two
cycle periods, whichever is longer, see :func:`default_window_us`;
``--window-us``; printed): a frame matches the earliest unmatched
expected frame with the same CAN ID and data whose recorded time is within
``W`` of the replay's position in the recording, so frames of one ID keep
their order and frames of different IDs may swap within ``W``. Against
devices, the replay clock follows the recorded times (it is set to each
recorded frame's time before that frame is processed), and where the recording
shows a device frame that nothing fed so far explains (a heartbeat, a timer,
an event) the devices are advanced to that time, as the real-time ticker did,
so heartbeats and timers fire where they did. The recorded time
of a frame is when the device side saw it, not the instant a device read its
clock, and ticks that sent nothing leave no trace: axes moving in a real-time
recording can come out a step apart in replay, which is reported as the
divergence it is. Record stepped runs for regression tests; real-time replays
suit set-up and protocol traffic, and the host side (which sees the recorded
device frames and so behaves the same).

The first divergence is reported (exit code 1) with the recorded frame's index
(0-based, counting the CAN frames of the recording), its time, its cycle (the
number of SYNCs recorded up to it), the CAN ID with its meaning (decoded by
:mod:`hil.protocols.canopen_decode` from the nodes' EDS), and the expected and
received bytes. A clean replay prints how many frames were compared (exit 0).
A signal (SIGINT, SIGTERM, SIGKILL) cuts a recording wherever the run is, so
the last cycle (from the last recorded SYNC on) is compared only as far as it
goes unless the recording's ``hil.recording.end`` says ``complete``
(:mod:`hil.recording.record`): a divergence there ends the replay with "recording ends
mid-cycle N (...); compared up to the last complete cycle N-1" (exit 0);
one before it still fails.

The scenario comes from the recording's metadata (``scenario``: a path
relative to the repository; seed and time mode too), but only when it
resolves inside the checkout (symlinks followed) and its SHA-256 is the
recorded ``source_sha256``: the metadata is untrusted, so any other path, or a
file changed since the recording, is refused (exit 2) with a message asking
for ``--scenario FILE``, which overrides it; python-can logs, which carry no
metadata, need it.

Untrusted input. An MCAP file is read by :class:`hil.recording.record.McapFile` (limits,
offsets: its module docstring); the metadata values used here (``nodes``:
only device kinds we ship an EDS for, ``seed``, ``time_mode``,
``command_line``) are checked on opening. A python-can log that fails to
parse, or holds a frame no CAN bus carries (ID out of range, more than 8 or
64 data bytes, a non-finite time), is refused naming its line (text formats),
its byte (BLF: each object at most ``--max-record-mib``, each zlib container
at most ``--max-chunk-mib`` inflated) or its frame (other formats). Every such
error is one line, exit 2, also when it is met inside the host program's
call stack during ``--against host``. Their timestamps are taken relative to the first frame
(a stepped run's first frame is at device time 0), and their directions from
the file's Rx/Tx flags read from the device side (``rx`` = received by the
devices) when the file has both; otherwise (plain candump logs) from the
CANopen pre-defined connection set: NMT, SYNC, TIME, RPDOs and SDO requests
go host to devices, the rest devices to host.
"""

from __future__ import annotations

import collections
import itertools
import json
import struct
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, NamedTuple

import can

from hil.clock import ReplayClock
from hil.protocols import cia301 as c
from hil.protocols.canopen_decode import CanopenDecoder, nodes_from_metadata
from hil.recording.record import (CAN_SCHEMA_NAME, END_METADATA_NAME, METADATA_NAME, REPO_ROOT, McapFile,
                        ReadLimits, RecordingFormatError, decode_frame)

PYTHON_CAN_FORMATS = {".log": "candump log", ".asc": "Vector ASC", ".blf": "Vector BLF",
                      ".csv": "python-can CSV", ".trc": "PCAN TRC", ".mf4": "ASAM MF4",
                      ".db": "python-can SQLite"}
_PYTHON_CAN_READERS = {".log": "CanutilsLogReader", ".asc": "ASCReader", ".blf": "BLFReader",
                       ".csv": "CSVReader", ".trc": "TRCReader", ".mf4": "MF4Reader",
                       ".db": "SqliteReader"}
_TEXT_FORMATS = (".log", ".asc", ".csv", ".trc")
ACCEPTED_FORMATS = ".mcap, " + ", ".join(f"{k} ({v})" for k, v in PYTHON_CAN_FORMATS.items())


REALTIME_WINDOW_US = 20_000


def default_window_us(cycle_us: int) -> int:
    """Real-time tolerance: 20 ms or two cycles, whichever is longer. A real-time device side
    ticks every ~1 ms, but a busy host thread can hold a tick back by several ms (the GIL):
    heartbeats recorded up to 16 ms late have been seen during SDO-heavy set-up."""
    return max(2 * cycle_us, REALTIME_WINDOW_US)


class ReplayUsageError(ValueError):
    """Bad input to a replay: unknown format, missing file or scenario (exit code 2)."""


class Frame(NamedTuple):
    """One recorded frame, device-side view."""

    index: int  # position among the recording's CAN frames, 0-based
    t_us: int  # device-side time (virtual in stepped time)
    direction: str  # "rx": host to devices; "tx": devices to host
    can_id: int
    data: bytes
    extended: bool = False
    remote: bool = False
    error: bool = False
    fd: bool = False
    brs: bool = False
    dlc: int | None = None
    cycle: int = 0  # SYNCs recorded up to and including this frame

    def message(self) -> can.Message:
        return can.Message(arbitration_id=self.can_id, data=self.data,
                           is_extended_id=self.extended, is_remote_frame=self.remote,
                           is_error_frame=self.error, is_fd=self.fd, bitrate_switch=self.brs,
                           dlc=self.dlc if self.remote else None)


# --- reading recordings -------------------------------------------------------------------
@dataclass
class Recording:
    path: Path
    format: str
    metadata: dict[str, str]
    total: int | None  # number of CAN frames, when known up front
    truncated: str | None = None
    _frames: Callable[[], Iterator[Frame]] | None = None
    _mcap: McapFile | None = None

    def frames(self) -> Iterator[Frame]:
        return self._frames()

    @property
    def nodes(self) -> dict[int, str]:
        return nodes_from_metadata(self.metadata.get("nodes"))

    @property
    def end(self) -> str | None:
        """How the recording says it ended (``hil.recording.end``), None when it does not."""
        if self._mcap is None:
            return None
        return self._mcap.metadata.get(END_METADATA_NAME, {}).get("end")

    def close(self) -> None:
        if self._mcap is not None:
            if self._mcap.truncated:
                self.truncated = self._mcap.truncated
            self._mcap.close()


def _host_to_devices(can_id: int) -> bool:
    """Direction by the CANopen pre-defined connection set (the host is the NMT master)."""
    if can_id in (c.NMT_ID, c.SYNC_ID, c.TIME_ID, c.GFC_ID):
        return True
    if any(base < can_id < base + 0x80 for base in c.RPDO_BASES):
        return True
    return c.SDO_RX_BASE < can_id < c.SDO_RX_BASE + 0x80


def open_recording(path: str | Path, limits: ReadLimits | None = None) -> Recording:
    """An MCAP recording or a python-can log; ReplayUsageError when it is neither.

    Both are untrusted: a malformed record, payload, line or metadata value is a
    ReplayUsageError or RecordingFormatError (exit 2) naming where it is.
    """
    path = Path(path)
    if not path.exists():
        raise ReplayUsageError(f"{path}: file not found")
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return _open_mcap(path, limits or ReadLimits())
    if suffix in PYTHON_CAN_FORMATS:
        return _open_python_can(path, limits or ReadLimits())
    raise ReplayUsageError(f"{path}: unknown file format {suffix or '(no suffix)'!r}; accepted: "
                           f"{ACCEPTED_FORMATS}")


def _known_kinds() -> set[str]:
    from hil.protocols import jr3_can
    from hil.protocols.eds import EDS_DIR

    return {p.stem for p in EDS_DIR.glob("*.eds")} | {jr3_can.KIND}


def _check_metadata(meta: dict[str, str], where: str) -> None:
    """The metadata values replay and dump use, checked before anything uses them (a device
    kind names an EDS file to open: only the kinds we ship are accepted)."""
    def bad(key: str, expected: str) -> ReplayUsageError:
        return ReplayUsageError(f"{where}, key {key!r}: expected {expected}, got "
                                f"{meta[key][:60]!r}")

    def as_json(key: str):
        try:
            return json.loads(meta[key])
        except (ValueError, RecursionError):
            return None

    if "nodes" in meta:
        kinds = _known_kinds()
        nodes = as_json("nodes")
        expected = ('a JSON object of node ID (1..127) -> device kind (one of '
                    f'{", ".join(sorted(kinds))})')
        if not isinstance(nodes, dict):
            raise bad("nodes", expected)
        for k, v in nodes.items():
            if not (k.isdigit() and 1 <= int(k) <= 127 and v in kinds):
                raise bad("nodes", expected)
    if "seed" in meta and not meta["seed"].lstrip("-").isdigit():
        raise bad("seed", "an integer")
    if "time_mode" in meta and meta["time_mode"] not in ("stepped", "realtime"):
        raise bad("time_mode", "stepped or realtime")
    if "command_line" in meta:
        words = as_json("command_line")
        if not (isinstance(words, list) and all(isinstance(w, str) for w in words)):
            raise bad("command_line", "a JSON list of strings")


def _open_mcap(path: Path, limits: ReadLimits) -> Recording:
    try:
        mcap = McapFile(path, limits)
    except RecordingFormatError as err:
        raise ReplayUsageError(str(err)) from None
    try:
        _check_metadata(mcap.metadata.get(METADATA_NAME, {}),
                        f"{path}: Metadata record at byte {mcap.metadata_at.get(METADATA_NAME)}")
    except ReplayUsageError:
        mcap.close()
        raise
    ids = mcap.topics(CAN_SCHEMA_NAME)
    if mcap.has_footer and not ids:
        mcap.close()
        raise ReplayUsageError(f"{path}: no CAN frame channel (schema {CAN_SCHEMA_NAME}) in "
                               "this MCAP file")
    if len(ids) > 1:
        topics = ", ".join(mcap.channels[i][0] for i in ids)
        mcap.close()
        raise ReplayUsageError(f"{path}: {len(ids)} buses recorded ({topics}); replay handles "
                               "recordings of one bus")
    total = None
    if mcap.channel_counts is not None and ids:
        total = mcap.channel_counts.get(ids[0], 0)
    rec = Recording(path, "mcap", dict(mcap.metadata.get(METADATA_NAME, {})), total, _mcap=mcap)

    def frames() -> Iterator[Frame]:
        cycle = 0
        for k, msg in enumerate(mcap.messages(CAN_SCHEMA_NAME)):
            f = decode_frame(msg.data, f"{path}: {msg.where}")
            if f["id"] == c.SYNC_ID and f["direction"] == "rx" and not f["extended"]:
                cycle += 1
            yield Frame(k, msg.log_time // 1000, f["direction"], f["id"], f["data"],
                        f["extended"], f["remote"], f["error"], f["fd"], f["brs"], f["dlc"],
                        cycle)
        rec.truncated = mcap.truncated

    rec._frames = frames
    return rec


class _CountedLines:
    """A text file that counts the lines python-can's text readers take (one frame a line at
    most), so a parse error can name its line."""

    def __init__(self, file):
        self._file, self.line = file, 0

    def __iter__(self):
        for line in self._file:
            self.line += 1
            yield line

    def __getattr__(self, name):
        return getattr(self._file, name)


class _BoundedReads:
    """A binary file whose reads python-can's BLF reader sizes from the file: each is capped."""

    def __init__(self, file, limit: int):
        self._file, self.limit = file, limit

    def read(self, n: int = -1) -> bytes:
        if n is None or not 0 <= n <= self.limit:
            raise RecordingFormatError(f"an object of {n} bytes, past the limit of "
                                       f"{self.limit} bytes (raise it with --max-record-mib)")
        return self._file.read(n)

    def __getattr__(self, name):
        return getattr(self._file, name)


def _message_problem(m: can.Message) -> str | None:
    """What makes a frame a python-can reader produced impossible on a CAN bus, or None."""
    import math

    top = 0x1FFFFFFF if m.is_extended_id else 0x7FF
    if not 0 <= m.arbitration_id <= top:
        return f"CAN ID 0x{m.arbitration_id:X} out of range (0..0x{top:X})"
    if len(m.data) > (64 if m.is_fd else 8):
        return f"{len(m.data)} data bytes in a {'CAN FD' if m.is_fd else 'classic'} frame"
    if m.timestamp is not None and not math.isfinite(m.timestamp):
        return f"time stamp {m.timestamp}"
    return None


def _check_blf_containers(path: Path, limits: ReadLimits) -> None:
    """Refuse a BLF whose zlib log container inflates past ``limits.chunk_bytes`` (python-can
    inflates each container whole; containers it writes hold 128 KiB). Other faults are left
    to the reader, which names them."""
    import zlib

    with open(path, "rb") as f:  # noqa: PTH123
        head = f.read(8)
        if len(head) < 8:
            return
        f.seek(struct.unpack_from("<I", head, 4)[0])
        while True:
            at = f.tell()
            header = f.read(16)  # python-can's OBJ_HEADER_BASE_STRUCT: "<4sHHLL"
            if len(header) < 16:
                return
            signature, _size, _version, obj_size, obj_type = struct.unpack("<4sHHLL", header)
            if signature != b"LOBJ" or not 16 <= obj_size <= 16 + limits.record_bytes:
                return
            body = f.read(obj_size - 16)
            f.seek(obj_size % 4, 1)
            if obj_type == 10 and len(body) >= 16 and body[0:2] == b"\x02\x00":  # zlib
                try:
                    inflated = zlib.decompressobj().decompress(body[16:], limits.chunk_bytes + 1)
                except zlib.error:
                    return
                if len(inflated) > limits.chunk_bytes:
                    raise ReplayUsageError(
                        f"{path}: byte {at}: cannot read as Vector BLF: a log container "
                        f"inflating past {limits.chunk_bytes} bytes (raise it with "
                        "--max-chunk-mib)")


def _read_python_can(path: Path, limits: ReadLimits) -> list[can.Message]:
    """Every frame of a python-can log; RecordingFormatError naming the line (text formats),
    byte (BLF) or frame (others) where it goes wrong."""
    suffix = path.suffix.lower()
    if suffix == ".blf":
        _check_blf_containers(path, limits)
    reader_cls = getattr(can, _PYTHON_CAN_READERS[suffix])
    kind = PYTHON_CAN_FORMATS[suffix]
    messages: list[can.Message] = []
    with open(path, "rb") as raw:  # noqa: PTH123
        if suffix in _TEXT_FORMATS:
            source = _CountedLines(open(path, encoding="utf-8", errors="replace"))  # noqa: SIM115
            where = lambda: f"line {source.line}"  # noqa: E731
        elif suffix == ".blf":
            source = _BoundedReads(raw, limits.record_bytes)
            where = lambda: f"byte {raw.tell()}"  # noqa: E731
        else:
            source = str(path)
            where = lambda: f"frame {len(messages)}"  # noqa: E731
        try:
            reader = reader_cls(source)
            for m in reader:
                problem = _message_problem(m)
                if problem is not None:
                    raise RecordingFormatError(problem)
                messages.append(m)
        except Exception as err:  # noqa: BLE001 - whatever the parser raises, the file is bad
            text = str(err).splitlines()[0][:120] if str(err) else type(err).__name__
            raise ReplayUsageError(f"{path}: {where()}: cannot read as {kind}: {text}") from None
        finally:
            if isinstance(source, _CountedLines):
                source.close()
    return messages


def _open_python_can(path: Path, limits: ReadLimits) -> Recording:
    messages = _read_python_can(path, limits)
    if not messages:
        raise ReplayUsageError(f"{path}: no CAN frames in the file")
    flags = {bool(m.is_rx) for m in messages}
    by_file = len(flags) == 2
    t0 = messages[0].timestamp or 0.0
    frames, cycle = [], 0
    for k, m in enumerate(messages):
        if by_file:
            direction = "rx" if m.is_rx else "tx"
        else:
            direction = "rx" if _host_to_devices(m.arbitration_id) else "tx"
        if m.arbitration_id == c.SYNC_ID and direction == "rx" and not m.is_extended_id:
            cycle += 1
        frames.append(Frame(k, round(((m.timestamp or 0.0) - t0) * 1e6), direction,
                            m.arbitration_id, bytes(m.data), m.is_extended_id,
                            m.is_remote_frame, m.is_error_frame, m.is_fd, m.bitrate_switch,
                            m.dlc, cycle))
    meta = {"directions": "file Rx/Tx flags" if by_file else "CANopen connection set",
            "bus": str(messages[0].channel) if messages[0].channel is not None else "-"}
    return Recording(path, PYTHON_CAN_FORMATS[path.suffix.lower()], meta, len(frames),
                     _frames=lambda: iter(frames))


def _trusted_scenario(rec: Recording, recorded: str) -> Path:
    """The scenario file the metadata names, if replay may open it: inside the checkout
    (symlinks resolved) and with the SHA-256 the recording gives; else ReplayUsageError."""
    import hashlib

    named = f"the scenario file named by the recording's metadata ({recorded[:200]!r})"
    path = (REPO_ROOT / recorded).resolve()
    if not path.is_relative_to(REPO_ROOT):
        raise ReplayUsageError(f"{rec.path}: {named} is outside the checkout ({REPO_ROOT}); "
                               "replay opens only scenarios inside it whose SHA-256 matches "
                               "the recording: pass --scenario FILE")
    if not path.is_file():
        raise ReplayUsageError(f"{rec.path}: {named} not found (tried {path}); "
                               "pass --scenario FILE")
    recorded_sha = rec.metadata.get("source_sha256", "")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != recorded_sha:
        why = (f"its SHA-256 is {digest[:16]}..., the recording's source_sha256 "
               f"{recorded_sha[:16] or '(none)'}..." if recorded_sha else
               "the recording gives no source_sha256 to check it against")
        raise ReplayUsageError(f"{rec.path}: {named} is not the file the recording was made "
                               f"from ({why}); pass --scenario FILE")
    return path


def resolve_scenario(rec: Recording, override: str | Path | None, *, need_program: bool):
    """The scenario a recording came from: ``--scenario``, else its metadata (only a file
    inside the checkout whose SHA-256 matches: the metadata is untrusted)."""
    from hil.config import ConfigError
    from hil.scenario import load_scenario

    if override is not None:
        path = Path(override)
        if not path.exists():
            raise ReplayUsageError(f"scenario file named by --scenario not found (tried {path})")
    else:
        recorded = rec.metadata.get("scenario") or rec.metadata.get("cell_file")
        if not recorded and rec.metadata.get("cell") == "default" and not need_program:
            from types import SimpleNamespace

            from hil.cell import default_cell  # hil up without --cell: the default cell

            return SimpleNamespace(cell=default_cell(), seed=0, path=None), None
        if not recorded:
            raise ReplayUsageError(
                f"{rec.path}: the recording names no scenario ({rec.format} files carry no "
                "metadata); pass --scenario FILE")
        path = _trusted_scenario(rec, recorded)
    try:
        scenario = load_scenario(path)
    except ConfigError as err:
        if not need_program:  # a plain cell file is enough to rebuild the devices
            from types import SimpleNamespace

            from hil.cell import parse_cell
            from hil.config import load_toml

            try:
                return SimpleNamespace(cell=parse_cell(load_toml(path), path), seed=0,
                                       path=path), path
            except ConfigError:
                pass
        hint = (" (replay --against host needs a scenario file: a cell plus its host program)"
                if need_program else "")
        raise ReplayUsageError(f"{err}{hint}") from None
    return scenario, path


# --- comparison ---------------------------------------------------------------------------
@dataclass
class Divergence:
    reason: str
    expected: Frame | None  # the recorded frame that was not matched
    got: tuple[int | None, int, bytes] | None  # what the replay produced: (time_us, id, data)
    compared: int  # frames matched before it
    context: Frame | None = None  # without an expected frame: the last recorded frame read

    @property
    def cycle(self) -> int:
        frame = self.expected or self.context
        return frame.cycle if frame is not None else 0


class _EndOfRecording(Exception):
    """A truncated recording ran out while the host was still talking: stop there."""


def _cut_cycle(rec: Recording, cycle: int, rest: Iterator[Frame]) -> int | None:
    """``cycle`` when it is the recording's last cycle and may be incomplete, else None.

    SIGINT, SIGTERM or SIGKILL stop a recording wherever the run is, so only a
    recording that says it ended ``complete`` vouches for its last cycle; a cycle
    is complete once the next SYNC was recorded. ``rest``: the frames not read yet.
    Cycle 0 (before the first SYNC) is never excused: it has no cycle to end.
    """
    if cycle < 1 or rec.end == "complete":
        return None
    if any(f.cycle > cycle for f in rest):
        return None
    return cycle


def _cut_note(rec: Recording, cycle: int) -> str:
    why = {"interrupted": "interrupted", "stopped": "the recorder was stopped"}.get(
        rec.end or "", "the file was cut short" if rec.truncated else "it does not say it "
        "ended on a cycle boundary")
    return (f"recording ends mid-cycle {cycle} ({why}); compared up to the last complete "
            f"cycle {cycle - 1}")


class _Diverged(Exception):
    """Raised inside the replay (through the host program's call stack) at a divergence."""

    def __init__(self, divergence: Divergence):
        super().__init__(divergence.reason)
        self.divergence = divergence


class Comparator:
    """Matches produced frames against expected (recorded) frames: exact or windowed."""

    def __init__(self, exact: bool, window_us: int):
        self.exact = exact
        self.window_us = window_us
        self.pending: collections.deque[Frame] = collections.deque()
        self.compared = 0
        self.context: Frame | None = None  # the last recorded frame read

    def expect(self, frame: Frame) -> None:
        self.pending.append(frame)

    def _fail(self, reason: str, expected: Frame | None, got) -> None:
        raise _Diverged(Divergence(reason, expected, got, self.compared, self.context))

    def got(self, t_us: int | None, can_id: int, data: bytes, ref_us: int | None = None) -> None:
        """A produced frame at device time ``t_us`` (``ref_us``: replay position, window mode)."""
        pending = self.pending
        if self.exact:
            if not pending:
                self._fail("unexpected frame: the recording has no frame here", None,
                           (t_us, can_id, data))
            exp = pending[0]
            if exp.can_id != can_id or exp.data != data:
                self._fail("different frame", exp, (t_us, can_id, data))
            if t_us is not None and exp.t_us != t_us:
                self._fail(f"same frame at another time ({t_us - exp.t_us:+d} us)", exp,
                           (t_us, can_id, data))
            pending.popleft()
            self.compared += 1
            return
        ref = t_us if ref_us is None else ref_us
        limit = ref + self.window_us
        for k, exp in enumerate(pending):
            if exp.t_us > limit:
                break
            if exp.can_id == can_id:
                if exp.data != data:
                    self._fail("different frame", exp, (t_us, can_id, data))
                if abs(exp.t_us - ref) > self.window_us:
                    self._fail(f"frame outside the window ({ref - exp.t_us:+d} us)", exp,
                               (t_us, can_id, data))
                del pending[k]
                self.compared += 1
                return
        self._fail(f"unexpected frame: no recorded frame with this CAN ID within "
                   f"±{self.window_us} us", pending[0] if pending else None, (t_us, can_id, data))

    def expire(self, now_us: int) -> None:
        """Window mode: recorded frames older than the window were never produced."""
        if self.pending and self.pending[0].t_us < now_us - self.window_us:
            exp = self.pending[0]
            self._fail(f"missing frame: not produced within ±{self.window_us} us", exp, None)

    def settle(self) -> None:
        """Exact mode: every expected frame so far must have been produced."""
        if self.pending:
            self._fail("missing frame: the replay produced nothing here", self.pending[0], None)


@dataclass
class ReplayResult:
    against: str
    exact: bool
    window_us: int
    frames_total: int = 0  # CAN frames read from the recording
    compared: int = 0  # frames compared
    fed: int = 0  # frames injected
    divergence: Divergence | None = None
    decoder: CanopenDecoder | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.divergence is None


def _is_stepped(frames_times: list[int], cycle_us: int) -> bool:
    return all(t % cycle_us == 0 for t in frames_times)


# --- against devices -----------------------------------------------------------------------
class _NullBus(can.BusABC):
    """Where the replayed devices send: nowhere (the dispatcher's taps see every frame)."""

    def __init__(self):
        super().__init__(channel="replay")
        self.channel_info = "replay sink"

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return None, False


def replay_devices(rec: Recording, scenario, *, stepped: bool, timing: str = "fast",
                   window_us: int | None = None, seed: int | None = None,
                   progress=None, patch_devices: Callable | None = None) -> ReplayResult:
    """Feed the recorded rx frames to a rebuilt device side; compare what it sends."""
    from hil.clock import SteppedClock
    from hil.device_side import DeviceSide
    from hil.worlds import build_world

    cell = scenario.cell
    window = default_window_us(cell.cycle_us) if window_us is None else window_us
    result = ReplayResult("devices", stepped, 0 if stepped else window)
    clock = SteppedClock(cell.cycle_us) if stepped else ReplayClock(cell.cycle_us)
    devices = cell.build(clock)
    world = build_world(cell.world, devices, scenario.seed if seed is None else seed,
                        cell.world_params)
    side = DeviceSide(_NullBus(), clock, devices, world.step if world else None)
    if patch_devices is not None:
        patch_devices(side)
    comparator = Comparator(stepped, result.window_us)
    decoder = result.decoder = CanopenDecoder(rec.nodes or {d.node_id: d.kind
                                                            for d in cell.devices})
    produced: list[tuple[int, int, bytes]] = []
    side.dispatcher.taps.append(lambda t, d, i, data: produced.append((t, i, data))
                                if d == "tx" else None)
    dispatcher = side.dispatcher
    t_wall0 = time.monotonic()

    def check(ref_us: int | None = None) -> None:
        if produced:
            batch = produced[:]
            produced.clear()
            for t, i, data in batch:
                comparator.got(t, i, data, ref_us)

    def advance(now_us: int) -> None:
        for device in side.devices:
            device.advance_to(now_us)
        if side.world_step is not None:
            side.world_step(now_us)

    fed_cycle = 0  # the cycle of the frame whose answers are being compared
    try:
        frames = rec.frames()
        lookahead: collections.deque[Frame] = collections.deque()
        exhausted = False
        first = next(frames, None)
        if first is not None:
            lookahead.append(first)
            if first.direction == "tx":
                comparator.expect(first)
            if not stepped:
                clock.set(first.t_us)  # the devices powered on when the recording began
        dispatcher.run_locked(lambda: [d.start() for d in side.devices])

        def pull_until(limit_us: float) -> None:
            nonlocal exhausted
            while not exhausted and (not lookahead or lookahead[-1].t_us <= limit_us):
                f = next(frames, None)
                if f is None:
                    exhausted = True
                    return
                lookahead.append(f)
                if f.direction == "tx":
                    comparator.expect(f)

        while True:
            pull_until(-1 if stepped else (lookahead[0].t_us if lookahead else 0) + window)
            if not lookahead:
                break
            f = lookahead.popleft()
            result.frames_total += 1
            comparator.context = f
            decoder.observe(f.can_id, f.data)
            if progress is not None and f.index % 2000 == 0:
                progress(f.index, rec.total or 0, f.t_us * 1e-6)
            if stepped:
                if f.direction == "tx":
                    continue  # already expected; compared when the next rx is fed
                check()
                comparator.settle()
                if timing == "original":
                    _sleep_until(t_wall0 + f.t_us * 1e-6)
                fed_cycle = f.cycle
                dispatcher.feed(f.message())
                result.fed += 1
            else:
                fed_cycle = f.cycle
                clock.set(f.t_us)
                if timing == "original":
                    _sleep_until(t_wall0 + f.t_us * 1e-6)
                if f.direction == "tx":
                    # a device frame nothing fed so far explains (heartbeat, timer, event): the
                    # device side ticked here; tick the replayed one at the same time
                    if any(p.index == f.index for p in comparator.pending):
                        dispatcher.run_locked(lambda: advance(clock.now_us))
                else:
                    dispatcher.feed(f.message())
                    result.fed += 1
                check(clock.now_us)
                comparator.expire(clock.now_us)
        if rec.truncated:  # the recording stops mid-answer: what comes after is not known
            del produced[len(comparator.pending):]
        check(None if stepped else clock.now_us)
        if comparator.pending:
            comparator.settle()
        if dispatcher.errors.count:
            result.notes.append(f"the replayed devices raised {dispatcher.errors.count} "
                                f"handler errors; first:\n{dispatcher.errors.first}")
    except _Diverged as err:
        div = err.divergence
        cut = _cut_cycle(rec, div.expected.cycle if div.expected is not None else fed_cycle,
                         itertools.chain(lookahead, frames))
        if cut is None:
            result.divergence = div
        else:
            result.notes.append(_cut_note(rec, cut))
    finally:
        side.stop()
        rec.close()
    result.compared = comparator.compared
    if progress is not None:
        progress(rec.total or result.frames_total, rec.total or result.frames_total)
    return result


def _sleep_until(deadline: float) -> None:
    delay = deadline - time.monotonic()
    if delay > 0:
        time.sleep(delay)


# --- against host --------------------------------------------------------------------------
class _HostPeer:
    """The other end of the host's bus during a host replay: the recording."""

    def __init__(self, rec: Recording, bus, comparator: Comparator, cycle_us: int,
                 stepped: bool, window_us: int, decoder: CanopenDecoder, progress=None):
        self.frames = rec.frames()
        self.rec = rec
        self.bus = bus
        self.comparator = comparator
        self.cycle_us = cycle_us
        self.stepped = stepped
        self.window_us = window_us
        self.decoder = decoder
        self.progress = progress
        self.clock_us = 0
        self.buffer: collections.deque[Frame] = collections.deque()  # read, not yet passed
        self.matched: set[int] = set()
        self.exhausted = False
        self.read = 0
        self.delivering = False
        self.queued: collections.deque[can.Message] = collections.deque()
        self.divergence: Divergence | None = None
        self.bad_recording: RecordingFormatError | None = None  # re-raised after the run
        self.cut_cycle: int | None = None  # the recording ran out inside this cycle

    def _pull(self) -> Frame | None:
        try:
            f = next(self.frames, None)
        except RecordingFormatError as err:  # met inside the host program: it may swallow it
            self.bad_recording = err
            self.exhausted = True
            raise
        if f is None:
            self.exhausted = True
            return None
        self.read += 1
        self.comparator.context = f
        self.decoder.observe(f.can_id, f.data)
        if self.progress is not None and f.index % 2000 == 0:
            self.progress(f.index, self.rec.total or 0, f.t_us * 1e-6)
        if f.direction == "rx":
            self.comparator.expect(f)
        self.buffer.append(f)
        return f

    def _fill(self) -> None:
        """Read ahead: the next unmatched rx frame, and (window mode) the window after it."""
        while not self.exhausted:
            head = self._cursor_rx()
            if head is not None and (self.stepped or self.buffer[-1].t_us > head.t_us
                                     + self.window_us):
                return
            self._pull()

    def _cursor_rx(self) -> Frame | None:
        for f in self.buffer:
            if f.direction == "rx" and f.index not in self.matched:
                return f
        return None

    @property
    def at_end(self) -> bool:
        """No recorded host frame is left to compare."""
        self._fill()
        return self._cursor_rx() is None

    def deliver(self) -> None:
        """Send the recorded device frames up to the next unmatched host frame."""
        self._fill()
        self.delivering = True
        try:
            while self.buffer:
                f = self.buffer[0]
                if f.direction == "rx":
                    if f.index not in self.matched:
                        return
                    self.buffer.popleft()
                    continue
                self.buffer.popleft()
                self.bus.send(f.message())
                if not self.buffer:
                    self._fill()
        finally:
            self.delivering = False
            self._flush_queued()

    def _flush_queued(self) -> None:
        while self.queued and not self.delivering:
            self.on_host_frame(self.queued.popleft())

    def on_host_frame(self, msg: can.Message) -> None:
        if self.divergence is not None:
            return
        if self.delivering:  # the host answered inside a delivery: handle it after
            self.queued.append(msg)
            return
        try:
            self._fill()
            can_id, data = msg.arbitration_id, bytes(msg.data)
            head = self._cursor_rx()
            if head is None and self.exhausted and (self.rec.truncated
                                                    or self.cut_cycle is not None):
                raise _EndOfRecording()
            if self.stepped:
                self.comparator.got(self.clock_us, can_id, data)
                self.matched.add(head.index)
                if can_id == c.SYNC_ID:
                    self.clock_us += self.cycle_us
            else:
                ref = head.t_us if head is not None else (self.buffer[-1].t_us if self.buffer
                                                          else 0)
                before = set(f.index for f in self.comparator.pending)
                self.comparator.got(None, can_id, data, ref)
                after = set(f.index for f in self.comparator.pending)
                self.matched |= before - after
        except _Diverged as err:
            self.divergence = err.divergence
            raise
        self.deliver()
        if self.exhausted and self._cursor_rx() is None:
            if self.rec.truncated:
                raise _EndOfRecording()  # what the devices answered was cut off with the file
            if can_id == c.SYNC_ID and self.comparator.context is not None:
                # the answers to the last SYNC ran out: the host would wait for the rest
                self.cut_cycle = _cut_cycle(self.rec, self.comparator.context.cycle, iter(()))
                if self.cut_cycle is not None:
                    raise _EndOfRecording()


def replay_host(rec: Recording, scenario, *, stepped: bool, timing: str = "fast",
                window_us: int | None = None, progress=None,
                patch_program: Callable | None = None) -> ReplayResult:
    """Run the scenario's host program against the recording's device frames."""
    from hil.bus import open_network
    from hil.inproc import InprocBus
    from hil.host.runner import build_host

    cell = scenario.cell
    window = default_window_us(cell.cycle_us) if window_us is None else window_us
    result = ReplayResult("host", stepped, 0 if stepped else window)
    decoder = result.decoder = CanopenDecoder(rec.nodes or {d.node_id: d.kind
                                                            for d in cell.devices})
    comparator = Comparator(stepped, result.window_us)
    channel = f"rp{uuid.uuid4().hex[:10]}"
    peer_bus = InprocBus(channel)
    network = open_network(f"inproc:{channel}")
    peer = _HostPeer(rec, peer_bus, comparator, cell.cycle_us, stepped, result.window_us,
                     decoder, progress)
    peer_bus.on_frame = peer.on_host_frame
    try:
        loop, program = build_host(scenario, network, stepped=timing != "original")
        if patch_program is not None:
            patch_program(program)
        peer.deliver()  # what the devices sent before the host's first frame (boot-up)
        try:
            program.setup()
            while not peer.at_end:
                loop.step(program.update)
            peer.deliver()
        except (_Diverged, _EndOfRecording):
            pass
        except Exception as err:  # noqa: BLE001 - the host failing is a divergence too
            if peer.divergence is None:
                head = peer._cursor_rx()
                peer.divergence = Divergence(
                    f"the host program raised {type(err).__name__}: {err}", head, None,
                    comparator.compared, comparator.context)
        if peer.divergence is None and not peer.at_end:
            head = peer._cursor_rx()
            peer.divergence = Divergence("missing frame: the host sent nothing more", head,
                                         None, comparator.compared, comparator.context)
        if peer.divergence is not None and peer.cut_cycle is None:
            peer.cut_cycle = _cut_cycle(rec, peer.divergence.cycle,
                                        itertools.chain(peer.buffer, peer.frames))
            if peer.cut_cycle is not None:
                peer.divergence = None
        if peer.cut_cycle is not None:
            result.notes.append(_cut_note(rec, peer.cut_cycle))
        result.divergence = peer.divergence
    finally:
        network.disconnect()
        peer_bus.shutdown()
        rec.close()
    if peer.bad_recording is not None:
        raise peer.bad_recording
    result.compared = comparator.compared
    result.frames_total = peer.read
    result.fed = peer.read - comparator.compared
    if progress is not None:
        progress(rec.total or result.frames_total, rec.total or result.frames_total)
    return result


# --- the whole replay, as the CLI runs it ----------------------------------------------------
def detect_stepped(rec: Recording, cycle_us: int, sample: int = 5000) -> bool:
    """Stepped when the recording says so, else when every frame time is a multiple of the
    cycle period (python-can logs; checks the first ``sample`` frames)."""
    mode = rec.metadata.get("time_mode")
    if mode in ("stepped", "realtime"):
        return mode == "stepped"
    times = []
    for f in rec.frames():
        times.append(f.t_us)
        if len(times) >= sample:
            break
    return _is_stepped(times, cycle_us)


def replay(path: str | Path, *, against: str = "devices", timing: str = "fast",
           scenario_file: str | Path | None = None, window_us: int | None = None,
           progress=None, patch_devices=None, patch_program=None,
           limits: ReadLimits | None = None) -> ReplayResult:
    rec = open_recording(path, limits)
    try:
        scenario, _path = resolve_scenario(rec, scenario_file, need_program=against == "host")
        stepped = detect_stepped(rec, scenario.cell.cycle_us)
    except BaseException:
        rec.close()
        raise
    if rec.format == "mcap":  # detect_stepped may have consumed the MCAP iterator: reopen
        rec.close()
        rec = open_recording(path, limits)
    seed = rec.metadata.get("seed")
    notes: list[str] = []
    if against == "devices":
        result = replay_devices(rec, scenario, stepped=stepped, timing=timing,
                                window_us=window_us, seed=int(seed) if seed else None,
                                progress=progress, patch_devices=patch_devices)
    elif against == "host":
        result = replay_host(rec, scenario, stepped=stepped, timing=timing, window_us=window_us,
                             progress=progress, patch_program=patch_program)
    else:
        raise ReplayUsageError(f"--against {against!r}; accepted: host, devices")
    result.notes[:0] = notes
    if rec.truncated:
        result.notes.append(f"note: {path}: {rec.truncated}; replayed the frames of its "
                            "complete chunks")
    return result


def _hex(data: bytes) -> str:
    return data.hex().upper()


def format_frame(can_id: int, data: bytes, decoder: CanopenDecoder | None) -> str:
    text = f"{can_id:03X}#{_hex(data)}"
    if decoder is not None:
        text = f"{text:<22} {decoder.describe(can_id, data)}"
    return text


def format_result(result: ReplayResult) -> str:
    """The report ``hil replay`` prints."""
    mode = ("stepped time: exact (same frames, same order, same virtual time)" if result.exact
            else f"real time: content and order within a window of ±{result.window_us} us")
    side = "device" if result.against == "devices" else "host"
    lines = list(result.notes)
    if result.ok:
        lines.append(f"hil replay: OK against {result.against}: {result.compared} {side} frames "
                     f"compared, {result.fed} recorded frames injected, "
                     f"{result.frames_total} frames read; {mode}")
        return "\n".join(lines)
    div = result.divergence
    exp = div.expected
    if exp is not None:
        where = (f"recorded frame #{exp.index} ({'device tx' if exp.direction == 'tx' else 'host'}"
                 f" frame), t = {exp.t_us / 1e6:.6f} s, cycle {exp.cycle}")
    elif div.context is not None:
        where = (f"an extra frame where the recording has none (near recorded frame "
                 f"#{div.context.index}, t = {div.context.t_us / 1e6:.6f} s, cycle {div.cycle})")
    else:
        where = "the start of the recording"
    lines.append(f"hil replay: DIVERGENCE against {result.against} at {where}: {div.reason}")
    decoder = result.decoder
    if exp is not None:
        lines.append(f"  CAN ID    0x{exp.can_id:03X}  {decoder.describe(exp.can_id, exp.data)}")
        lines.append(f"  expected  {format_frame(exp.can_id, exp.data, decoder)}")
    if div.got is not None:
        t, can_id, data = div.got
        when = f" at t = {t / 1e6:.6f} s" if t is not None else ""
        if exp is None or can_id != exp.can_id:
            lines.append(f"  got CAN ID 0x{can_id:03X}{when}")
        lines.append(f"  got       {format_frame(can_id, data, decoder)}")
        if exp is not None and can_id == exp.can_id and data != exp.data:
            diff = [k for k in range(max(len(data), len(exp.data)))
                    if k >= len(data) or k >= len(exp.data) or data[k] != exp.data[k]]
            lines.append("  bytes     differ at offset " + ", ".join(
                f"{k} (expected {exp.data[k:k + 1].hex().upper() or '--'}, got "
                f"{data[k:k + 1].hex().upper() or '--'})" for k in diff[:8]))
    else:
        lines.append("  got       nothing")
    lines.append(f"  {div.compared} {side} frames matched before it; {mode}")
    return "\n".join(lines)


def main_replay(args) -> int:
    """``hil replay`` (called by hil.cli)."""
    from hil.console import frame_progress

    progress = frame_progress(f"replay {Path(args.file).name}")
    result = replay(args.file, against=args.against, timing=args.timing,
                    scenario_file=args.scenario, window_us=args.window_us, progress=progress,
                    limits=getattr(args, "limits", None))
    print(format_result(result))
    return 0 if result.ok else 1


def frames_as_json(path: str | Path) -> list[dict]:  # pragma: no cover - debugging aid
    rec = open_recording(path)
    try:
        return [f._asdict() | {"data": f.data.hex()} for f in rec.frames()]
    finally:
        rec.close()


if __name__ == "__main__":  # pragma: no cover
    print(json.dumps(frames_as_json(sys.argv[1])[:20], indent=1))
