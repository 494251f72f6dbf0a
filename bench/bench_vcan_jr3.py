"""The JR3 bridge alone on a real kernel's vcan: pairs a second of its async stream at
10 ms, against a plain Python sender measured in the same guest.

    python bench/bench_vcan_jr3.py [--seconds S] [--runs N] [--timeout S]

Issue 14's real-kernel target: with the JR3 alone in the cell (``bench/jr3_alone.toml``),
the bridge README's async stream at 10 ms gives 100 +- 5 pairs a second inside
user-mode-linux. That is a rate on a shared machine, so it is measured here and never
asserted in a test; the vcan tier tests the bridge's account instead (every slot sent
or reported skipped, none lost).

On a host without AF_CAN the bench re-runs itself inside user-mode-linux through
``tools/vcan_uml.py`` (a host with ``vcan0`` runs it directly). Each run, in the guest:

    baseline  a Python process that sends the same two frames every 10 ms on absolute
              deadlines (time.sleep), the rate this guest gives a Python sender at all;
    daemon    ``hil up --bus socketcan:vcan0 --cell bench/jr3_alone.toml``, the stream
              started and stopped by cansend as in the README example.

Both rates count force frames (0x620) by their kernel time stamps over the window, and
the table prints the daemon's rate, its ratio to the baseline and the bridge's account
(slots due, pairs sent, skipped and late) from the line ``hil up`` prints at its stop.
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CELL = Path(__file__).with_name("jr3_alone.toml")
HIL = [sys.executable, "-m", "hil.cli"]
IFACE = "vcan0"
FORCE_ID, MOMENT_ID, ACK_ID, BOOTUP_ID = 0x620, 0x6A0, 0x120, 0x720
START_ASYNC_10MS = "220#C80010270000"  # the bridge README's example: 10 ms, 2 Hz cut-off
STOP = "2A0#"

_BASELINE_SENDER = """
import sys, time, can
bus = can.Bus(interface="socketcan", channel=sys.argv[1])
period, end = 0.010, time.monotonic() + float(sys.argv[2])
due = time.monotonic()
counter = 0
while due < end:
    data = bytes(6) + counter.to_bytes(2, "little")
    bus.send(can.Message(arbitration_id=0x620, data=data, is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x6A0, data=data, is_extended_id=False))
    counter = (counter + 1) % 65536
    due += period
    time.sleep(max(0.0, due - time.monotonic()))
bus.shutdown()
"""


class _Reader:
    """All frames on the interface, read in a thread (a socket left unread overflows)."""

    def __init__(self):
        import can

        self.bus = can.Bus(interface="socketcan", channel=IFACE)
        self.frames: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.frames.append(msg)

    def wait_for(self, arbitration_id: int, count: int, timeout_s: float = 120) -> None:
        deadline = time.monotonic() + timeout_s
        while sum(m.arbitration_id == arbitration_id for m in self.frames) < count:
            if time.monotonic() > deadline:
                raise RuntimeError(f"no {count} frames 0x{arbitration_id:03X} after {timeout_s} s")
            time.sleep(0.01)

    def stop(self) -> list:
        self._stop.set()
        self._thread.join(timeout=5)
        self.bus.shutdown()
        return list(self.frames)


def _rate(forces: list) -> float:
    """Force frames a second between the first and the last one's kernel time stamps."""
    if len(forces) < 2:
        return 0.0
    return (len(forces) - 1) / (forces[-1].timestamp - forces[0].timestamp)


def baseline_rate(seconds: float) -> float:
    reader = _Reader()
    try:
        subprocess.run(
            [sys.executable, "-c", _BASELINE_SENDER, IFACE, str(seconds)], check=True, timeout=600
        )
        time.sleep(0.1)
    finally:
        frames = reader.stop()
    return _rate([m for m in frames if m.arbitration_id == FORCE_ID])


def daemon_rate(seconds: float, log: Path) -> tuple[float, dict[str, int]]:
    reader = _Reader()
    with log.open("w") as out:
        daemon = subprocess.Popen(
            [*HIL, "up", "--bus", f"socketcan:{IFACE}", "--cell", str(CELL)],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
        )
    try:
        reader.wait_for(BOOTUP_ID, 1)
        subprocess.run(["cansend", IFACE, START_ASYNC_10MS], check=True)
        time.sleep(seconds)
        subprocess.run(["cansend", IFACE, STOP], check=True)
        reader.wait_for(ACK_ID, 2)
    finally:
        frames = reader.stop()
        daemon.send_signal(signal.SIGINT)
        daemon.wait(timeout=60)
    acks = [m for m in frames if m.arbitration_id == ACK_ID]
    forces = [m for m in frames if m.arbitration_id == FORCE_ID]
    window_s = acks[1].timestamp - acks[0].timestamp
    match = re.search(r"node 32 \(\w+\) timing: (.*)", log.read_text())
    account = {k: int(v) for k, v in (i.split("=") for i in match[1].split())} if match else {}
    return len(forces) / window_s, account


def inside(seconds: float, runs: int, workdir: Path) -> int:
    print(f"JR3 alone, async 10 ms, {seconds:g} s a run; target 100 +- 5 pairs/s")
    print(f"{'run':>3} {'baseline/s':>10} {'daemon/s':>9} {'ratio':>6}  account")
    for run in range(1, runs + 1):
        base = baseline_rate(seconds)
        rate, account = daemon_rate(seconds, workdir / f"up-{run}.out")
        ratio = rate / base if base else float("nan")
        print(f"{run:>3} {base:>10.1f} {rate:>9.1f} {ratio:>6.3f}  {account}", flush=True)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="stream length (default 3)")
    parser.add_argument("--runs", type=int, default=3, help="runs of each (default 3)")
    parser.add_argument("--timeout", type=float, default=900, help="guest timeout in s")
    parser.add_argument("--inside", metavar="DIR", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.inside:
        return inside(args.seconds, args.runs, Path(args.inside))
    sys.path.insert(0, str(ROOT / "tools"))
    import tempfile

    import vcan_uml

    with tempfile.TemporaryDirectory(prefix="bench-vcan-jr3-", dir=ROOT) as workdir:
        command = [sys.executable, __file__, "--seconds", str(args.seconds)]
        command += ["--runs", str(args.runs), "--inside", workdir]
        result = vcan_uml.run_with_vcan(
            command, timeout_s=args.timeout, cwd=str(ROOT), stdout=sys.stdout, stderr=sys.stderr
        )
    if result.in_uml:
        print(f"(inside user-mode-linux, guest ready after {result.boot_seconds:.1f} s)")
    return result.returncode


if __name__ == "__main__":
    sys.exit(main())
