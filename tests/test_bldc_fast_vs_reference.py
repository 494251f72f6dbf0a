"""The drive's fast paths against their references.

1. Within bounds: `BldcDrive` steps the PWM periods after the first of each velocity-loop
   interval by precomputed matrix powers (duty held in voltage mode; the closed current
   loop with its reference held otherwise, without A/D and duty quantisation inside the
   interval); `ReferenceBldcDrive` steps every period through the per-step methods. On
   the same inputs (a step and a sine, in every mode) the current and position stay
   within the bounds below; the bounds are a few A/D and duty quantisation steps' worth.
2. Bit for bit: `HeldReferenceBldcDrive` is the same model as `BldcDrive` (held stretches
   where `BldcDrive` takes them) stepped by the per-step methods, with every check row of
   a held stretch evaluated; `BldcDrive` runs the periods between on local variables and
   checks a held stretch by a bound first. Every state float and dictionary value agree
   after every cycle, in every mode, through trips, end stops and ramps. The operator
   hand's force (the linear_axis world's load) against its written-out form, bit for bit.

Every test of `BldcDrive` runs with both forms of its PWM kernel (the `kernel` fixture:
devices/bldc/pwm.py and its compiled twin devices/bldc/_pwm.c; the compiled one is skipped,
with the reason, when the extension is not built).
"""

from __future__ import annotations

import collections
import math
import random
import struct

import pytest

from devices.bldc import pwm
from devices.bldc.drive import BldcDrive, HeldReferenceBldcDrive, ReferenceBldcDrive
from devices.plants.linear_motor import LinearMotorAxis, LinearMotorParameters
from devices.plants.operator_hand import Grab, OperatorHand
from hil.clock import SteppedClock
from hil.protocols import bldc_drive_od as od
from hil.protocols import cia402 as p
from hil.protocols.cia402 import State

CYCLE_US = 1000
CYCLES = 400

try:
    from devices.bldc import _pwm as native_pwm

    NOT_BUILT = ""
except ImportError as error:  # no compiler at install: the pure-Python form only
    native_pwm, NOT_BUILT = None, str(error)

#: the PWM kernel's two forms (``BldcDrive.pwm_kernel``)
KERNELS = {"python": pwm, "native": native_pwm}


@pytest.fixture(params=list(KERNELS))
def kernel(request, monkeypatch):
    """``BldcDrive`` with the PWM kernel's pure-Python form, then with the compiled one."""
    module = KERNELS[request.param]
    if module is None:
        pytest.skip(f"the C kernel devices.bldc._pwm is not built: {NOT_BUILT}")
    monkeypatch.setattr(BldcDrive, "pwm_kernel", module)
    return module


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
    name, mode, command, current_bound_a, position_bound_m, kernel
):
    fast_i, fast_x = run(BldcDrive, mode, command)
    ref_i, ref_x = run(ReferenceBldcDrive, mode, command)
    assert max(abs(v) for v in ref_i) > 0.05  # the input moved the drive
    current_error = max(abs(a - b) for a, b in zip(fast_i, ref_i))
    position_error = max(abs(a - b) for a, b in zip(fast_x, ref_x))
    print(f"{name}: current {current_error:.3g} A, position {position_error:.3g} m")
    assert current_error <= current_bound_a
    assert position_error <= position_bound_m


# --- the fast paths against their per-step form, bit for bit ----------------------------
#
# `HeldReferenceBldcDrive` is `BldcDrive`'s model stepped by the per-step methods with every
# held-stretch check row evaluated; `BldcDrive` runs the plain periods on local variables
# (`_run_periods`) and takes the held stretches' checks from a bound. Every float of the
# state and every dictionary value must be the same bits after every cycle (the goldens in
# tests/replay depend on it).

MODES = {
    "voltage": od.VOLTAGE_MODE,
    "cst": int(p.Mode.CYCLIC_SYNC_TORQUE),
    "csv": int(p.Mode.CYCLIC_SYNC_VELOCITY),
    "csp": int(p.Mode.CYCLIC_SYNC_POSITION),
}


def _bits(value):
    return struct.pack("<d", value) if isinstance(value, float) else value


