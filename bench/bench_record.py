"""Recording and replay throughput (frames/s), each against a baseline measured in the same run.

    writers     the recorder's stepped path (tap -> deque -> writer thread -> MCAP writer,
                zstd and none, 1 MiB chunks, closed by age too) with each MCAP writer
                behind it: foxglove-sdk's (the one hil.recording uses), ``mcap.Writer``
                and the hand-written writer hil.recording used before (kept here, trimmed,
                as the baseline of issue 13 item 8's rule: ours only if more than 1.5x
                faster than the fastest maintained writer). Frames/s from the first frame
                to a finalised file; median of ``--rounds`` interleaved rounds;
    in a run    the stepped tentacle scenario with --record vs without (frames/s of
                the whole run: the cost the recorder adds to the per-frame path);
    replay      ``hil replay`` --timing fast against devices and against host, vs
                running the scenario live (the same frames, produced by both sides),
                and vs reading the file alone with the reference reader
                (``mcap.reader`` + json.loads).

The frames are the tentacle scenario's own (a stepped run), so payloads and
compression ratios are realistic. A saturated 1 Mbit/s classic CAN bus carries
about 9k frames/s: every figure should be well above it.

    python bench/bench_record.py [--seconds S] [--frames N] [--rounds R]
"""

from __future__ import annotations

import argparse
import json
import statistics
import struct
import tempfile
import time
import zlib
from pathlib import Path
from unittest import mock

from hil.recording import recorder as recorder_module
from hil.recording.frames import iter_frames
from hil.recording.mcap_writer import McapWriter
from hil.recording.replay import replay
from hil.scenario import load_scenario, run_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "tentacle.toml"


def frames_of_a_run(seconds: float) -> list[tuple[int, str, int, bytes]]:
    lines = run_scenario(load_scenario(SCENARIO), duration_s=seconds, keep_frames=True).frames
    out = []
    for line in lines:
        t, direction, frame = line.split()
        can_id, data = frame.split("#")
        out.append((int(t), direction, int(can_id, 16), bytes.fromhex(data)))
    return out


# --- the writers, behind the recorder's writer interface (hil.recording.mcap_writer) ---------
class ReferenceWriter:
    """``mcap.writer.Writer`` (the mcap library's pure-Python writer)."""

    def __init__(self, path: Path, compression: str, chunk_size: int, message_index=False):
        from mcap.writer import CompressionType, IndexType, Writer

        self._stream = open(path, "wb")  # noqa: SIM115 - closed by finish()
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE,
            index_types=IndexType.CHUNK | IndexType.METADATA,
        )
        self._writer.start(library="mcap.Writer")
        self._channels: dict[int, int] = {}
        self._seq: dict[int, int] = {}
        self.unflushed_since: float | None = None

    def add_channel(self, channel_id: int, topic: str, schema_name: str, schema: dict) -> None:
        sid = self._writer.register_schema(schema_name, "jsonschema", json.dumps(schema).encode())
        self._channels[channel_id] = self._writer.register_channel(topic, "json", sid)
        self._seq[channel_id] = 0

    def add_message(self, channel_id: int, log_time_ns: int, payload: bytes) -> None:
        if self.unflushed_since is None:
            self.unflushed_since = time.monotonic()
        self._seq[channel_id] += 1
        self._writer.add_message(
            self._channels[channel_id], log_time_ns, payload, log_time_ns, self._seq[channel_id]
        )

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def finish_chunk(self) -> None:
        self._writer.flush()
        self.unflushed_since = None

    def finish(self) -> None:
        self._writer.finish()
        self._stream.close()


def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


class HandwrittenWriter:
    """The lean writer hil.recording had before foxglove-sdk (chunks, chunk index,
    statistics, footer; no message index), for the rule's ratio."""

    _MSG = struct.Struct("<BQHIQQ")

    def __init__(self, path: Path, compression: str, chunk_size: int, message_index=False):
        import zstandard

        self._stream = open(path, "wb")  # noqa: SIM115 - closed by finish()
        self._zstd = zstandard.ZstdCompressor(level=1) if compression == "zstd" else None
        self.chunk_size = chunk_size
        self._offset = 0
        self._crc = 0
        self._summary: list[bytes] = []  # schema and channel records
        self._chunk_indexes: list[bytes] = []
        self._buf = bytearray()
        self._seq: dict[int, int] = {}
        self._n = 0
        self._start = self._end = 0
        self.unflushed_since: float | None = None
        self._write(b"\x89MCAP0\r\n" + _record(0x01, _s("") + _s("handwritten")))

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._offset += len(data)

    def add_channel(self, channel_id: int, topic: str, schema_name: str, schema: dict) -> None:
        data = json.dumps(schema).encode()
        records = _record(
            0x03,
            struct.pack("<H", channel_id)
            + _s(schema_name)
            + _s("jsonschema")
            + struct.pack("<I", len(data))
            + data,
        ) + _record(
            0x04,
            struct.pack("<HH", channel_id, channel_id)
            + _s(topic)
            + _s("json")
            + struct.pack("<I", 0),
        )
        self._summary.append(records)
        self._buf += records
        self._seq[channel_id] = 0

    def add_message(self, channel_id: int, log_time_ns: int, payload: bytes) -> None:
        if not self._n:
            self.unflushed_since = time.monotonic()
            self._start = self._end = log_time_ns
        self._end = max(self._end, log_time_ns)
        seq = self._seq[channel_id] = self._seq[channel_id] + 1
        self._buf += self._MSG.pack(
            0x05, 22 + len(payload), channel_id, seq, log_time_ns, log_time_ns
        )
        self._buf += payload
        self._n += 1
        if len(self._buf) >= self.chunk_size:
            self.finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.finish_chunk()
        body = b"".join(_s(k) + _s(v) for k, v in data.items())
        self._write(_record(0x0C, _s(name) + struct.pack("<I", len(body)) + body))

    def finish_chunk(self) -> None:
        self.unflushed_since = None
        if not self._n:
            return
        data = bytes(self._buf)
        packed = self._zstd.compress(data) if self._zstd else data
        name = b"zstd" if self._zstd else b""
        body = (
            struct.pack("<QQQI", self._start, self._end, len(data), zlib.crc32(data))
            + struct.pack("<I", len(name))
            + name
            + struct.pack("<Q", len(packed))
        )
        at = self._offset
        self._write(struct.pack("<BQ", 0x06, len(body) + len(packed)) + body)
        self._write(packed)
        self._stream.flush()
        self._chunk_indexes.append(
            _record(
                0x08,
                struct.pack("<QQQQIQ", self._start, self._end, at, self._offset - at, 0, 0)
                + _s(name.decode())
                + struct.pack("<QQ", len(packed), len(data)),
            )
        )
        self._buf = bytearray()
        self._n = 0

    def finish(self) -> None:
        self.finish_chunk()
        self._write(_record(0x0F, struct.pack("<I", self._crc)))
        summary = b"".join(self._summary) + b"".join(self._chunk_indexes)
        start = self._offset
        self._stream.write(
            summary + struct.pack("<BQQQI", 0x02, 20, start, 0, 0) + b"\x89MCAP0\r\n"
        )
        self._stream.close()


