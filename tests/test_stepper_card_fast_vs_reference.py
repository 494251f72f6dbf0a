"""The stepper card's rest path against the card that steps every axis in full every cycle.

`StepperCard` skips the profile, the sample and the statusword of an axis at rest and
only holds its motor under the new load (`StepperAxis.settle`, `StepperShaft.hold`);
`ReferenceStepperCard` advances and samples every axis every step. Both get the same
random command stream (every dictionary write a master could make on the objects the
axes read: controlwords, modes, set-points with and without bit 5 / relative, start- and
stop-on-SYNC, halt and quick stop, pv velocities and 0x607F, csp targets, homing, steps
per revolution, ramp parameters), faults, safety stops and speed limits, and load torques
that follow the real shaft angle (so a shaft at rest keeps moving by a last bit, as under
the tentacle's cables) with overloads that slip a resting motor. After every step the
dictionary, the motors and the profiles must hold the same bits.
"""

from __future__ import annotations

import math
import random

import pytest

from devices.stepper.card import ReferenceStepperCard, StepperCard
from hil.clock import SteppedClock
from hil.protocols import cia402 as p
from hil.protocols import stepper_card_od as card_od
from hil.protocols.cia301 import SdoAbortError
from hil.protocols.safe_motion import SAFE_MOTION_CONFIG, Stop

CYCLE_US = 1000
CYCLES = 2500


def state(card) -> tuple:
    """Everything a step can change, as exact bits."""
    axes = tuple(
        (
            a.motor.real_steps.hex(),
            a.motor.commanded_steps.hex(),
            a.motor.lost_steps,
            a.motor.slip_events,
            a.profile.position.hex(),
            a.profile.velocity.hex(),
            a.profile.acceleration.hex(),
            a.drive.state,
        )
        for a in card.axes
    )
    values = tuple(sorted((k, repr(v)) for k, v in card.store.values.items()))
    return axes, values


def load_of(axis, k: int, rng: random.Random) -> float:
    """A cable-like load: a tension that follows the real angle, now and then an overload."""
    if axis.n == 3:
        return 0.0
    base = 0.4 + 0.3 * axis.n + 1e-3 * math.sin(axis.motor.real_angle_rad * 50.0)
    if k % 500 < 3 and axis.n == 1:
        return 2.6  # beyond the pull-out torque at standstill: the resting motor slips
    return -base if axis.n == 2 and k > 1500 else base


def commands(rng: random.Random):
    """The write stream of one cycle: a list of (index, sub, value) and card-level actions."""
    n = rng.randrange(4)
    off = 0x800 * n
    r = rng.random()
    if r < 0.03:
        return [("cw", n, rng.choice((0x06, 0x07, 0x0F, 0x0F, 0x02, 0x00, 0x80, 0x10F)))]
    if r < 0.09:
        target = rng.randrange(-4000, 4000)
        bits = rng.choice((0, 0x20, 0x40, 0x60))
        return [
            (p.PROFILE_VELOCITY + off, 0, rng.randrange(1000, 40000)),
            (p.PROFILE_ACCELERATION + off, 0, rng.randrange(2000, 60000)),
            (p.PROFILE_DECELERATION + off, 0, rng.randrange(2000, 90000)),
            (p.MOTION_PROFILE_TYPE + off, 0, rng.choice((0, 3))),
            (p.PROFILE_JERK + off, 1, rng.randrange(20000, 2000000)),
            (p.TARGET_POSITION + off, 0, target),
            ("cw", n, 0x0F | bits),
            ("cw", n, 0x1F | bits),
            ("cw", n, 0x0F | bits),
        ]
    if r < 0.11:
        return [(p.MODES_OF_OPERATION + off, 0, rng.choice((1, 1, 3, 6, 8)))]
    if r < 0.14:
        return [(p.TARGET_VELOCITY + off, 0, rng.randrange(-30000, 30000))]
    if r < 0.16:
        return [(p.MAX_PROFILE_VELOCITY + off, 0, rng.randrange(5000, 200000))]
    if r < 0.20:
        return [(p.TARGET_POSITION + off, 0, rng.randrange(-3000, 3000))]  # csp follows it
    if r < 0.21:
        return [(card_od.SYNC_MOTION, 1, rng.randrange(16))]
    if r < 0.215:
        return [(card_od.SYNC_MOTION, 2, 1 << n)]
    if r < 0.225:
        return [("cw", n, 0x10F), ("cw", n, 0x0F)]  # halt, then release
    if r < 0.23:
        return [(p.HOME_OFFSET + off, 0, rng.randrange(-500, 500)), ("cw", n, 0x1F)]
    if r < 0.232:
        return [(card_od.steps_per_rev_index(n), 1, rng.choice((200, 400, 1000, 4000)))]
    if r < 0.234:
        return [("inject", "driver_alarm", n)]
    if r < 0.238:
        return [("inject", "clear_driver_alarm", n)]
    if r < 0.242:
        return [("safety", rng.choice((Stop.NONE, Stop.NONE, Stop.OS, Stop.ES)), None)]
    if r < 0.246:
        return [("safety", Stop.NONE, rng.choice((None, 20.0, 80.0)))]
    if r < 0.25:
        return [(p.HALT_OPTION + off, 0, rng.choice((1, 2)))]
    return []