def _snapshot(drive) -> tuple:
    m, s = drive.motor, drive.stage
    state = (
        m.current_a,
        m.position_m,
        m.velocity_m_s,
        m.force_n,
        m.applied_voltage_v,
        s.applied_v,
        s._commanded_v,
        drive._current_integral_v,
        drive._current_sample_a,
        drive.current_reference_a,
        drive._velocity_integral_a,
        drive.loop_velocity_m_s,
        drive.limit_active,
        drive.power_on,
        drive._plant_us,
        drive._ramp,
        drive._sls_override,
        drive.drive.state,
    )
    return tuple(_bits(v) for v in state) + tuple(sorted(drive.store.values.items()))


def _hand():
    return OperatorHand([Grab(0.0, 0.0, 1000.0, 0.0)])  # held still: stiff load


def _hand_release():
    return OperatorHand([Grab(0.0, 0.08, 0.15, 0.05)])  # pull out, let go


def _hand_regrab():
    """Held, let go, grabbed again (the linear_axis world's laws: held, no force, held)."""
    return OperatorHand([Grab(0.0, 0.0, 0.06, 0.0), Grab(0.1, 0.02, 1000.0, 0.02)])


def _hand_pushed():
    return OperatorHand([Grab(0.0, 0.0, 1000.0, 0.0)], [(0.0, 0.0), (1.0, 20.0)])  # no laws


def _rod():
    return lambda t_s, x_m, v_m_s: -20.0 * x_m + 2.0 * math.sin(3.0 * t_s)


def _volts(k, cycle_us):
    return [(od.TARGET_VOLTAGE, 0, round(4000 * math.sin(2 * math.pi * 5 * k * cycle_us * 1e-6)))]


def _volt_step(k, cycle_us):
    return [(od.TARGET_VOLTAGE, 0, 0 if k < 20 else 9000)]


def _into_stop(k, cycle_us):
    return [(od.TARGET_VOLTAGE, 0, 8000 if k < 300 else -2000)]


def _torque(k, cycle_us):
    return [(p.TARGET_TORQUE, 0, round(600 * math.sin(2 * math.pi * 5 * k * cycle_us * 1e-6)))]


def _torque_big(k, cycle_us):
    return [(p.TARGET_TORQUE, 0, 0 if k < 10 else 3000)]


def _velocity_with_quick_stop(k, cycle_us):
    out = [(p.TARGET_VELOCITY, 0, 0 if k < 5 else 100_000 if k < 120 else -50_000)]
    if k == 150:
        out.append((p.CONTROLWORD, 0, 0x0B))  # quick stop: the ramp, then disabled
    if k == 200:
        out.append((p.CONTROLWORD, 0, 0x0F))
    return out


def _positions(k, cycle_us):
    return [(p.TARGET_POSITION, 0, round(40_000 * math.sin(2 * math.pi * 2 * k * cycle_us * 1e-6)))]


TRIP_LOW = [(od.CURRENT_SENSE, 5, 1000)]  # trip at the rated current
BIT_CASES = {
    # name: (cycle_us, mode, load, commands, cycles, drive params, writes before enabling)
    "voltage 400 hand": (400, "voltage", _hand, _volts, 300, {}, []),
    "voltage 400 release": (400, "voltage", _hand_release, _volts, 500, {}, []),
    "voltage 400 regrab": (400, "voltage", _hand_regrab, _volts, 400, {}, []),
    "cst 1000 hand regrab": (1000, "cst", _hand_regrab, _torque, 200, {}, []),
    "voltage 400 pushed": (400, "voltage", _hand_pushed, _volts, 100, {}, []),
    "voltage trip": (400, "voltage", None, _volt_step, 120, {}, TRIP_LOW),
    "voltage into stop": (1000, "voltage", None, _into_stop, 500, {}, []),
    "voltage no lag": (1000, "voltage", _rod, _volts, 100, {"bandwidth_hz": 1e9}, []),
    "cst 1000 rod": (1000, "cst", _rod, _torque, 200, {}, []),
    "cst limited, stop, trip": (1000, "cst", _rod, _torque_big, 300, {}, []),
    "cst 1230": (1230, "cst", _rod, _torque, 150, {}, []),
    "csv 4000 quick stop": (4000, "csv", _rod, _velocity_with_quick_stop, 250, {}, []),
    "csv 1000 quick stop": (1000, "csv", None, _velocity_with_quick_stop, 250, {}, []),
    "csp 1000": (1000, "csp", _rod, _positions, 300, {}, []),
    "csp 730": (730, "csp", _rod, _positions, 300, {}, []),
}