WRITERS = {
    "foxglove-sdk": McapWriter,
    "mcap.Writer": ReferenceWriter,
    "handwritten": HandwrittenWriter,
}


def record_rate(frames, n: int, compression: str, path: Path, writer) -> float:
    """Frames/s of the recorder with ``writer`` behind it, tap to finalised file."""
    with mock.patch.object(recorder_module, "McapWriter", writer):
        t0 = time.perf_counter()
        recorder = recorder_module.Recorder(path, compression=compression)
        tap = recorder.bus_tap("inproc:tentacle")
        m = len(frames)
        for k in range(n):
            t, direction, can_id, data = frames[k % m]
            tap(t, direction, can_id, data)
        recorder.close()
        return n / (time.perf_counter() - t0)


def run_rate(seconds: float, record: Path | None) -> tuple[float, int]:
    t0 = time.perf_counter()
    result = run_scenario(
        load_scenario(SCENARIO), duration_s=seconds, keep_frames=True, record=record
    )
    return len(result.frames) / (time.perf_counter() - t0), len(result.frames)


def reference_read(path: Path) -> float:
    from mcap.reader import make_reader

    t0 = time.perf_counter()
    n = 0
    with open(path, "rb") as f:
        for _schema, _channel, msg in make_reader(f).iter_messages(log_time_order=False):
            json.loads(msg.data)
            n += 1
    return n / (time.perf_counter() - t0)


def bench_writers(frames, n: int, rounds: int, tmp: Path) -> None:
    print(
        f"recording {n} tentacle frames through the recorder (tap to finalised file), "
        f"median of {rounds} rounds"
    )
    for compression in ("zstd", "none"):
        rates: dict[str, list[float]] = {name: [] for name in WRITERS}
        sizes: dict[str, int] = {}
        for _ in range(rounds):  # interleaved, so a noisy neighbour hits every writer
            for name, writer in WRITERS.items():
                path = tmp / f"{name}.mcap"
                rates[name].append(record_rate(frames, n, compression, path, writer))
                sizes[name] = path.stat().st_size
                assert sum(1 for _ in iter_frames(path)) == n, name
        base = statistics.median(rates["foxglove-sdk"])
        for name, rate in rates.items():
            median = statistics.median(rate)
            print(
                f"  {compression:<5} {name:<13} {median:9.0f} frames/s   ratio "
                f"{median / base:5.2f} vs foxglove-sdk   ({sizes[name] / n:.1f} bytes/frame)"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds",
        type=float,
        default=3.0,
        help="simulated seconds of the tentacle scenario (default 3)",
    )
    parser.add_argument(
        "--frames",
        type=int,
        default=200_000,
        help="frames written by the recording benchmark (default 200000)",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=5,
        help="interleaved rounds of the writer comparison (default 5)",
    )
    args = parser.parse_args()
    frames = frames_of_a_run(args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bench_writers(frames, args.frames, args.rounds, tmp)
        plain, n = run_rate(args.seconds, None)
        recorded, _ = run_rate(args.seconds, tmp / "run.mcap")
        print(f"stepped tentacle run, {args.seconds} s ({n} frames)")
        print(
            f"  without recording {plain:9.0f} frames/s   with --record {recorded:9.0f} "
            f"frames/s   ratio {recorded / plain:5.2f}"
        )
        read = reference_read(tmp / "run.mcap")
        assert len(list(iter_frames(tmp / "run.mcap"))) == n
        print(f"replay of that recording, --timing fast ({n} frames)")
        for against in ("devices", "host"):
            t0 = time.perf_counter()
            result = replay(tmp / "run.mcap", against=against)
            rate = result.frames_total / (time.perf_counter() - t0)
            assert result.ok, result.divergence
            print(
                f"  against {against:<8} {rate:9.0f} frames/s   ratio {rate / plain:5.2f} vs "
                f"the live run, {rate / read:5.2f} vs reading alone ({read:.0f} frames/s)"
            )


if __name__ == "__main__":
    main()
