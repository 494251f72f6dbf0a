"""BLDC drive benchmarks: controller step cost per cycle, stepped speed of the XY scenario.

1. Controller step cost (µs per call) of the host's per-cycle controllers
   (PI, 2-DOF current controller, active impedance), next to a baseline in
   the same run: the same 2-DOF state update written as numpy matrix
   products (the obvious way to step a state-space controller), which is
   what the plain-float step is meant to beat.
2. Stepped-time speed of the XY rod scenario at 2.5 kHz (400 µs cycle, the
   source's loop rate): simulated seconds per wall second on the lean
   in-process bus, next to the same run on python-can's ``virtual`` interface.

3. The drive's own cost per 1 ms cycle (process CPU, one drive in cst with a rod
   load, no bus): the sample-by-sample reference (`ReferenceBldcDrive`) against
   the drive as it runs (inlined period loop plus exact held-interval steps),
   and the XY rod scenario's real-time factor with each.

    python bench/bench_bldc.py [--duration S] [--calls N]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from controllers.current_control import ElectricalModel, PiCurrentController
from controllers.impedance import ActiveImpedance
from controllers.two_dof_current import TwoDofCurrentController, design_two_dof
from benchlib import per_call_us, stepped_speed_vs_virtual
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


def drive_cycle_cpu_us(factory, cycles: int) -> float:
    """Process CPU per 1 ms cycle of one drive in cst, sine target torque, rod load."""
    from devices.bldc.drive import BldcDrive  # noqa: F401  (import cost outside the timing)
    from hil.clock import SteppedClock
    from hil.protocols import cia402 as p

    clock = SteppedClock(1000)
    drive = factory(2, clock, moving_mass_kg=5.8)
    drive.load = lambda t_s, x_m, v_m_s: -200.0 * x_m  # stiff enough to stay off the stops
    store = drive.store
    store.write_value(p.MODES_OF_OPERATION, 0, int(p.Mode.CYCLIC_SYNC_TORQUE))
    for cw in (0x06, 0x07, 0x0F):
        store.write_value(p.CONTROLWORD, 0, cw)
    start = time.process_time()
    for k in range(cycles):
        clock.step()
        drive.on_sync_latched()
        store.write_value(p.TARGET_TORQUE, 0, round(300 * math.sin(2 * math.pi * 0.5e-3 * k)))
    return (time.process_time() - start) / cycles * 1e6


def xy_real_time_factor(duration_s: float) -> float:
    start = time.process_time()
    result = run_scenario(load_scenario(SCENARIO), duration_s=duration_s)
    return result.simulated_s / (time.process_time() - start)


def drive_costs(duration_s: float) -> None:
    from devices.bldc.drive import BldcDrive, ReferenceBldcDrive

    cycles = max(200, int(duration_s * 500))
    reference = drive_cycle_cpu_us(ReferenceBldcDrive, cycles)
    fast = drive_cycle_cpu_us(BldcDrive, cycles)
    print(f"BLDC drive CPU per 1 ms cycle (cst, {cycles} cycles, process time):")
    print(f"  {'reference, per period':28s} {reference:7.1f} us")
    print(f"  {'fast (as it runs)':28s} {fast:7.1f} us   ({reference / fast:.1f}x faster)")
    fast_rtf = xy_real_time_factor(duration_s)
    fast_integrate = BldcDrive._integrate_to
    BldcDrive._integrate_to = BldcDrive._integrate_per_call
    try:
        reference_rtf = xy_real_time_factor(duration_s)
    finally:
        BldcDrive._integrate_to = fast_integrate
    print(
        f"XY rod scenario (1 ms cycle, 2 drives), {duration_s:g} s simulated, CPU real-time factor:"
    )
    print(f"  {'reference drives':28s} {reference_rtf:6.2f}x")
    print(f"  {'fast drives':28s} {fast_rtf:6.2f}x   ({fast_rtf / reference_rtf:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--calls", type=int, default=20000)
    args = parser.parse_args()
    t0 = time.perf_counter()
    controller_costs(args.calls)
    drive_costs(args.duration)
    xy_speed(args.duration)
    print(f"(bench took {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
