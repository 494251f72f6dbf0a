"""BLDC drive benchmarks: controller step cost per cycle, stepped speed of the XY scenario.

1. Controller step cost (µs per call) of the host's per-cycle controllers
   (PI, 2-DOF current controller, active impedance), next to a baseline in
   the same run: the same 2-DOF state update written as numpy matrix
   products (the obvious way to step a state-space controller), which is
   what the plain-float step is meant to beat.
2. Stepped-time speed of the XY rod scenario at 2.5 kHz (400 µs cycle, the
   source's loop rate): simulated seconds per wall second on the lean
   in-process bus, next to the same run on python-can's ``virtual`` interface.

3. The drive's own cost per 1 ms of device time (process CPU, one drive, no bus)
   in the four ways the scenarios drive it (voltage mode at 400 us with the hand,
   cst with the rod, csv at 4 ms, csp), interleaved, medians: the sample-by-sample
   reference (`ReferenceBldcDrive`), the per-step form of the drive's own model
   (`HeldReferenceBldcDrive`, the same bits as the fast drive) and the fast drive with
   each form of its PWM kernel (`devices/bldc/pwm.py`, pure Python, and its compiled
   twin `devices/bldc/_pwm.c`, when built); then the XY rod scenario's real-time factor
   with sample-by-sample drives and with the fast ones. ``--baseline REV`` also runs the
   same drive cases under the tree of a git revision (git archive), alternating
   subprocesses: old form against new form (this tree's drive as it runs: see
   ``hil.native``). ``--drive-only``: part 3 (and ``--baseline``) only.
   ``--instructions`` (with ``--baseline``): valgrind's instruction counts per 1 ms of
   the drive cases instead, both trees (deterministic on a loaded machine).

    python bench/bench_bldc.py [--duration S] [--calls N] [--reps N] [--baseline REV]
                               [--drive-only]
    python bench/bench_bldc.py --baseline REV --instructions [CASE ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from controllers.current_control import ElectricalModel, PiCurrentController
from controllers.impedance import ActiveImpedance
from controllers.two_dof_current import TwoDofCurrentController, design_two_dof
from benchlib import export_revision, per_call_us, stepped_speed_vs_virtual
from hil.scenario import load_scenario, run_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "xy_rod.toml"


def numpy_two_dof(design):
    """Baseline: the H-infinity part as x' = A x + B e, u = C x + D e with numpy arrays."""
    a, b, c, d = (
        np.asarray(m, dtype=float)
        for m in (design.hinf_a, design.hinf_b, design.hinf_c, design.hinf_d)
    )
    x = np.zeros((a.shape[0], 1))

    def step():
        nonlocal x
        e = np.array([[0.01]])
        u = c @ x + d @ e
        x = a @ x + b @ e
        return float(u[0, 0])

    return step


def controller_costs(calls: int) -> None:
    model = ElectricalModel()
    pi = PiCurrentController(3.0, 800.0, model.sample_s)
    design = design_two_dof(model)
    two_dof = TwoDofCurrentController(design)
    impedance = ActiveImpedance(
        delta_mass_kg=5.0, delta_damping_ns_m=20.0, delta_stiffness_n_m=300.0, accel_cutoff_hz=20.0
    )
    counts = iter(range(10**9))
    rows = [
        ("PI current controller", per_call_us(lambda: pi.step(1.0, 0.9), calls)),
        ("2-DOF current controller", per_call_us(lambda: two_dof.step(1.0, 0.9), calls)),
        ("active impedance", per_call_us(lambda: impedance.step(next(counts)), calls)),
    ]
    baseline = per_call_us(numpy_two_dof(design), calls)
    print(
        f"controller step cost per cycle ({calls} calls, best of 3); H-inf order "
        f"{design.hinf_order}"
    )
    for name, us in rows:
        print(f"  {name:28s} {us:7.2f} us")
    print(
        f"  {'baseline: numpy H-inf only':28s} {baseline:7.2f} us   "
        f"(2-DOF step is {baseline / rows[1][1]:.1f}x faster)"
    )


