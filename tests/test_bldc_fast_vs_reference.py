"""The drive's exact held-interval stepping against the sample-by-sample reference.

`BldcDrive` steps the PWM periods after the first of each velocity-loop interval by
precomputed matrix powers (duty held in voltage mode; the closed current loop with
its reference held otherwise, without A/D and duty quantisation inside the interval);
`ReferenceBldcDrive` steps every period through the per-step methods. On the same
inputs (a step and a sine, in every mode) the current and position stay within the
bounds below; the bounds are a few A/D and duty quantisation steps' worth.
"""

from __future__ import annotations

import math

import pytest

from devices.bldc.drive import BldcDrive, ReferenceBldcDrive
from hil.clock import SteppedClock
from hil.protocols import bldc_drive_od as od
from hil.protocols import cia402 as p

CYCLE_US = 1000
CYCLES = 400


def run(factory, mode: int, command, rod_n_m: float = 20.0):
    clock = SteppedClock(CYCLE_US)
    drive = factory(2, clock, moving_mass_kg=5.8)
    drive.load = lambda t_s, x_m, v_m_s: -rod_n_m * x_m + 2.0 * math.sin(3.0 * t_s)
    store = drive.store
    store.write_value(p.MODES_OF_OPERATION, 0, mode)
    for cw in (0x06, 0x07, 0x0F):
        store.write_value(p.CONTROLWORD, 0, cw)
    currents, positions = [], []
    for k in range(CYCLES):
        clock.step()
        drive.on_sync_latched()
        index, value = command(k)
        store.write_value(index, 0, value)
        currents.append(drive.motor.current_a)
        positions.append(drive.motor.position_m)
    return currents, positions


def voltage_step(k):
    return od.TARGET_VOLTAGE, 0 if k < 20 else 3000


def voltage_sine(k):
    return od.TARGET_VOLTAGE, round(4000 * math.sin(2 * math.pi * 5 * k * 1e-3))


def torque_step(k):
    return p.TARGET_TORQUE, 0 if k < 20 else 500


def torque_sine(k):
    return p.TARGET_TORQUE, round(600 * math.sin(2 * math.pi * 5 * k * 1e-3))


def velocity_step(k):
    return p.TARGET_VELOCITY, 0 if k < 20 else 100_000  # 5 cm/s


def velocity_sine(k):
    return p.TARGET_VELOCITY, round(100_000 * math.sin(2 * math.pi * 2 * k * 1e-3))


CASES = [
    # measured: 4.7e-5 A / 2.4e-6 m, 7.9e-5 / 7.8e-6 (the load held over 1 ms),
    # 2.3e-3 / 2.5e-6 (runs into the end stop), 2.5e-3 / 1.5e-5, 0.033 / 3.8e-7, 0.032 / 3e-7
    ("voltage step", od.VOLTAGE_MODE, voltage_step, 2e-4, 2e-5),
    ("voltage sine", od.VOLTAGE_MODE, voltage_sine, 2e-4, 2e-5),
    ("cst step", int(p.Mode.CYCLIC_SYNC_TORQUE), torque_step, 0.01, 5e-5),
    ("cst sine", int(p.Mode.CYCLIC_SYNC_TORQUE), torque_sine, 0.01, 5e-5),
    ("csv step", int(p.Mode.CYCLIC_SYNC_VELOCITY), velocity_step, 0.1, 2e-6),
    ("csv sine", int(p.Mode.CYCLIC_SYNC_VELOCITY), velocity_sine, 0.1, 2e-6),
]


@pytest.mark.parametrize(
    "name, mode, command, current_bound_a, position_bound_m", CASES, ids=[case[0] for case in CASES]
)
def test_exact_held_steps_stay_within_bounds_of_the_sample_by_sample_reference(
    name, mode, command, current_bound_a, position_bound_m
):
    fast_i, fast_x = run(BldcDrive, mode, command)
    ref_i, ref_x = run(ReferenceBldcDrive, mode, command)
    assert max(abs(v) for v in ref_i) > 0.05  # the input moved the drive
    current_error = max(abs(a - b) for a, b in zip(fast_i, ref_i))
    position_error = max(abs(a - b) for a, b in zip(fast_x, ref_x))
    print(f"{name}: current {current_error:.3g} A, position {position_error:.3g} m")
    assert current_error <= current_bound_a
    assert position_error <= position_bound_m
