"""CANopen Safety benchmarks: what the SRDO layer and the PLC cost a stepped cell.

1. One device step of the SRDO engine with a producer and a consumer (the
   drives' case: poll, refresh, a valid pair every 10 ms) against the same
   device's step with its SRDOs off (the baseline), in µs per step.
2. The PLC's scan (inputs, the safety monitor, outputs) in µs per scan,
   against the monitor's ``step`` alone (the pure logic, the baseline).
3. Simulated seconds per wall second of ``cell_safety`` (PLC, 2 BLDC drives,
   3 stepper cards, JR3, the person) on the lean in-process bus and on
   python-can's ``virtual`` interface.
4. The fast forms against their reference forms, interleaved in this process, on the
   state of a ``cell_safety`` run after ``--at`` simulated seconds: the PLC's scan
   (``SafetyPlc`` against ``ReferenceSafetyPlc``'s I/O) and a commissioned stepper card's
   safety report (``StepperCard._safety_demand`` against the axis methods).

    python bench/bench_safety.py [--duration S] [--calls N] [--at S]

Against an older tree (``--baseline REV``, a git revision extracted with ``git archive``):
``cell_safety`` stepped for ``--duration`` s in a fresh process per run, the baseline's
and this tree's runs alternating (ABBA) for ``--rounds`` rounds; process CPU per cycle
(medians) and the real-time factor by CPU; ``--instructions`` counts valgrind's
instructions per cycle of each tree too (deterministic, unlike CPU time on a shared
machine):

    python bench/bench_safety.py --baseline 2d59ddc --rounds 4 --duration 1 [--instructions]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

# As the `hil` command does, before numpy loads: single-threaded BLAS.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from benchlib import export_revision, per_call_us, stepped_speed_vs_virtual  # noqa: E402
from devices.bldc.drive import BldcDrive  # noqa: E402
from devices.safety_plc.plc import SafetyPlc  # noqa: E402
from hil.clock import SteppedClock  # noqa: E402
from hil.protocols import cia301 as c  # noqa: E402
from hil.protocols import safe_motion as sm  # noqa: E402
from hil.protocols import srdo  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from safety.modes import MonitorInputs, SafetyMonitor  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "cell_safety.toml"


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


def _cell_after(at_s: float) -> dict:
    """The devices of a ``cell_safety`` run stopped after ``at_s`` simulated seconds, with
    their ports replaced by no-ops (a repeated scan sends nothing anywhere)."""
    from types import SimpleNamespace

    from devices.canopen.node import CanopenDevice
    from hil.scenario import run_scenario

    built = []
    init = CanopenDevice.__init__

    def capture(self, *args, **kwargs):
        init(self, *args, **kwargs)
        built.append(self)

    CanopenDevice.__init__ = capture
    try:
        run_scenario(load_scenario(SCENARIO), duration_s=at_s)
    finally:
        CanopenDevice.__init__ = init
    quiet = SimpleNamespace(
        send=lambda *a: None, subscribe=lambda *a: None, unsubscribe=lambda *a: None
    )
    for device in built:
        device.port = quiet
    return {device.node_id: device for device in built}


def _interleaved(pairs: dict, calls: int, rounds: int = 8) -> None:
    """Each (reference, fast) pair timed in alternation (ABBA: neither always first), the
    median over ``rounds`` of the best of three (us per call)."""
    for name, (reference, fast) in pairs.items():
        times: dict[str, list[float]] = {"old": [], "new": []}
        for k in range(rounds):
            order = (("old", reference), ("new", fast))
            for label, fn in order if k % 2 == 0 else order[::-1]:
                best = min(timeit.repeat(fn, number=calls, repeat=3))
                times[label].append(best / calls * 1e6)
        o, n = statistics.median(times["old"]), statistics.median(times["new"])
        print(f"  {name:44s} reference {o:7.2f} us   fast {n:7.2f} us   {o / n:5.2f}x")


def fast_vs_reference(at_s: float, calls: int) -> None:
    from devices.safety_plc.plc import ReferenceSafetyPlc
    from devices.stepper.card import ReferenceStepperCard

    devices = _cell_after(at_s)
    plc, card = devices[1], devices[4]
    reference_plc = copy.copy(plc)  # the same state (shared), the reference's methods
    reference_plc.__class__ = ReferenceSafetyPlc
    reference_card = copy.copy(card)
    reference_card.__class__ = ReferenceStepperCard
    now = plc.clock.now_us
    limit = card.safety.limit_mm_s
    print(
        f"fast forms against their references, cell_safety state at t = {at_s:g} s "
        f"(PLC mode M{int(plc.monitor.mode)}, stepper speed limit {limit} mm/s), interleaved:"
    )
    out = plc.monitor._out(plc.monitor._levels.level or 1, [])
    distance = plc.inputs.scanner_distance_m
    _interleaved(
        {
            "PLC scan (SafetyPlc._scan)": (
                lambda: reference_plc._scan(now),
                lambda: plc._scan(now),
            ),
            "  of it: the monitored drives' speeds": (
                reference_plc._arm_speed,
                plc._arm_speed,
            ),
            "  of it: 0x2201 inputs": (
                lambda: reference_plc._write_inputs(distance, True),
                lambda: plc._write_inputs(distance, True),
            ),
            "  of it: 0x2202 status": (
                lambda: reference_plc._write_status(out, distance, 100),
                lambda: plc._write_status(out, distance, 100),
            ),
            "stepper card safety report (_safety_demand)": (
                lambda: reference_card._safety_demand(limit),
                lambda: card._safety_demand(limit),
            ),
        },
        max(100, calls // 5),
    )


# One run of cell_safety in a subprocess: prints {"cpu_us": .., "rtf_cpu": .., "cycles": ..}.
WORKER = r"""
import json, os, sys
for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")
from hil.scenario import load_scenario, run_scenario
if os.environ.get("BENCH_CYCLES_ONLY"):  # counting instructions: no metrics after the cycles
    from hil.host.programs import PROGRAMS
    for program in PROGRAMS.values():
        program.metrics = lambda self, truth=None: {}
