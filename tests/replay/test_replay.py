"""Replay of recordings against the devices and the host program (see tests/replay/README.md).

The golden recordings are replayed both ways and must be clean; a deliberately
altered controller (one speed unit) or device (one byte of one frame) must make
the replay fail at the right frame, named by index, time, cycle and CAN ID.
python-can logs (candump, ASC, BLF) written from a stepped run replay like the
MCAP; real-time recordings replay within the printed window.
"""

from __future__ import annotations

import re
import shutil
import struct
from pathlib import Path

import can
import pytest

from golden_check import GOLDEN, frame_lines
from hil.cli import main
from hil.dispatch import Dispatcher
from hil.host.programs import tentacle
from hil.protocols import cia402
from hil.recording.replay import replay
from hil.recording.report import format_result
from hil.recording.sources import open_recording
from hil.scenario import load_scenario, run_scenario

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SCENARIO = ROOT / "scenarios" / "tentacle.toml"
TENTACLE = HERE / "tentacle_stepped.mcap"


def recorded(path: Path) -> list:
    rec = open_recording(path)
    try:
        return list(rec.frames())
    finally:
        rec.close()


@pytest.fixture(scope="module")
def golden_frames():
    return recorded(TENTACLE)


def test_every_scenario_has_a_golden_recording():
    assert sorted(GOLDEN.values()) == sorted((ROOT / "scenarios").glob("*.toml"))
    for path in GOLDEN:
        assert path.stat().st_size < 400_000, f"{path.name}: keep golden recordings small"


@pytest.mark.parametrize("golden", sorted(GOLDEN), ids=lambda p: p.name)
@pytest.mark.parametrize("against", ["devices", "host"])
def test_golden_recording_replays_clean(golden, against, capsys):
    assert main(["replay", str(golden), "--against", against]) == 0
    out = capsys.readouterr().out
    frames = recorded(golden)
    n_tx = sum(f.direction == "tx" for f in frames)
    n_rx = len(frames) - n_tx
    compared = n_tx if against == "devices" else n_rx
    side = "device" if against == "devices" else "host"
    assert f"OK against {against}: {compared} {side} frames compared" in out
    assert f"{len(frames)} frames read" in out and "exact" in out
    assert n_rx > 500 and n_tx > 500


@pytest.mark.parametrize("golden", sorted(GOLDEN), ids=lambda p: p.name)
def test_golden_recording_is_what_the_scenario_produces_today(golden):
    """Same frames as a fresh stepped run of the recorded duration (the metadata says which)."""
    rec = open_recording(golden)
    meta = rec.metadata
    rec.close()
    scenario = GOLDEN[golden]
    assert meta["scenario"] == f"scenarios/{scenario.name}" and meta["time_mode"] == "stepped"
    fresh = run_scenario(
        load_scenario(scenario),
        duration_s=float(meta["duration_s"]),
        seed=int(meta["seed"]),
        keep_frames=True,
    ).frames
    assert frame_lines(recorded(golden)) == fresh


def first_speed_write(frames) -> int:
    """Index of the first recorded SDO write of a profile velocity (0x6081 of any axis)."""
    for f in frames:
        if f.direction == "rx" and 0x601 <= f.can_id <= 0x67F and f.data[0] == 0x23:
            index = struct.unpack_from("<H", f.data, 1)[0]
            if (index - cia402.PROFILE_VELOCITY) % cia402.AXIS_STRIDE == 0:
                return f.index
    raise AssertionError("no profile velocity write in the recording")


def test_altered_controller_fails_host_replay_at_the_first_speed_write(
    monkeypatch, capsys, golden_frames
):
    """One velocity unit more on every profile speed: the first SDO write of 0x6081 differs."""
    real = tentacle.velocity_units
    monkeypatch.setattr(tentacle, "velocity_units", lambda sps: real(sps) + 1)
    assert main(["replay", str(TENTACLE), "--against", "host"]) == 1
    out = capsys.readouterr().out
    k = first_speed_write(golden_frames)
    f = golden_frames[k]
    assert (
        f"DIVERGENCE against host at recorded frame #{k} (host frame), "
        f"t = {f.t_us / 1e6:.6f} s, cycle {f.cycle}: different frame" in out
    )
    assert f"CAN ID    0x{f.can_id:03X}" in out
    expected_speed = struct.unpack_from("<i", f.data, 4)[0]
    assert f"write 6081:00 Profile velocity (axis 0) = {expected_speed}" in out
    assert f"got       {f.can_id:03X}#" in out and f"= {expected_speed + 1}" in out
    assert f"{sum(g.direction == 'rx' for g in golden_frames[:k])} host frames matched" in out
    period_us = load_scenario(SCENARIO).cell.cycle_us
    assert 200_000 <= f.t_us <= 200_000 + period_us  # the first shape is due at t = 0.2 s