def apply(card, command) -> str:
    """One command on one card; returns what happened (both cards must agree)."""
    store = card.store
    try:
        kind = command[0]
        if kind == "cw":
            _, n, cw = command
            store.write_value(p.CONTROLWORD + 0x800 * n, 0, cw)
        elif kind == "inject":
            card.inject(command[1], axis=command[2])
        elif kind == "safety":
            card.apply_safety(command[1], command[2])
        elif kind == "mid":
            card.step(card.clock.now_us + CYCLE_US // 2)
        else:
            store.write_value(*command)
    except SdoAbortError as err:
        return f"abort {err}"
    return "ok"


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_fast_card_gives_the_reference_bits(seed):
    cards, clocks = [], []
    for cls in (StepperCard, ReferenceStepperCard):
        clock = SteppedClock(CYCLE_US)
        cards.append(cls(4, clock))
        clocks.append(clock)
    fast, reference = cards
    for card in cards:
        for n in range(4):
            card.store.write_value(p.MODES_OF_OPERATION + 0x800 * n, 0, 1)
            for cw in (0x06, 0x07, 0x0F):
                card.store.write_value(p.CONTROLWORD + 0x800 * n, 0, cw)
    command_rng, load_rng = random.Random(seed), random.Random(seed + 100)
    rested = slipped_at_rest = 0
    for k in range(CYCLES):
        stream = commands(command_rng)
        if command_rng.random() < 0.3:
            stream.append(("mid",))  # a step between SYNCs (real time, a safety change)
        answers = [[apply(card, c) for c in stream] for card in cards]
        assert answers[0] == answers[1], (k, stream)
        loads = [load_of(axis, k, load_rng) for axis in reference.axes]
        before = [(a.resting, a.motor.slip_events) for a in fast.axes]
        for card, clock in zip(cards, clocks):
            for axis, load in zip(card.axes, loads):
                axis.load_torque_nm = load
            clock.step()
            card.on_sync_latched()
            card.step(clock.now_us)
        rested += sum(axis.resting for axis in fast.axes)
        slipped_at_rest += sum(
            was_resting and a.motor.slip_events > slips
            for (was_resting, slips), a in zip(before, fast.axes)
        )
        assert state(fast) == state(reference), f"cycle {k} after {stream}"
    assert rested > CYCLES  # the rest path ran (else this test would prove nothing)
    assert slipped_at_rest > 0  # and a motor that was resting slipped


LIMITS_MM_S = (None, 0.0, 0.3, 5.0, 20.0, 80.0, 1e9)


@pytest.mark.parametrize("seed", [5, 6])
def test_safety_demand_is_the_axis_methods(seed):
    """A commissioned card's per-step safety report (``StepperCard._safety_demand``: does
    any axis ask for more than the limit, the fastest axis's speed) against the axis
    methods it writes out (``requests_more``, ``speed_mm_s``, as ``ReferenceStepperCard``
    asks them), on the same card after every step of the random command stream (every
    mode, halts, stops, csp targets beyond the limit), for limits from none to far above
    any speed and for travels of zero, small and large."""
    clock = SteppedClock(CYCLE_US)
    card = StepperCard(4, clock)
    for n in range(4):
        card.store.write_value(p.MODES_OF_OPERATION + 0x800 * n, 0, 1)
        for cw in (0x06, 0x07, 0x0F):
            card.store.write_value(p.CONTROLWORD + 0x800 * n, 0, cw)
    travels = (40.0, 0.0, 1e-3, 62.832, 5000.0)
    command_rng, load_rng = random.Random(seed), random.Random(seed + 100)
    outcomes = set()
    for k in range(CYCLES):
        for c in commands(command_rng):
            apply(card, c)
        for axis in card.axes:
            axis.load_torque_nm = load_of(axis, k, load_rng)
        clock.step()
        card.on_sync_latched()
        card.step(clock.now_us)
        if k % 7 == 0:
            n = command_rng.randrange(4)
            card.store.set(SAFE_MOTION_CONFIG, n + 1, command_rng.choice(travels))
        in_force = card.safety.limit_mm_s
        for limit in LIMITS_MM_S:
            card.safety.limit_mm_s = limit  # what the axis methods read
            fast = card._safety_demand(limit)
            reference = ReferenceStepperCard._safety_demand(card, limit)
            card.safety.limit_mm_s = in_force
            assert (fast[0], fast[1].hex()) == (reference[0], reference[1].hex()), (k, limit)
            outcomes.add((limit, fast[0], fast[1] > 0.0))
    # both answers and moving axes were seen (else the comparison proves little)
    assert {o[1] for o in outcomes} == {True, False}
    assert any(o[2] for o in outcomes)
