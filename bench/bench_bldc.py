"""BLDC drive benchmarks: controller step cost per cycle, stepped speed of the XY scenario.

1. Controller step cost (µs per call) of the host's per-cycle controllers
   (PI, 2-DOF current controller, active impedance), next to a baseline in
   the same run: the same 2-DOF state update written as numpy matrix
   products (the obvious way to step a state-space controller), which is
   what the plain-float step is meant to beat.
2. Stepped-time speed of the XY rod scenario at 2.5 kHz (400 µs cycle, the
   source's loop rate): simulated seconds per wall second on the lean
   in-process bus, next to the same run on python-can's ``virtual`` interface.

    python bench/bench_bldc.py [--duration S] [--calls N]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from controllers.current_control import ElectricalModel, PiCurrentController
from controllers.impedance import ActiveImpedance
from controllers.two_dof_current import TwoDofCurrentController, design_two_dof
from benchlib import per_call_us, stepped_speed_vs_virtual
from hil.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "xy_rod.toml"



def numpy_two_dof(design):
    """Baseline: the H-infinity part as x' = A x + B e, u = C x + D e with numpy arrays."""
    a, b, c, d = (np.asarray(m, dtype=float) for m in (design.hinf_a, design.hinf_b,
                                                        design.hinf_c, design.hinf_d))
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
    impedance = ActiveImpedance(delta_mass_kg=5.0, delta_damping_ns_m=20.0,
                                delta_stiffness_n_m=300.0, accel_cutoff_hz=20.0)
    counts = iter(range(10**9))
    rows = [
        ("PI current controller", per_call_us(lambda: pi.step(1.0, 0.9), calls)),
        ("2-DOF current controller", per_call_us(lambda: two_dof.step(1.0, 0.9), calls)),
        ("active impedance", per_call_us(lambda: impedance.step(next(counts)), calls)),
    ]
    baseline = per_call_us(numpy_two_dof(design), calls)
    print(f"controller step cost per cycle ({calls} calls, best of 3); H-inf order "
          f"{design.hinf_order}")
    for name, us in rows:
        print(f"  {name:28s} {us:7.2f} us")
    print(f"  {'baseline: numpy H-inf only':28s} {baseline:7.2f} us   "
          f"(2-DOF step is {baseline / rows[1][1]:.1f}x faster)")


def xy_speed(duration_s: float) -> None:
    scenario = load_scenario(SCENARIO)
    scenario.cell = dataclasses.replace(scenario.cell, cycle_us=400)
    stepped_speed_vs_virtual(scenario, duration_s,
                             "XY rod scenario at 2.5 kHz (400 us cycle, 2 drives)")

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--calls", type=int, default=20000)
    args = parser.parse_args()
    t0 = time.perf_counter()
    controller_costs(args.calls)
    xy_speed(args.duration)
    print(f"(bench took {time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