def test_altered_gain_fails_host_replay(golden_frames):
    """A controller parameter (max speed) changed by 1 %: the same first speed write diverges."""

    def faster(program):
        program.config["max_speed_sps"] *= 1.01

    result = replay(TENTACLE, against="host", patch_program=faster)
    assert not result.ok
    assert result.divergence.expected.index == first_speed_write(golden_frames)
    assert "Profile velocity" in format_result(result)


def test_altered_device_byte_fails_device_replay_at_that_frame(monkeypatch, golden_frames):
    """Flip one bit of one TPDO of node 5 in the replayed devices: that frame is reported."""
    target = next(
        f for f in golden_frames if f.direction == "tx" and f.can_id == 0x285 and f.t_us == 500_000
    )
    real_send = Dispatcher.send

    def send(self, can_id, data):
        if can_id == 0x285 and self.clock.now_us == 500_000:
            data = bytes([data[0] ^ 0x01]) + data[1:]
        real_send(self, can_id, data)

    monkeypatch.setattr(Dispatcher, "send", send)
    result = replay(TENTACLE, against="devices")
    assert not result.ok
    div = result.divergence
    assert div.expected.index == target.index and div.got[1] == 0x285
    assert div.got[2] == bytes([target.data[0] ^ 1]) + target.data[1:]
    text = format_result(result)
    cycle = 500_000 // load_scenario(SCENARIO).cell.cycle_us
    assert (
        f"recorded frame #{target.index} (device tx frame), t = 0.500000 s, cycle {cycle}" in text
    )
    assert "TPDO2 node 5: Position actual value (axis 0)=" in text
    assert "bytes     differ at offset 0" in text
    assert div.compared == sum(f.direction == "tx" for f in golden_frames[: target.index])


def test_altered_device_response_fails_via_cli(monkeypatch, capsys, golden_frames):
    """A device answering one SDO read differently (statusword one bit off) through the CLI."""
    reads = [
        f
        for f in golden_frames
        if f.direction == "tx"
        and f.can_id == 0x584
        and f.data[:4] == bytes((0x4B, 0x41, 0x60, 0x00))
    ]
    target = reads[2]  # the third statusword read of node 4, axis 0
    seen = {"n": 0}
    real_send = Dispatcher.send

    def send(self, can_id, data):
        if can_id == 0x584 and data[:4] == bytes((0x4B, 0x41, 0x60, 0x00)):
            seen["n"] += 1
            if seen["n"] == 3:
                data = data[:4] + bytes([data[4] ^ 0x80]) + data[5:]
        real_send(self, can_id, data)

    monkeypatch.setattr(Dispatcher, "send", send)
    assert main(["replay", str(TENTACLE)]) == 1
    out = capsys.readouterr().out
    assert f"at recorded frame #{target.index} (device tx frame)" in out
    assert "SDO response from node 4: read 6041:00 Statusword (axis 0) = 0x" in out
    assert "bytes     differ at offset 4" in out


def test_missing_device_frame_is_reported(monkeypatch, golden_frames):
    """A device that stays silent once: the recorded frame it should have sent is named."""
    target = next(
        f for f in golden_frames if f.direction == "tx" and f.can_id == 0x386 and f.t_us == 300_000
    )
    real_send = Dispatcher.send

    def send(self, can_id, data):
        if not (can_id == 0x386 and self.clock.now_us == 300_000):
            real_send(self, can_id, data)

    monkeypatch.setattr(Dispatcher, "send", send)
    result = replay(TENTACLE, against="devices")
    assert result.divergence.expected.index == target.index
    assert result.divergence.got is None
    assert "missing frame" in format_result(result) and "got       nothing" in format_result(result)