def xy_speed(duration_s: float) -> None:
    scenario = load_scenario(SCENARIO)
    scenario.cell = dataclasses.replace(scenario.cell, cycle_us=400)
    stepped_speed_vs_virtual(
        scenario, duration_s, "XY rod scenario at 2.5 kHz (400 us cycle, 2 drives)"
    )


#: one drive, no bus, the way the scenarios drive it: (cycle µs, mode, load, target object,
#: target per cycle k); the loads are those of the linear_axis and xy_rod worlds
DRIVE_CASES = {
    "voltage, 400 us, hand (current_step)": (
        400,
        -1,
        "hand",
        0x2010,
        lambda k: _sine(k, 4000, 2e-3),
    ),
    "cst, 1 ms, rod (xy_rod)": (1000, 10, "rod", 0x6071, lambda k: _sine(k, 300, 0.5e-3)),
    "csv, 4 ms, rod (cell_safety)": (4000, 9, "rod", 0x60FF, lambda k: _sine(k, 40_000, 2e-3)),
    "csp, 1 ms (impact_study)": (1000, 8, None, 0x607A, lambda k: _sine(k, 20_000, 1e-3)),
}


def _sine(k: int, amplitude: float, cycles_per_step: float) -> int:
    return round(amplitude * math.sin(2 * math.pi * cycles_per_step * k))


def drive_cycle_cpu_us(factory, case, cycles: int) -> float:
    """Process CPU per 1 ms of device time of one drive stepped as a stepped run does
    (SYNC: encoder latch and A/D, the target written, the firmware step), after 50 cycles
    of warm-up (the held-step maps are built once per drive)."""
    from devices.plants.linear_motor import FlexibleRod
    from devices.plants.operator_hand import Grab, OperatorHand
    from hil.clock import SteppedClock
    from hil.protocols import cia402 as p

    cycle_us, mode, load, target, command = case
    clock = SteppedClock(cycle_us)
    drive = factory(2, clock, moving_mass_kg=5.8)
    if load == "hand":  # held still: the stiff hand of current_step
        hand = OperatorHand([Grab(0.0, 0.0, 1000.0, 0.0)])
        if hasattr(drive, "set_load"):  # as the linear_axis world sets it
            drive.set_load(hand.force_n, hand.piece)
        else:  # a baseline before the hand's affine laws
            drive.load = hand.force_n
    elif load == "rod":
        drive.load = FlexibleRod().force_y_n
    store = drive.store
    store.write_value(p.MODES_OF_OPERATION, 0, mode)
    for cw in (0x06, 0x07, 0x0F):
        store.write_value(p.CONTROLWORD, 0, cw)
    start = None
    for k in range(50 + cycles):
        if k == 50:
            start = time.process_time()
        clock.step()
        drive.on_sync_latched()
        store.write_value(target, 0, command(k))
        drive.step(clock.now_us)
    return (time.process_time() - start) / (cycles * cycle_us) * 1e9


def xy_real_time_factor(duration_s: float) -> float:
    start = time.process_time()
    result = run_scenario(load_scenario(SCENARIO), duration_s=duration_s)
    return result.simulated_s / (time.process_time() - start)


def drive_costs_json(cycles: int, only: str | None = None) -> None:
    """``--drive-json``: this tree's BldcDrive per case (or only case ``only``), as JSON
    (run under a baseline's PYTHONPATH by ``--baseline`` and ``--instructions``)."""
    from devices.bldc.drive import BldcDrive
    from hil import native

    cases = {name: case for name, case in DRIVE_CASES.items() if only in (None, name)}
    figures = {name: drive_cycle_cpu_us(BldcDrive, case, cycles) for name, case in cases.items()}
    print(native.summary())
    print(json.dumps(figures))