result = run_scenario(load_scenario(sys.argv[1]), duration_s=float(sys.argv[2]))
print(json.dumps({
    "cpu_us": result.cpu_s * 1e6 / result.cycles,
    "rtf_cpu": result.simulated_s / result.cpu_s,
    "cycles": result.cycles,
}))
"""


def _run(tree: Path, duration_s: float, valgrind: bool = False) -> tuple[dict, int | None]:
    command = [sys.executable, "-c", WORKER, str(tree / "scenarios" / SCENARIO.name)]
    env = dict(os.environ, PYTHONPATH=str(tree))
    if valgrind:
        command = ["valgrind", "--tool=cachegrind", "--cache-sim=no"]
        command += ["--cachegrind-out-file=/dev/null", sys.executable, "-c", WORKER]
        command += [str(tree / "scenarios" / SCENARIO.name)]
        env["BENCH_CYCLES_ONLY"] = "1"
    out = subprocess.run(
        [*command, str(duration_s)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=3600,
    )
    refs = None
    if valgrind:
        line = [x for x in out.stderr.splitlines() if "I   refs:" in x or "I refs:" in x][-1]
        refs = int(line.split(":")[1].replace(",", ""))
    return json.loads(out.stdout.strip().splitlines()[-1]), refs


def against_baseline(revision: str, rounds: int, duration_s: float, instructions: bool) -> None:
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory(prefix="bench_safety_") as tmp:
        base = export_revision(revision, tmp)
        trees = {"baseline": base, "this tree": ROOT}
        runs: dict[str, list[dict]] = {label: [] for label in trees}
        for k in range(rounds):  # ABBA: neither tree always runs first
            order = list(trees) if k % 2 == 0 else list(trees)[::-1]
            for label in order:
                runs[label].append(_run(trees[label], duration_s)[0])
        counted = {}
        if instructions:
            for label, tree in trees.items():  # per cycle: a long run less a short one
                (short, i0), (long, i1) = (_run(tree, d, True) for d in (0.1, duration_s))
                counted[label] = (i1 - i0) / (long["cycles"] - short["cycles"])
    print(
        f"cell_safety stepped, {duration_s:g} s simulated, {rounds} runs per tree (ABBA), "
        f"baseline {revision}; process CPU per cycle (median, min..max):"
    )
    medians = {}
    for label, results in runs.items():
        cpu = [r["cpu_us"] for r in results]
        medians[label] = statistics.median(cpu)
        rtf = statistics.median(r["rtf_cpu"] for r in results)
        print(
            f"  {label:10s} {medians[label]:7.0f} us ({min(cpu):.0f}..{max(cpu):.0f}), "
            f"{rtf:.1f}x real time by CPU"
        )
    print(f"  ratio      {medians['baseline'] / medians['this tree']:.2f}x")
    if counted:
        b, n = counted["baseline"], counted["this tree"]
        print(
            f"instructions per cycle (valgrind): baseline {b / 1e6:.3f} M, this tree "
            f"{n / 1e6:.3f} M, {b / n:.2f}x"
        )
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--at", type=float, default=3.0, help="state for the fast forms (s)")
    parser.add_argument("--baseline", help="git revision to compare cell_safety against")
    parser.add_argument("--rounds", type=int, default=4, help="runs per tree (--baseline)")
    parser.add_argument("--instructions", action="store_true", help="valgrind (--baseline)")
    args = parser.parse_args()
    if args.baseline:
        against_baseline(args.baseline, args.rounds, args.duration, args.instructions)
        return
    step_costs(args.calls)
    scan_costs(args.calls)
    fast_vs_reference(args.at, args.calls)
    stepped_speed_vs_virtual(load_scenario(SCENARIO), args.duration, "cell_safety")


if __name__ == "__main__":
    main()