# --- python-can logs --------------------------------------------------------------------------
def write_log(path: Path, frames, *, flags: bool = True) -> None:
    """Frames of a stepped run (frame_line strings) written with python-can's writers."""
    writers = {".log": can.CanutilsLogWriter, ".asc": can.ASCWriter, ".blf": can.BLFWriter}
    writer = writers[path.suffix](str(path))
    for line in frames:
        t_us, direction, frame = line.split()
        can_id, data = frame.split("#")
        writer.on_message_received(
            can.Message(
                timestamp=int(t_us) / 1e6,
                arbitration_id=int(can_id, 16),
                data=bytes.fromhex(data),
                is_extended_id=False,
                is_rx=direction == "rx",
                channel="vcan0" if path.suffix == ".log" else 0,
            )
        )
    writer.stop()
    if not flags:  # a plain candump -L log: no direction suffix
        path.write_text(re.sub(r" [RT]$", "", path.read_text(), flags=re.M))


@pytest.fixture(scope="module")
def stepped_run():
    return run_scenario(load_scenario(SCENARIO), duration_s=0.6, keep_frames=True).frames


@pytest.mark.parametrize(
    "name, flags", [("run.log", True), ("run.asc", True), ("run.blf", True), ("plain.log", False)]
)
@pytest.mark.parametrize("against", ["devices", "host"])
def test_python_can_logs_replay_like_the_mcap(tmp_path, stepped_run, name, flags, against, capsys):
    log = tmp_path / name
    write_log(log, stepped_run, flags=flags)
    assert main(["replay", str(log), "--against", against, "--scenario", str(SCENARIO)]) == 0
    out = capsys.readouterr().out
    n_tx = sum(" tx " in line for line in stepped_run)
    compared = n_tx if against == "devices" else len(stepped_run) - n_tx
    assert f"{compared} {'device' if against == 'devices' else 'host'} frames compared" in out
    assert "stepped time: exact" in out


def test_python_can_log_divergence_names_the_frame(tmp_path, stepped_run, monkeypatch, capsys):
    log = tmp_path / "run.asc"
    write_log(log, stepped_run)
    real = tentacle.velocity_units
    monkeypatch.setattr(tentacle, "velocity_units", lambda sps: real(sps) + 1)
    assert main(["replay", str(log), "--against", "host", "--scenario", str(SCENARIO)]) == 1
    frames = recorded(log)
    k = first_speed_write(frames)
    assert (
        f"at recorded frame #{k} (host frame), t = {frames[k].t_us / 1e6:.6f} s"
        in capsys.readouterr().out
    )


# --- real time, timing, truncation ------------------------------------------------------------
@pytest.fixture(scope="module")
def realtime_recording(tmp_path_factory):
    """0.19 s of the tentacle in real time: set-up, heartbeats, TPDOs (no motion yet)."""
    path = tmp_path_factory.mktemp("rt") / "rt.mcap"
    run_scenario(load_scenario(SCENARIO), stepped=False, duration_s=0.19, record=path)
    return path


@pytest.mark.parametrize("against", ["devices", "host"])
def test_realtime_recording_replays_within_the_printed_window(realtime_recording, against, capsys):
    assert main(["replay", str(realtime_recording), "--against", against]) == 0
    out = capsys.readouterr().out
    assert "real time: content and order within a window of ±20000 us" in out
    assert main(
        ["replay", str(realtime_recording), "--against", against, "--window-us", "5000"]
    ) in (0, 1)
    assert "±5000 us" in capsys.readouterr().out


def test_realtime_replay_fails_on_an_altered_device(realtime_recording, monkeypatch):
    real_send = Dispatcher.send
    count = {"n": 0}

    def send(self, can_id, data):
        if can_id == 0x186:
            count["n"] += 1
            if count["n"] == 50:
                data = bytes([data[0] ^ 0x04]) + data[1:]
        real_send(self, can_id, data)

    monkeypatch.setattr(Dispatcher, "send", send)
    result = replay(realtime_recording, against="devices")
    assert not result.ok and result.divergence.expected.can_id == 0x186
    tpdos = [f for f in recorded(realtime_recording) if f.can_id == 0x186]
    assert result.divergence.expected.index == tpdos[49].index


def test_original_timing_paces_the_replay(tmp_path, capsys):
    import time

    path = tmp_path / "short.mcap"
    run_scenario(load_scenario(SCENARIO), duration_s=0.3, record=path)
    t0 = time.monotonic()
    assert main(["replay", str(path), "--timing", "original"]) == 0
    assert time.monotonic() - t0 >= 0.29  # the last host frame was recorded at t = 0.3 s
    assert main(["replay", str(path), "--timing", "original", "--against", "host"]) == 0
    assert "OK against host" in capsys.readouterr().out