def instructions_costs(revision: str, cases: list[str]) -> None:
    """Valgrind (cachegrind) instructions per 1 ms of device time of each case in
    ``revision``'s tree and in this one: the count of a run of 100 and of 400 cycles
    (after the same 50 warm-up cycles), subtracted, so start-up and set-up cancel.
    Deterministic, unlike CPU time on a shared machine."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="bench_bldc_") as baseline:
        export_revision(revision, baseline)
        build_kernel(baseline)
        trees = {revision: baseline, "this tree": str(root)}
        print(f"valgrind instructions per 1 ms of device time, {revision} against this tree:")
        for name in cases:
            cycle_us = DRIVE_CASES[name][0]
            per_ms = {}
            for tree, path in trees.items():
                counts = []
                for cycles in (100, 400):
                    command = ["valgrind", "--tool=cachegrind", "--cache-sim=no"]
                    command += ["--cachegrind-out-file=/dev/null", sys.executable, __file__]
                    command += ["--drive-json", "--cycles", str(cycles), "--case", name]
                    out = subprocess.run(
                        command,
                        env=dict(os.environ, PYTHONPATH=path),
                        cwd=path,
                        check=True,
                        capture_output=True,
                        text=True,
                    )
                    line = [x for x in out.stderr.splitlines() if "I" in x and "refs:" in x][-1]
                    counts.append(int(line.split(":")[1].replace(",", "")))
                per_ms[tree] = (counts[1] - counts[0]) / (300 * cycle_us / 1000)
            old, new = per_ms[revision], per_ms["this tree"]
            print(f"  {name:40s} {old / 1e3:8.1f} k -> {new / 1e3:8.1f} k   ({old / new:.2f}x)")


def kernel_forms() -> dict:
    """The fast drive with each form of its PWM kernel (the compiled one if built)."""
    from devices.bldc import pwm
    from devices.bldc.drive import BldcDrive

    forms = {"fast, Python kernel": type("PythonKernelDrive", (BldcDrive,), {"pwm_kernel": pwm})}
    try:
        from devices.bldc import _pwm
    except ImportError as error:
        print(f"(the compiled kernel is not built: {error})")
    else:
        forms["fast, compiled kernel"] = type(
            "CompiledKernelDrive", (BldcDrive,), {"pwm_kernel": _pwm}
        )
    return forms


def drive_costs(duration_s: float, reps: int, scenario: bool = True) -> None:
    from devices.bldc.drive import BldcDrive, HeldReferenceBldcDrive, ReferenceBldcDrive
    from hil import native

    cycles = max(200, int(duration_s * 250))
    forms = {
        "sample by sample": ReferenceBldcDrive,
        "per-step form": HeldReferenceBldcDrive,
        **kernel_forms(),
    }
    fastest = list(forms)[-1]
    figures = {name: {form: [] for form in forms} for name in DRIVE_CASES}
    for _ in range(reps):  # interleaved: a load change hits every form alike
        for name, case in DRIVE_CASES.items():
            for form, factory in forms.items():
                figures[name][form].append(drive_cycle_cpu_us(factory, case, cycles))
    print(
        f"BLDC drive CPU per 1 ms of device time (one drive, no bus, median of {reps}; "
        f"load average {os.getloadavg()[0]:.1f}; as it runs: {native.summary()}):"
    )
    for name, by_form in figures.items():
        fast = statistics.median(by_form[fastest])
        print(f"  {name}")
        for form, values in by_form.items():
            us = statistics.median(values)
            ratio = "" if form == fastest else f"   ({fastest} is {us / fast:.2f}x faster)"
            print(f"    {form:26s} {us:7.1f} us{ratio}")
    if not scenario:
        return
    fast_rtf = xy_real_time_factor(duration_s)
    fast_integrate = BldcDrive._integrate_to
    BldcDrive._integrate_to = BldcDrive._integrate_per_call
    BldcDrive.exact_held_steps = False  # the scenario's drives as ReferenceBldcDrive
    try:
        reference_rtf = xy_real_time_factor(duration_s)
    finally:
        BldcDrive._integrate_to = fast_integrate
        BldcDrive.exact_held_steps = True
    print(
        f"XY rod scenario (1 ms cycle, 2 drives), {duration_s:g} s simulated, CPU real-time factor:"
    )
    print(f"  {'sample-by-sample drives':28s} {reference_rtf:6.2f}x")
    print(f"  {'fast drives':28s} {fast_rtf:6.2f}x   ({fast_rtf / reference_rtf:.2f}x)")


def build_kernel(tree: str) -> None:
    """Build a baseline tree's compiled PWM kernel in place, if it has one (an exported
    tree has no built module: without this the baseline would run the Python form while
    this tree runs the compiled one). ``HIL_PURE_PYTHON=1`` still selects the Python form
    in both trees."""
    if (Path(tree) / "devices" / "bldc" / "_pwm.c").exists():
        subprocess.run(
            [sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
            cwd=tree,
            capture_output=True,
            check=False,
        )


def baseline_costs(revision: str, duration_s: float, reps: int) -> None:
    """This tree's drive against the drive of ``revision`` (git archive into a temporary
    directory), the same cases, subprocesses alternating between the two trees."""
    root = Path(__file__).resolve().parents[1]
    cycles = max(200, int(duration_s * 250))
    with tempfile.TemporaryDirectory(prefix="bench_bldc_") as baseline:
        export_revision(revision, baseline)
        build_kernel(baseline)
        trees = {revision: baseline, "this tree": str(root)}
        figures = {tree: [] for tree in trees}
        forms = {}
        for _ in range(reps):
            for tree, path in trees.items():
                env = dict(os.environ, PYTHONPATH=path)
                out = subprocess.run(
                    [sys.executable, __file__, "--drive-json", "--cycles", str(cycles)],
                    env=env,
                    cwd=path,
                    check=True,
                    capture_output=True,
                    text=True,
                ).stdout
                figures[tree].append(json.loads(out.splitlines()[-1]))
                forms[tree] = out.splitlines()[-2]
    print(
        f"BLDC drive CPU per 1 ms of device time, {revision} against this tree (median of {reps};"
        f" load average {os.getloadavg()[0]:.1f}; kernels: {forms}):"
    )
    for name in DRIVE_CASES:
        old = statistics.median(run[name] for run in figures[revision])
        new = statistics.median(run[name] for run in figures["this tree"])
        print(f"  {name:40s} {old:7.1f} -> {new:7.1f} us   ({old / new:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--calls", type=int, default=20000)
    parser.add_argument("--reps", type=int, default=3, help="interleaved repeats (medians)")
    parser.add_argument(
        "--baseline", metavar="REV", help="also: this tree's drive against REV's (git)"
    )
    parser.add_argument(
        "--drive-only", action="store_true", help="only the drive's own cost (and --baseline)"
    )
    parser.add_argument(
        "--instructions",
        nargs="*",
        metavar="CASE",
        help="with --baseline: valgrind instructions per 1 ms of these cases (none: all)",
    )
    parser.add_argument("--drive-json", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--case", help=argparse.SUPPRESS)
    parser.add_argument("--cycles", type=int, default=500, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.drive_json:
        drive_costs_json(args.cycles, args.case)
        return
    if args.instructions is not None and args.baseline:
        instructions_costs(args.baseline, args.instructions or list(DRIVE_CASES))
        return
    t0 = time.perf_counter()
    if not args.drive_only:
        controller_costs(args.calls)
    drive_costs(args.duration, args.reps, scenario=not args.drive_only)
    if args.baseline:
        baseline_costs(args.baseline, args.duration, args.reps)
    if not args.drive_only:
        xy_speed(args.duration)
    print(f"(bench took {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
