"""Recording and replay throughput (frames/s), each against a baseline measured in the same run.

    recording   ``hil.recording.record.Recorder`` (tap -> deque -> writer thread, lean chunk
                writer) at zstd and none, vs the reference ``mcap.writer.Writer``
                (json.dumps payload + add_message per frame, same compression):
                frames/s from the first frame to a finalised file;
    in a run    the stepped tentacle scenario with --record vs without (frames/s of
                the whole run: the cost the recorder adds to the per-frame path);
    replay      ``hil replay`` --timing fast against devices and against host, vs
                running the scenario live (the same frames, produced by both sides),
                and vs reading the file alone with the reference reader
                (``mcap.reader`` + json.loads).

The frames are the tentacle scenario's own (a stepped run), so payloads and
compression ratios are realistic. A saturated 1 Mbit/s classic CAN bus carries
about 9k frames/s: every figure should be well above it.

    python bench/bench_record.py [--seconds S] [--frames N]
"""

from __future__ import annotations

import argparse
import binascii
import json
import tempfile
import time
from pathlib import Path

from hil.recording.record import Recorder, iter_frames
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


def ours(frames, n: int, compression: str, path: Path) -> float:
    t0 = time.perf_counter()
    recorder = Recorder(path, compression=compression)
    tap = recorder.bus_tap("inproc:tentacle")
    m = len(frames)
    for k in range(n):
        t, direction, can_id, data = frames[k % m]
        tap(t, direction, can_id, data)
    recorder.close()
    return n / (time.perf_counter() - t0)


def baseline(frames, n: int, compression: str, path: Path) -> float:
    from mcap.writer import CompressionType, Writer

    t0 = time.perf_counter()
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD if compression == "zstd"
                        else CompressionType.NONE)
        writer.start()
        schema = writer.register_schema("hil.CanFrame", "jsonschema", b"{}")
        channel = writer.register_channel("/can/inproc:tentacle", "json", schema)
        m = len(frames)
        for k in range(n):
            t, direction, can_id, data = frames[k % m]
            payload = json.dumps({
                "bus": "inproc:tentacle", "direction": direction, "id": can_id,
                "extended": False, "remote": False, "error": False, "fd": False, "brs": False,
                "dlc": len(data), "data": binascii.b2a_base64(data, newline=False).decode()
            }).encode()
            writer.add_message(channel, t * 1000, payload, time.time_ns(), k)
        writer.finish()
    return n / (time.perf_counter() - t0)


def run_rate(seconds: float, record: Path | None) -> tuple[float, int]:
    t0 = time.perf_counter()
    result = run_scenario(load_scenario(SCENARIO), duration_s=seconds, keep_frames=True,
                          record=record)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0,
                        help="simulated seconds of the tentacle scenario (default 3)")
    parser.add_argument("--frames", type=int, default=200_000,
                        help="frames written by the recording benchmark (default 200000)")
    args = parser.parse_args()
    frames = frames_of_a_run(args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"recording {args.frames} tentacle frames (tap to finalised file)")
        for compression in ("zstd", "none"):
            base = baseline(frames, args.frames, compression, tmp / "base.mcap")
            lean = ours(frames, args.frames, compression, tmp / "ours.mcap")
            size = (tmp / "ours.mcap").stat().st_size / args.frames
            print(f"  {compression:<5} mcap.Writer {base:9.0f} frames/s   hil.recording.record {lean:9.0f} "
                  f"frames/s   ratio {lean / base:5.2f}   ({size:.1f} bytes/frame)")
        plain, n = run_rate(args.seconds, None)
        recorded, _ = run_rate(args.seconds, tmp / "run.mcap")
        print(f"stepped tentacle run, {args.seconds} s ({n} frames)")
        print(f"  without recording {plain:9.0f} frames/s   with --record {recorded:9.0f} "
              f"frames/s   ratio {recorded / plain:5.2f}")
        read = reference_read(tmp / "run.mcap")
        assert len(list(iter_frames(tmp / "run.mcap"))) == n
        print(f"replay of that recording, --timing fast ({n} frames)")
        for against in ("devices", "host"):
            t0 = time.perf_counter()
            result = replay(tmp / "run.mcap", against=against)
            rate = result.frames_total / (time.perf_counter() - t0)
            assert result.ok, result.divergence
            print(f"  against {against:<8} {rate:9.0f} frames/s   ratio {rate / plain:5.2f} vs "
                  f"the live run, {rate / read:5.2f} vs reading alone ({read:.0f} frames/s)")


if __name__ == "__main__":
    main()