def test_truncated_recording_replays_its_complete_chunks(tmp_path, capsys):
    """A recording cut mid-chunk (a killed recorder) replays up to its last complete chunk."""
    path = tmp_path / "long.mcap"  # 2 s: ~3 MiB of records, several 1 MiB chunks
    run_scenario(load_scenario(SCENARIO), duration_s=2.0, record=path)

    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 5])
    full = recorded(path)
    part = recorded(cut)
    assert 0 < len(part) < len(full) and [f.data for f in part] == [
        f.data for f in full[: len(part)]
    ]
    for against in ("devices", "host"):
        assert main(["replay", str(cut), "--against", against]) == 0
        out = capsys.readouterr().out
        assert "cut short" in out and f"{len(part)} frames read" in out


# --- usage errors and help ----------------------------------------------------------------------
def test_usage_errors_exit_2(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nothing.mcap")]) == 2
    assert "file not found" in capsys.readouterr().err
    bad = tmp_path / "frames.txt"
    bad.write_text("hello")
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown file format '.txt'" in err and ".mcap" in err and ".asc" in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["replay", str(junk)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    log = tmp_path / "x.log"
    log.write_text("(0.000000) vcan0 704#00\n")
    assert main(["replay", str(log)]) == 2
    assert "pass --scenario FILE" in capsys.readouterr().err
    assert main(["replay", str(TENTACLE), "--scenario", str(tmp_path / "none.toml")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["dump", str(bad)]) == 2
    with pytest.raises(SystemExit) as exit_:
        main(["replay", str(TENTACLE), "--against", "both"])
    assert exit_.value.code == 2
    with pytest.raises(SystemExit) as exit_:
        main(["replay", str(TENTACLE), "--timing", "slow"])
    assert exit_.value.code == 2


def test_scenario_missing_from_metadata_location_is_a_usage_error(tmp_path, capsys):
    moved = tmp_path / "moved.mcap"
    path = tmp_path / "rec.mcap"
    scenario = tmp_path / "tentacle.toml"
    shutil.copy(SCENARIO, scenario)
    run_scenario(load_scenario(scenario), duration_s=0.05, record=path)
    scenario.unlink()
    path.rename(moved)
    assert main(["replay", str(moved)]) == 2
    assert "scenario file named by the recording's metadata" in capsys.readouterr().err
    assert main(["replay", str(moved), "--scenario", str(SCENARIO)]) == 0


@pytest.mark.parametrize(
    "command, words",
    [("replay", ["--against", "--timing", "--scenario"]), ("dump", ["--cell", "--limit"])],
)
def test_help(command, words, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert all(w in out for w in words)


# --- dump ---------------------------------------------------------------------------------------
def test_dump_prints_every_frame_decoded(capsys, golden_frames):
    assert main(["dump", str(TENTACLE)]) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if not line.startswith("#")]
    assert len(lines) == len(golden_frames)
    assert (
        lines[0] == "(0.000000) inproc:tentacle  tx  704      [1]  00" + " " * 23 + "boot-up node 4"
    )
    assert "# scenario: scenarios/tentacle.toml" in out and "# time_mode: stepped" in out
    for text in (
        "NMT ENTER_PRE_OPERATIONAL node 4",
        "NMT START node 4",
        "SYNC",
        "SDO request to node 4: write 6081:00 Profile velocity (axis 0) = ",
        "SDO response from node 5: read 6041:00 Statusword (axis 0) = 0x",
        "TPDO1 node 6: Statusword (axis 0)=0x",
        "heartbeat node 5: OPERATIONAL",
        "TPDO3 node 4: Position actual value (axis 2)=",
    ):
        assert text in out, text
    assert "mapping unknown" not in out  # the host's remap is followed
    assert main(["dump", str(TENTACLE), "--limit", "5"]) == 0
    assert sum(line.startswith("(") for line in capsys.readouterr().out.splitlines()) == 5


def test_progress_bar_on_a_terminal(monkeypatch, capsys):
    monkeypatch.setattr("sys.stderr.isatty", lambda: True)
    assert main(["replay", str(TENTACLE), "--against", "host"]) == 0
    err = capsys.readouterr().err
    total = len(recorded(TENTACLE))
    assert "100%|##########| " in err and f"{total}/{total} frames" in err
    assert "s simulated" in err and "x real time" in err and "ETA" in err


def test_altered_current_gain_fails_host_replay_at_the_first_voltage_frame():
    """The first P phase's gain 1 % higher: the first RPDO 1 (target voltage) that differs is
    the first one with a non-zero current error, in the first cycle of that phase."""
    golden = HERE / "current_root_locus_stepped.mcap"

    def stiffer(program):
        program.phases[0]["kp"] *= 1.01

    result = replay(golden, against="host", patch_program=stiffer)
    assert not result.ok
    expected = result.divergence.expected
    assert expected.can_id == 0x203  # RPDO 1 of node 3: target voltage 0x2010
    frames = recorded(golden)
    first_voltage = next(f for f in frames if f.can_id == 0x203 and f.data != b"\0\0")
    assert expected.index == first_voltage.index
    assert "Target voltage=1212" in format_result(result)  # 6 V x 1.01 rounded to mV


# --- recordings cut mid-cycle (SIGINT, SIGTERM, SIGKILL) -------------------------------------
@pytest.fixture(scope="module")
def short_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("cut") / "short.mcap"
    run_scenario(load_scenario(SCENARIO), duration_s=0.3, record=path)
    return path


def rewrite(src: Path, dst: Path, frames, end: str) -> None:
    """``frames`` of ``src`` written to ``dst`` with its metadata, closed as ``end``."""
    from hil.recording.recorder import Recorder

    rec = open_recording(src)
    meta = dict(rec.metadata)
    rec.close()
    meta.pop("format_version")
    recorder = Recorder(dst, metadata=meta)
    tap = recorder.bus_tap(meta["bus"])
    for f in frames:
        tap(f.t_us, f.direction, f.can_id, f.data)
    recorder.close(end)


def cut_mid_cycle(frames):
    """The frames up to the last SYNC and half of the device answers after it; its cycle."""
    last_sync = max(f.index for f in frames if f.can_id == 0x080 and f.direction == "rx")
    answers = [f for f in frames[last_sync + 1 :] if f.direction == "tx"]
    keep = answers[len(answers) // 2].index
    return frames[:keep], frames[last_sync].cycle


def test_a_run_that_finishes_records_that_it_ended_complete(short_recording):
    rec = open_recording(short_recording)
    frames = list(rec.frames())
    end = rec._mcap.metadata["hil.recording.end"]
    rec.close()
    assert end == {
        "end": "complete",
        "frames": str(len(frames)),
        "syncs": str(sum(f.can_id == 0x080 and f.direction == "rx" for f in frames)),
    }


@pytest.mark.parametrize("against", ["devices", "host"])
def test_an_interrupted_recording_replays_up_to_its_last_complete_cycle(
    tmp_path, short_recording, against, capsys
):
    kept, cycle = cut_mid_cycle(recorded(short_recording))
    cut = tmp_path / "interrupted.mcap"
    rewrite(short_recording, cut, kept, "interrupted")
    assert main(["replay", str(cut), "--against", against]) == 0
    out = capsys.readouterr().out
    assert (
        f"recording ends mid-cycle {cycle} (interrupted); compared up to the last "
        f"complete cycle {cycle - 1}"
    ) in out
    assert f"OK against {against}" in out and f"{len(kept)} frames read" in out


def test_a_recording_that_ended_complete_is_compared_to_its_last_frame(
    tmp_path, short_recording, capsys
):
    kept, cycle = cut_mid_cycle(recorded(short_recording))
    cut = tmp_path / "complete.mcap"
    rewrite(short_recording, cut, kept, "complete")
    assert main(["replay", str(cut)]) == 1
    out = capsys.readouterr().out
    assert f"cycle {cycle}): unexpected frame" in out and "mid-cycle" not in out


def test_an_interrupted_recording_still_fails_on_a_divergence_before_its_last_cycle(
    tmp_path, short_recording, capsys
):
    kept, cycle = cut_mid_cycle(recorded(short_recording))
    k = next(
        f.index for f in kept if f.cycle == cycle - 1 and f.direction == "tx" and f.can_id == 0x284
    )
    kept[k] = kept[k]._replace(data=bytes([kept[k].data[0] ^ 1]) + kept[k].data[1:])
    cut = tmp_path / "altered.mcap"
    rewrite(short_recording, cut, kept, "interrupted")
    assert main(["replay", str(cut)]) == 1
    out = capsys.readouterr().out
    assert f"at recorded frame #{k} (device tx frame)" in out and "mid-cycle" not in out
