"""The daemon on real SocketCAN: a host in another process, and can-utils as a third-party peer."""

from __future__ import annotations

import re
import signal
import subprocess
import threading
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.vcan

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "scenarios" / "tentacle.toml"
HIL = [sys.executable, "-m", "hil.cli"]


def start_daemon(*args: str, log: Path) -> subprocess.Popen:
    out = log.open("w")
    daemon = subprocess.Popen(
        [*HIL, "up", "--bus", "socketcan:vcan0", *args],
        cwd=REPO,
        stdout=out,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + 60
    while "ready" not in log.read_text():
        if daemon.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"daemon did not get ready:\n{log.read_text()}")
        time.sleep(0.05)
    return daemon


def stop_daemon(daemon: subprocess.Popen, sig=signal.SIGTERM) -> int:
    daemon.send_signal(sig)
    return daemon.wait(timeout=30)


def test_tentacle_host_in_another_process_gives_the_in_process_frame_log(vcan_iface, tmp_path):
    daemon_log = tmp_path / "daemon-frames.log"
    daemon = start_daemon(
        "--cell",
        str(SCENARIO),
        "--stepped",
        "--frame-log",
        str(daemon_log),
        log=tmp_path / "up.out",
    )
    try:
        host = subprocess.run(
            [*HIL, "host", str(SCENARIO), "--bus", "socketcan:vcan0", "--duration", "1.0"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        assert stop_daemon(daemon) == 0
    assert host.returncode == 0, host.stderr
    assert "start_skew_max_cycles     0" in host.stdout
    assert "0 handler errors" in (tmp_path / "up.out").read_text()
    in_process_log = tmp_path / "inproc-frames.log"
    subprocess.run(
        [*HIL, "run", str(SCENARIO), "--duration", "1.0", "--frame-log", str(in_process_log)],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=300,
    )
    across = daemon_log.read_text().splitlines()
    assert len(across) > 5000
    assert across == in_process_log.read_text().splitlines()


def test_can_utils_read_device_type_by_raw_sdo_and_see_bootup_and_heartbeats(vcan_iface, tmp_path):
    dump = subprocess.Popen(["candump", "-L", vcan_iface], stdout=subprocess.PIPE, text=True)
    time.sleep(0.3)
    daemon = start_daemon(log=tmp_path / "up.out")
    try:
        for node in (4, 5, 6):
            subprocess.run(
                ["cansend", vcan_iface, f"{0x600 + node:03X}#4000100000000000"], check=True
            )
        time.sleep(0.5)  # a few 100 ms heartbeats
    finally:
        assert stop_daemon(daemon, signal.SIGINT) == 0
        time.sleep(0.2)
        dump.terminate()
    frames = [line.split()[2] for line in dump.communicate(timeout=10)[0].splitlines()]
    for node in (4, 5, 6):
        assert f"{0x700 + node:03X}#00" in frames  # boot-up: one byte 0x00
        # device type 0x00FF0192 (multiple device module, CiA 402), expedited 4-byte upload
        assert f"{0x580 + node:03X}#4300100092 01FF00".replace(" ", "") in frames
        heartbeats = [f for f in frames if f == f"{0x700 + node:03X}#7F"]  # pre-operational
        assert len(heartbeats) >= 3


def test_host_closed_current_loop_over_vcan_gives_the_in_process_frames_and_limit(
    vcan_iface, tmp_path
):
    """The BLDC drive's 400 µs voltage-mode loop with the host in another process."""
    scenario = REPO / "scenarios" / "current_root_locus.toml"
    daemon_log = tmp_path / "daemon-frames.log"
    daemon = start_daemon(
        "--cell",
        str(scenario),
        "--stepped",
        "--frame-log",
        str(daemon_log),
        log=tmp_path / "up.out",
    )
    try:
        host = subprocess.run(
            [*HIL, "host", str(scenario), "--bus", "socketcan:vcan0"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        assert stop_daemon(daemon) == 0
    assert host.returncode == 0, host.stderr
    limit = [
        line.split()[1]
        for line in host.stdout.splitlines()
        if line.split()[:1] == ["p_gain_limit_measured"]
    ]
    assert limit and 9.0 < float(limit[0]) < 10.3
    in_process_log = tmp_path / "inproc-frames.log"
    subprocess.run(
        [*HIL, "run", str(scenario), "--frame-log", str(in_process_log)],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=300,
    )
    across = daemon_log.read_text().splitlines()
    assert len(across) > 3000
    assert across == in_process_log.read_text().splitlines()


class BusReader:
    """Reads a bus all along in a thread: a SocketCAN socket left unread while the default
    cell talks overflows its receive buffer and the kernel drops frames."""

    def __init__(self, bus):
        self.bus, self.frames = bus, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.frames.append(msg)

    def wait_until(self, done, timeout_s: float = 120) -> None:
        deadline = time.monotonic() + timeout_s
        while not done(self.frames):
            if time.monotonic() > deadline:
                raise AssertionError(f"gave up after {len(self.frames)} frames: {self.frames[-5:]}")
            time.sleep(0.01)

    def stop(self) -> list:
        self._stop.set()
        self._thread.join(timeout=5)
        return list(self.frames)


def _timing_counts(daemon_out: str, node: int) -> dict[str, int]:
    """A device's late/skipped-work counts from the line ``hil up`` prints when it stops."""
    match = re.search(rf"node {node} \(\w+\) timing: (.*)", daemon_out)
    assert match, daemon_out
    return {k: int(v) for k, v in (item.split("=") for item in match[1].split())}


def _stream_async(vcan_iface, tmp_path, open_socketcan_bus, seconds: float, *daemon_args):
    """The bridge README's example: cansend starts async streaming (10 ms, 2 Hz cut-off)
    once the bridge's bootup is on the bus and stops it ``seconds`` later. Checks the
    bridge's own account (``hil up`` prints it when it stops): every 10 ms slot from the
    start to the stop is either a force/moment pair on the bus (one counter value each,
    none lost) or reported skipped. Returns (acknowledges, forces, the account)."""
    reader = BusReader(open_socketcan_bus())
    up_out = tmp_path / "up.out"
    daemon = start_daemon(*daemon_args, log=up_out)
    try:
        reader.wait_until(lambda fs: any(m.arbitration_id == 0x720 for m in fs))
        subprocess.run(["cansend", vcan_iface, "220#C80010270000"], check=True)
        time.sleep(seconds)
        subprocess.run(["cansend", vcan_iface, "2A0#"], check=True)  # stop
        reader.wait_until(lambda fs: sum(m.arbitration_id == 0x120 for m in fs) >= 2)
    finally:
        frames = reader.stop()
        assert stop_daemon(daemon, signal.SIGINT) == 0
    assert [len(m.data) for m in frames if m.arbitration_id == 0x720] == [0]  # bootup: no data
    acks = [m for m in frames if m.arbitration_id == 0x120]
    assert [bytes(m.data) for m in acks] == [b"\0", b"\0"]  # start async and stop (ready)
    forces = [m for m in frames if m.arbitration_id == 0x620]
    moments = [m for m in frames if m.arbitration_id == 0x6A0]
    assert all(acks[0].timestamp <= m.timestamp <= acks[1].timestamp for m in forces + moments)
    report = up_out.read_text()
    counts = _timing_counts(report, 0x20)
    assert "0 handler errors" in report, report
    # the exact account: every slot due was received or reported skipped
    assert len(forces) == len(moments) == counts["async_sent"], (counts, report)
    assert len(forces) + counts["async_skipped"] == counts["async_slots"], (counts, report)
    counters = [int.from_bytes(m.data[6:8], "little") for m in forces]
    assert all((b - a) % 65536 == 1 for a, b in zip(counters, counters[1:]))
    return acks, forces, counts


def test_jr3_bridge_readme_example_streams_async_over_vcan(
    vcan_iface, tmp_path, open_socketcan_bus
):
    """The README example against the default cell's JR3 (node 0x20), streaming a second;
    judged against the bridge's own account, not against spare CPU."""
    acks, forces, counts = _stream_async(vcan_iface, tmp_path, open_socketcan_bus, 1.0)
    # loose sanity: the slots due are about what the window between the acknowledges holds
    # (the first pair at the start, then one per 10 ms of the daemon's monotonic clock; the
    # frames' kernel time stamps are wall time; on a loaded host, inside user-mode-linux, the
    # slots due have been seen 5 % below the stamps' window), and the stream ran
    window_slots = 1 + (acks[1].timestamp - acks[0].timestamp) / 0.010
    assert 0.8 * window_slots - 5 <= counts["async_slots"] <= window_slots + 5, (
        counts,
        window_slots,
    )
    assert forces and counts["async_slots"] >= 50


def test_safety_cell_over_vcan_gives_the_in_process_frames_and_a_gfc_from_cansend(
    vcan_iface, tmp_path
):
    """The safety PLC, the drives' SRDOs and the host in two processes on SocketCAN; then a
    third-party GFC (can-utils) sends every drive's command consumer to its safe state."""
    scenario = REPO / "scenarios" / "cell_safety.toml"
    daemon_log = tmp_path / "daemon-frames.log"
    daemon = start_daemon(
        "--cell",
        str(scenario),
        "--stepped",
        "--frame-log",
        str(daemon_log),
        log=tmp_path / "up.out",
    )
    try:
        host = subprocess.run(
            [*HIL, "host", str(scenario), "--bus", "socketcan:vcan0", "--duration", "6.0"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
        )
        dump = subprocess.Popen(["candump", "-L", vcan_iface], stdout=subprocess.PIPE, text=True)
        time.sleep(0.3)
        subprocess.run(["cansend", vcan_iface, "001#"], check=True)
        time.sleep(0.5)
        dump.terminate()
    finally:
        assert stop_daemon(daemon) == 0
    assert host.returncode == 0, host.stderr
    values = dict(line.split()[:2] for line in host.stdout.splitlines() if len(line.split()) == 2)
    assert values["final_mode"] == "1" and values["emergency_stops"] == "0"
    assert float(values["overspeed_after_reaction_mm_s"]) == 0.0
    assert "0 handler errors" in (tmp_path / "up.out").read_text()
    frames = [line.split()[2] for line in dump.communicate(timeout=10)[0].splitlines()]

    def gfc_emcys(node: int) -> list[int]:
        """SRDO numbers in node's EMCY 0xFF44 frames (code 44FF, register, info byte 0)."""
        prefix = f"{0x80 + node:03X}#44FF"
        return [int(f[10:12], 16) for f in frames if f.startswith(prefix) and len(f) == 20]

    for node in (2, 3, 4, 5, 6):  # the command consumer (SRDO 2) of every drive saw the GFC
        assert gfc_emcys(node) == [2], (node, frames[:40])
    assert sorted(gfc_emcys(1)) == [2, 3, 4, 5, 6]  # the PLC's consumers of the speeds too
    across = daemon_log.read_text().splitlines()
    gfc = [i for i, line in enumerate(across) if " rx 001#" in line]
    assert gfc, "the daemon did not log the GFC"
    in_process_log = tmp_path / "inproc-frames.log"
    subprocess.run(
        [*HIL, "run", str(scenario), "--duration", "6.0", "--frame-log", str(in_process_log)],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=600,
    )
    assert len(across[: gfc[0]]) > 30_000
    assert across[: gfc[0]] == in_process_log.read_text().splitlines()