def run_bits(factory, case) -> list[tuple]:
    cycle_us, mode, load, commands, cycles, params, writes = case
    clock = SteppedClock(cycle_us)
    drive = factory(2, clock, moving_mass_kg=5.8, **params)
    load = load() if load else None
    if isinstance(load, OperatorHand):  # as the linear_axis world sets it
        drive.set_load(load.force_n, load.piece)
    else:
        drive.load = load
    store = drive.store
    for index, sub, value in writes:
        store.write_value(index, sub, value)
    store.write_value(p.MODES_OF_OPERATION, 0, MODES[mode])
    for cw in (0x06, 0x07, 0x0F):
        store.write_value(p.CONTROLWORD, 0, cw)
    trace = []
    for k in range(cycles):
        clock.step()
        drive.on_sync_latched()
        for index, sub, value in commands(k, cycle_us):
            store.write_value(index, sub, value)
        drive.step(clock.now_us)
        trace.append(_snapshot(drive))
    return trace


@pytest.mark.parametrize("name", list(BIT_CASES))
def test_fast_paths_are_bit_identical_to_the_per_step_form(name, kernel):
    case = BIT_CASES[name]
    reference = run_bits(HeldReferenceBldcDrive, case)
    fast = run_bits(BldcDrive, case)
    first = next((k for k, (a, b) in enumerate(zip(reference, fast)) if a != b), None)
    assert first is None, f"{name}: the state differs from cycle {first} on"


def test_the_bit_cases_reach_every_fast_path(monkeypatch, kernel):
    """The cases above run plain periods, accept held stretches from the bound and after
    an exact evaluation, refuse some, trip, hit an end stop and ramp."""
    seen = collections.Counter()
    run_periods, held, exceed = (
        BldcDrive._run_periods,
        BldcDrive._held_steps,
        BldcDrive._held_rows_exceed,
    )

    def count_run(self, t, t_us):
        reached = run_periods(self, t, t_us)
        seen["run"] += reached != t
        return reached

    def count_held(self, periods, t_us):
        taken = held(self, periods, t_us)
        seen["held taken" if taken else "held refused"] += 1
        return taken

    def count_exceed(maps, w, group, level):
        over = exceed(maps, w, group, level)
        seen[f"exact check {group} {'over' if over else 'under'}"] += 1
        return over

    kernel_load = BldcDrive._kernel_load

    def count_law(self, t):
        load = kernel_load(self, t)
        seen["load law"] += type(load) is tuple
        return load

    monkeypatch.setattr(BldcDrive, "_kernel_load", count_law)
    monkeypatch.setattr(BldcDrive, "_run_periods", count_run)
    monkeypatch.setattr(BldcDrive, "_held_steps", count_held)
    monkeypatch.setattr(BldcDrive, "_held_rows_exceed", staticmethod(count_exceed))
    states, positions, ramps = set(), set(), 0
    for case in BIT_CASES.values():
        for snapshot in run_bits(BldcDrive, case):
            states.add(snapshot[17])
            positions.add(struct.unpack("<d", snapshot[1])[0])
            ramps += snapshot[15] is not None
    for what in (
        "run",
        "held taken",
        "held refused",
        "exact check 1 under",
        "exact check 1 over",
        "load law",
    ):
        assert seen[what] > 0, what
    assert State.FAULT in states and State.QUICK_STOP_ACTIVE in states
    assert LinearMotorParameters().travel_m[1] in positions  # the mover reached a stop
    assert ramps > 0


