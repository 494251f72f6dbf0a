"""CANopen Safety benchmarks: what the SRDO layer and the PLC cost a stepped cell.

1. One device step of the SRDO engine with a producer and a consumer (the
   drives' case: poll, refresh, a valid pair every 10 ms) against the same
   device's step with its SRDOs off (the baseline), in µs per step.
2. The PLC's scan (inputs, the safety monitor, outputs) in µs per scan,
   against the monitor's ``step`` alone (the pure logic, the baseline).
3. Simulated seconds per wall second of ``cell_safety`` (PLC, 2 BLDC drives,
   3 stepper cards, JR3, the person) on the lean in-process bus and on
   python-can's ``virtual`` interface.

    python bench/bench_safety.py [--duration S] [--calls N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchlib import per_call_us, stepped_speed_vs_virtual
from devices.bldc.drive import BldcDrive
from devices.safety_plc.plc import SafetyPlc
from hil.clock import SteppedClock
from hil.protocols import cia301 as c
from hil.protocols import safe_motion as sm
from hil.protocols import srdo
from hil.scenario import load_scenario
from safety.modes import MonitorInputs, SafetyMonitor

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "cell_safety.toml"


class _Port:
    """A bus port that loops the PLC's command back into the drive, like the dispatcher."""

    def __init__(self):
        self.handlers = {}

    def send(self, can_id, data):
        for handler in self.handlers.get(can_id, ()):
            handler(can_id, data)

    def subscribe(self, can_id, handler):
        self.handlers.setdefault(can_id, []).append(handler)

    def unsubscribe(self, can_id, handler):
        self.handlers.get(can_id, []).remove(handler)


def _drive(safety: bool):
    clock = SteppedClock(1000)
    drive = BldcDrive(2, clock, safety_plc_node=1 if safety else 0)
    port = _Port()
    drive.attach(port)
    drive.start()
    drive._on_nmt(c.NMT_ID, bytes((c.NmtCommand.START, 0)))
    normal, inverted = srdo.encode_pair(sm.SafetyCommand(3, sm.Stop.NONE, 650, 150).pack())
    cob = srdo.default_cob_ids(1, 1)

    def step():
        clock.step()
        if clock.now_us % 10_000 == 0:
            port.send(cob[0], normal)
            port.send(cob[1], inverted)
        drive.on_sync(None)

    return step


def step_costs(calls: int) -> None:
    plain = per_call_us(_drive(False), calls)
    safe = per_call_us(_drive(True), calls)
    print(f"BLDC drive step at 1 ms (PWM, loops, PDOs), {calls} steps:")
    print(f"  SRDOs off (baseline)        {plain:7.2f} us")
    print(f"  SRDO producer + consumer    {safe:7.2f} us  ({safe / plain:.2f}x)")


def scan_costs(calls: int) -> None:
    clock = SteppedClock(1000)
    plc = SafetyPlc(1, clock, monitored_nodes=[2, 3, 4, 5, 6])
    plc.attach(_Port())
    plc.start()
    plc._on_nmt(c.NMT_ID, bytes((c.NmtCommand.START, 0)))
    plc.inputs.scanner_distance_m = 2.5

    def scan():
        clock.step()
        plc.advance_to(clock.now_us)

    monitor = SafetyMonitor()
    inputs = MonitorInputs(arm_speed_mm_s=100.0, human_distance_m=2.5, safeguards_installed=0)
    pure = per_call_us(lambda: monitor.step(inputs), calls)
    full = per_call_us(scan, calls)
    print(f"Safety PLC, {calls} scans:")
    print(f"  SafetyMonitor.step alone (baseline) {pure:7.2f} us")
    print(f"  PLC scan with its I/O and SRDOs     {full:7.2f} us  ({full / pure:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--calls", type=int, default=5000)
    args = parser.parse_args()
    step_costs(args.calls)
    scan_costs(args.calls)
    stepped_speed_vs_virtual(load_scenario(SCENARIO), args.duration, "cell_safety")


if __name__ == "__main__":
    main()