@pytest.mark.parametrize("monotonic", [True, False], ids=["forward in time", "any order"])
def test_operator_hand_force_is_the_reference_force_bit_for_bit(monotonic):
    """The drive's load in the linear_axis world (called every PWM period): the cached
    hold point gives the bits of the force written out from the grabs."""
    rng = random.Random(14)
    grabs = [
        Grab(0.0, 0.0, 0.4, 0.0),  # held at once
        Grab(0.3, 0.08, 0.9, 0.25),  # overlaps the first: the first still wins until 0.4
        Grab(1.0, -0.05, 1.6, 0.5, stiffness_n_m=5000.0, damping_ns_m=50.0),
    ]
    pushes = [(0.2, 0.0), (0.5, 30.0), (0.5, -10.0), (1.2, 0.0)]
    times = [k * 5e-5 for k in range(34_000)]  # PWM instants over 1.7 s
    if not monotonic:
        rng.shuffle(times)
    for pushes_used in ((), pushes):
        fast, reference = OperatorHand(grabs, pushes_used), OperatorHand(grabs, pushes_used)
        for t in times:
            x, v = rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5)
            a, b = fast.force_n(t, x, v), reference.reference_force_n(t, x, v)
            assert struct.pack("<d", a) == struct.pack("<d", b), (t, x, v)


def test_operator_hand_laws_give_the_force_bit_for_bit():
    """``OperatorHand.piece``: wherever it gives a law, the law's floats are ``force_n``'s
    at every PWM instant of its interval (held grabs, overlapping grabs, no grab between
    them), asked in time order as the drive asks; with pushes it gives none."""
    rng = random.Random(16)
    grabs = [
        Grab(0.0, 0.0, 0.4, 0.0),
        Grab(0.3, 0.08, 0.9, 0.25),  # overlaps the first: the first wins until 0.4
        Grab(1.0, -0.05, 1.6, 0.5, stiffness_n_m=5000.0, damping_ns_m=50.0),
    ]
    hand, reference = OperatorHand(grabs), OperatorHand(grabs)
    laws = 0
    for k in range(0, 40_000, 7):
        t = k * 5e-5
        x = rng.uniform(-0.1, 0.1)  # the hold points set as the drive sets them, alike
        assert hand.force_n(t, x, 0.0) == reference.reference_force_n(t, x, 0.0)
        law = hand.piece(t)
        if law is None:
            continue
        lo, hi, kx, x0, kv = law
        assert lo <= t < hi
        laws += 1
        for step in range(0, 60):
            at = t + step * 5e-5
            if not lo <= at < hi:
                break
            x, v = rng.uniform(-0.1, 0.1), rng.uniform(-0.5, 0.5)
            expected = reference.reference_force_n(at, x, v)
            got = 0.0 + (kx * (x - x0) - kv * v)
            assert struct.pack("<d", got) == struct.pack("<d", expected), (at, law)
            assert pwm.load_force((hand.force_n, *law), at, x, v) == expected
    assert laws > 1000
    assert OperatorHand(grabs, [(0.0, 1.0), (2.0, 0.0)]).piece(0.5) is None


def test_coasting_under_a_load_is_the_per_step_mechanics_bit_for_bit():
    """LinearMotorAxis.coast (the drive's stage off, a world pushing): the floats of
    advance_mechanics called once per period, through an end stop and back."""
    params = LinearMotorParameters(moving_mass_kg=5.8)

    def push(t_s, x_m, v_m_s):  # into the upper stop, then back
        return 100.0 if t_s < 0.03 else -300.0 - 10.0 * x_m

    runs, steps = [], 1200
    for whole in (True, False):
        motor = LinearMotorAxis(params, 0.14)
        motor.velocity_m_s = 0.5
        trace = []
        for start in range(0, steps * 50, 100 * 50):
            if whole:
                motor.coast(push, start, 100, 50)
            else:
                for t in range(start, start + 100 * 50, 50):
                    force = push(t * 1e-6, motor.position_m, motor.velocity_m_s)
                    motor.advance_mechanics(0.0, force, 50 * 1e-6)
            state = (motor.position_m, motor.velocity_m_s, motor.current_a)
            trace.append(state + (motor.force_n, motor.applied_voltage_v))
        runs.append([struct.pack("<5d", *s) for s in trace])
    assert runs[0] == runs[1]
    positions = [struct.unpack("<5d", s)[0] for s in runs[0]]
    assert params.travel_m[1] in positions and positions[-1] < params.travel_m[1]
