"""CiA 402 conformance of the 4-axis stepper card, driven by raw controlwords.

Everything goes over the bus as a master would send it: SDO writes of the
controlword (0x6040 + 0x800·n) and profile objects, SDO reads of the statusword
(0x6041) and of position / velocity actual, default TPDOs where a whole cycle
must be seen at once. Time is stepped (one SYNC = one 1 ms cycle of device
time), so profiles are sampled exactly once per cycle.

The state decoding masks are typed in here from CiA 402-2 (Table 30) rather
than imported from ``hil.protocols.cia402``, so a wrong mask there would fail
these tests too. Units are the card's: positions in steps, velocities in
0.1 step/s (0x608B = -1), accelerations in step/s², jerk in step/s³.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import pytest
from canopen.sdo.exceptions import SdoAbortedError

from tests.helpers import Cell, entry_of, make_cell

NODE = 4
EMCY_ID = 0x080 + NODE
CYCLE_S = 1e-3
VELOCITY_UNIT = 0.1  # step/s per count of 0x606C / 0x6081 / 0x60FF

# --- objects (axis 0) -------------------------------------------------------------------
ERROR_CODE, CONTROLWORD, STATUSWORD = 0x603F, 0x6040, 0x6041
QUICK_STOP_OPTION, HALT_OPTION = 0x605A, 0x605D
MODES, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL = 0x6064, 0x606C
TARGET_POSITION, HOME_OFFSET, SOFTWARE_LIMIT = 0x607A, 0x607C, 0x607D
MAX_PROFILE_VELOCITY, PROFILE_VELOCITY = 0x607F, 0x6081
PROFILE_ACCELERATION, PROFILE_DECELERATION, QUICK_STOP_DECELERATION = 0x6083, 0x6084, 0x6085
MOTION_PROFILE_TYPE, HOMING_METHOD, PROFILE_JERK = 0x6086, 0x6098, 0x60A4
DIGITAL_INPUTS, TARGET_VELOCITY = 0x60FD, 0x60FF
STEPS_PER_REV = 0x2000  # + axis, sub 1

# --- controlword commands (CiA 402-2 Table 29) ----------------------------------------------
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION = 0x06, 0x07, 0x0F
DISABLE_VOLTAGE, QUICK_STOP, DISABLE_OPERATION, FAULT_RESET = 0x00, 0x02, 0x07, 0x80
NEW_SET_POINT, CHANGE_SET_IMMEDIATELY, RELATIVE, HALT = 1 << 4, 1 << 5, 1 << 6, 1 << 8

# --- statusword ----------------------------------------------------------------------------------
TARGET_REACHED, INTERNAL_LIMIT, SET_POINT_ACK = 1 << 10, 1 << 11, 1 << 12
STATES = {  # (mask, value), CiA 402-2 Table 30
    "not ready to switch on": (0x4F, 0x00),
    "switch on disabled": (0x4F, 0x40),
    "ready to switch on": (0x6F, 0x21),
    "switched on": (0x6F, 0x23),
    "operation enabled": (0x6F, 0x27),
    "quick stop active": (0x6F, 0x07),
    "fault reaction active": (0x4F, 0x0F),
    "fault": (0x4F, 0x08),
}
READY_RELAY, DRIVER_ALARM_INPUT = 1 << 16, 1 << 17
POWER_STAGE_ALARM = 0x2310


def state_of(statusword: int) -> str:
    matches = [name for name, (mask, value) in STATES.items() if statusword & mask == value]
    assert len(matches) == 1, f"statusword 0x{statusword:04X} decodes as {matches}"
    return matches[0]


class Sample(NamedTuple):
    position: int  # 0x6064, steps
    velocity: int  # 0x606C, 0.1 step/s
    statusword: int


class Drive:
    """Axis ``axis`` of the card in a one-card cell, seen over SDO only."""

    def __init__(self, cell: Cell, axis: int = 0):
        self.cell, self.node, self.axis = cell, cell.node, axis
        self.controlword = 0

    @property
    def card(self):
        return self.cell.card

    @property
    def world(self):
        """The axis's truth (profile, motor) inside the virtual card, for world checks only."""
        return self.cell.card.axes[self.axis]

    def ix(self, index: int) -> int:
        return index + 0x800 * self.axis if 0x6000 <= index < 0x6800 else index + self.axis

    def write(self, index: int, value: int, sub: int = 0) -> None:
        entry_of(self.node, self.ix(index), sub).raw = value

    def read(self, index: int, sub: int = 0) -> int:
        return entry_of(self.node, self.ix(index), sub).raw

    def abort_of(self, index: int, value: int, sub: int = 0) -> int:
        with pytest.raises(SdoAbortedError) as info:
            self.write(index, value, sub)
        return info.value.code

    def cw(self, value: int) -> int:
        """Write the controlword; returns the statusword right after it."""
        self.controlword = value
        self.write(CONTROLWORD, value)
        return self.sw

    @property
    def sw(self) -> int:
        return self.read(STATUSWORD)

    @property
    def state(self) -> str:
        return state_of(self.sw)

    @property
    def position(self) -> int:
        return self.read(POSITION_ACTUAL)

    @property
    def velocity(self) -> int:
        return self.read(VELOCITY_ACTUAL)

    def enable(self) -> None:
        for command in (SHUTDOWN, SWITCH_ON, ENABLE_OPERATION):
            self.cw(command)
        assert self.state == "operation enabled"

    def profile(
        self,
        *,
        velocity: int = 10_000,
        accel: int = 10_000,
        decel: int = 10_000,
        quick_stop_decel: int = 100_000,
        s_curve: bool = False,
        jerk: int = 1_000_000,
    ) -> None:
        self.write(PROFILE_VELOCITY, velocity)
        self.write(PROFILE_ACCELERATION, accel)
        self.write(PROFILE_DECELERATION, decel)
        self.write(QUICK_STOP_DECELERATION, quick_stop_decel)
        self.write(MOTION_PROFILE_TYPE, 3 if s_curve else 0)
        self.write(PROFILE_JERK, jerk, sub=1)

    def set_point(
        self, target: int, *, immediate: bool = False, relative: bool = False, extra: int = 0
    ) -> int:
        """Profile position set-point with the bit 4 handshake; returns the statusword
        seen while bit 4 was high (it must carry set-point acknowledge)."""
        self.write(TARGET_POSITION, target)
        flags = (
            ENABLE_OPERATION
            | extra
            | (CHANGE_SET_IMMEDIATELY if immediate else 0)
            | (RELATIVE if relative else 0)
        )
        acknowledged = self.cw(flags | NEW_SET_POINT)
        self.cw(flags)
        return acknowledged

    def sync(self, n: int = 1) -> None:
        self.cell.sync(n)

    def trace(self, cycles: int) -> list[Sample]:
        """One sample per SYNC, read by SDO after each."""
        samples = []
        for _ in range(cycles):
            self.cell.sync()
            samples.append(Sample(self.position, self.velocity, self.sw))
        return samples

    def run_until(self, done, limit: int = 20_000) -> list[Sample]:
        samples = []
        for _ in range(limit):
            self.cell.sync()
            samples.append(Sample(self.position, self.velocity, self.sw))
            if done(samples[-1]):
                return samples
        raise AssertionError(f"condition not met within {limit} cycles; last {samples[-1]}")


@pytest.fixture
def drive():
    cell = make_cell((NODE,))
    cell.node.nmt.state = "OPERATIONAL"
    yield Drive(cell)
    cell.close()


@pytest.fixture
def pp(drive):
    """Axis 0 in profile position mode, operation enabled."""
    drive.write(MODES, 1)
    drive.enable()
    return drive


def at_target(target: int):
    return lambda s: s.statusword & TARGET_REACHED and s.position == target


# =========================================================================================
# Power drive system state machine: transitions 2-16 (CiA 402-2 §8.1.3)
# =========================================================================================
PATH_TO = {
    "switch on disabled": (),
    "ready to switch on": (SHUTDOWN,),
    "switched on": (SHUTDOWN, SWITCH_ON),
    "operation enabled": (SHUTDOWN, SWITCH_ON, ENABLE_OPERATION),
}

CONTROLWORD_TRANSITIONS = [
    # (transition, from state, controlword, state after it)
    (2, "switch on disabled", SHUTDOWN, "ready to switch on"),
    (3, "ready to switch on", SWITCH_ON, "switched on"),
    (4, "switched on", ENABLE_OPERATION, "operation enabled"),
    (5, "operation enabled", DISABLE_OPERATION, "switched on"),
    (6, "switched on", SHUTDOWN, "ready to switch on"),
    (7, "ready to switch on", DISABLE_VOLTAGE, "switch on disabled"),
    (7, "ready to switch on", QUICK_STOP, "switch on disabled"),
    (8, "operation enabled", SHUTDOWN, "ready to switch on"),
    (9, "operation enabled", DISABLE_VOLTAGE, "switch on disabled"),
    (10, "switched on", DISABLE_VOLTAGE, "switch on disabled"),
    (10, "switched on", QUICK_STOP, "switch on disabled"),
    (11, "operation enabled", QUICK_STOP, "quick stop active"),
    (11, "operation enabled", 0x0B, "quick stop active"),  # enable bits kept, bit 2 low
]


def test_power_on_ends_in_switch_on_disabled(drive):
    """Transitions 0 and 1 are automatic: the first statusword shows switch on disabled."""
    assert drive.state == "switch on disabled"


@pytest.mark.parametrize(
    "transition, start, controlword, expected",
    CONTROLWORD_TRANSITIONS,
    ids=[f"{t}-{s.replace(' ', '_')}-cw{cw:02X}" for t, s, cw, _ in CONTROLWORD_TRANSITIONS],
)
def test_controlword_transition_gives_the_state_of_the_statusword(
    drive, transition, start, controlword, expected
):
    drive.write(QUICK_STOP_OPTION, 6)  # stay in quick stop active (transition 11 visible)
    for command in PATH_TO[start]:
        drive.cw(command)
    assert drive.state == start
    assert state_of(drive.cw(controlword)) == expected
    drive.sync(3)
    assert drive.state == expected  # and it stays there


def test_commands_that_do_not_apply_change_no_state(drive):
    assert state_of(drive.cw(ENABLE_OPERATION)) == "switch on disabled"  # needs 2 first
    assert state_of(drive.cw(SWITCH_ON)) == "switch on disabled"
    drive.cw(SHUTDOWN)
    assert state_of(drive.cw(SHUTDOWN | 0x08)) == "ready to switch on"  # 0xxx x110 is shutdown


def test_transition_12_quick_stop_ramp_ends_in_switch_on_disabled(pp):
    pp.write(QUICK_STOP_OPTION, 2)
    pp.set_point(100_000)
    pp.trace(200)
    assert state_of(pp.cw(QUICK_STOP)) == "quick stop active"
    samples = pp.run_until(lambda s: state_of(s.statusword) != "quick stop active")
    assert state_of(samples[-1].statusword) == "switch on disabled"
    assert samples[-2].velocity == 0 or samples[-1].velocity == 0


def test_transition_12_disable_voltage_leaves_quick_stop_active(pp):
    pp.write(QUICK_STOP_OPTION, 6)
    pp.cw(QUICK_STOP)
    pp.sync(5)
    assert pp.state == "quick stop active"
    assert state_of(pp.cw(DISABLE_VOLTAGE)) == "switch on disabled"


def test_transition_16_enable_operation_returns_from_quick_stop_active(pp):
    pp.write(QUICK_STOP_OPTION, 5)
    pp.cw(QUICK_STOP)
    pp.sync(5)
    assert pp.state == "quick stop active"
    assert state_of(pp.cw(ENABLE_OPERATION)) == "operation enabled"


@pytest.mark.parametrize("start", list(PATH_TO))
def test_transitions_13_14_fault_from_any_state(drive, start):
    for command in PATH_TO[start]:
        drive.cw(command)
    drive.card.inject("driver_alarm", axis=0)
    drive.sync(2)  # standstill: the fault reaction has nothing to ramp down
    assert drive.state == "fault"


def test_transition_13_fault_reaction_ramps_down_then_14_fault(pp):
    pp.profile(velocity=20_000, quick_stop_decel=100_000)  # 2000 step/s, ramp down 20 ms
    pp.set_point(1_000_000)
    pp.trace(300)
    assert pp.velocity == 20_000
    pp.card.inject("driver_alarm", axis=0)
    assert pp.state == "fault reaction active"
    samples = pp.run_until(lambda s: state_of(s.statusword) == "fault")
    reacting = samples[:-1]
    assert all(state_of(s.statusword) == "fault reaction active" for s in reacting)
    assert 18 <= len(reacting) <= 21, "fault reaction = quick stop ramp 2000 step/s at 100000/s²"
    assert all(b.velocity < a.velocity for a, b in zip(reacting, reacting[1:]))
    assert samples[-1].velocity == 0


def test_transition_15_fault_reset_returns_to_switch_on_disabled(pp):
    pp.card.inject("driver_alarm", axis=0)
    pp.sync()
    pp.card.inject("clear_driver_alarm", axis=0)
    pp.cw(0)
    assert state_of(pp.cw(FAULT_RESET)) == "switch on disabled"
    pp.enable()  # and the axis can be enabled again


def test_each_axis_has_its_own_state_machine_at_its_0x800_offset(drive):
    axes = [Drive(drive.cell, axis=n) for n in range(4)]
    axes[3].write(MODES, 1)
    axes[3].enable()  # 0x7840 / 0x7841
    axes[1].cw(SHUTDOWN)  # 0x6840
    assert [a.state for a in axes] == [
        "switch on disabled",
        "ready to switch on",
        "switch on disabled",
        "operation enabled",
    ]
    axes[3].set_point(-250)
    mark = drive.cell.mark()
    axes[3].run_until(at_target(-250))
    tpdo1 = drive.cell.sent(0x180 + NODE, since=mark)[-1]  # four statuswords
    assert list(struct.unpack("<4H", tpdo1.data)) == [a.sw for a in axes]
    tpdo3 = drive.cell.sent(0x380 + NODE, since=mark)[-1]  # positions of axes 2 and 3
    assert struct.unpack("<2i", tpdo3.data) == (0, -250)
    assert axes[0].position == 0 and axes[0].world.profile.at_rest


# =========================================================================================
# Fault reset, EMCY, error code, readiness relay
# =========================================================================================
def test_fault_reset_is_refused_while_the_fault_cause_persists(pp):
    pp.card.inject("driver_alarm", axis=0)
    pp.sync()
    for _ in range(3):
        pp.cw(0)
        assert state_of(pp.cw(FAULT_RESET)) == "fault"
    assert pp.read(ERROR_CODE) == POWER_STAGE_ALARM


def test_fault_reset_acts_only_on_the_rising_edge_of_bit_7(pp):
    pp.card.inject("driver_alarm", axis=0)
    pp.sync()
    pp.cw(0)
    assert state_of(pp.cw(FAULT_RESET)) == "fault"  # edge, but the alarm is still there
    pp.card.inject("clear_driver_alarm", axis=0)
    pp.sync()
    assert pp.state == "fault"  # the cause went away: no reset without a command
    assert state_of(pp.cw(FAULT_RESET)) == "fault"  # bit 7 still high: no edge
    assert state_of(pp.cw(FAULT_RESET | 0x01)) == "fault"  # other bits change, bit 7 held
    assert state_of(pp.cw(0)) == "fault"  # falling edge
    assert state_of(pp.cw(FAULT_RESET)) == "switch on disabled"  # rising edge


def test_driver_alarm_sends_emcy_0x2310_and_sets_error_code(pp):
    mark = pp.cell.mark()
    pp.card.inject("driver_alarm", axis=0)
    frames = pp.cell.sent(EMCY_ID, since=mark)
    assert len(frames) == 1
    code, register = struct.unpack_from("<HB", frames[0].data)
    assert (code, len(frames[0].data)) == (POWER_STAGE_ALARM, 8)
    assert register & 0x01 and register & 0x02  # generic + current
    assert pp.read(0x1001) == register
    assert pp.read(ERROR_CODE) == POWER_STAGE_ALARM
    pp.sync()
    pp.card.inject("clear_driver_alarm", axis=0)
    mark = pp.cell.mark()
    pp.cw(0)
    pp.cw(FAULT_RESET)
    frames = pp.cell.sent(EMCY_ID, since=mark)
    assert [struct.unpack_from("<HB", f.data) for f in frames] == [(0x0000, 0)]  # error reset
    assert pp.read(ERROR_CODE) == 0
    assert pp.read(0x1001) == 0


def test_readiness_relay_drops_on_driver_alarm(pp):
    inputs = pp.read(DIGITAL_INPUTS)
    assert inputs & READY_RELAY and not inputs & DRIVER_ALARM_INPUT
    pp.card.inject("driver_alarm", axis=0)
    inputs = pp.read(DIGITAL_INPUTS)
    assert not inputs & READY_RELAY and inputs & DRIVER_ALARM_INPUT
    pp.sync(3)
    assert not pp.read(DIGITAL_INPUTS) & READY_RELAY
    other = Drive(pp.cell, axis=1)
    assert other.read(DIGITAL_INPUTS) & READY_RELAY  # only the alarmed axis
    pp.card.inject("clear_driver_alarm", axis=0)
    assert pp.read(DIGITAL_INPUTS) & READY_RELAY


# =========================================================================================
# Halt and quick stop
# =========================================================================================
def test_halt_decelerates_to_standstill_and_release_resumes_the_move(pp):
    pp.profile(velocity=20_000, accel=20_000, decel=40_000)  # 2000 step/s, down in 50 ms
    target = 3000
    pp.set_point(target)
    pp.trace(200)
    assert pp.velocity == 20_000
    pp.cw(ENABLE_OPERATION | HALT)
    samples = pp.run_until(lambda s: s.velocity == 0)
    assert 49 <= len(samples) <= 51, "halt option 1: slow-down ramp with 0x6084"
    assert all(state_of(s.statusword) == "operation enabled" for s in samples)
    stopped_at = samples[-1].position
    held = pp.trace(100)
    assert {s.position for s in held} == {stopped_at}
    assert all(s.statusword & TARGET_REACHED for s in held)  # pp: halted at standstill
    assert all(state_of(s.statusword) == "operation enabled" for s in held)
    assert stopped_at < target
    pp.cw(ENABLE_OPERATION)
    samples = pp.run_until(at_target(target))
    assert max(s.velocity for s in samples) == 20_000
    assert pp.trace(20)[-1].position == target


def test_halt_option_2_stops_with_the_quick_stop_deceleration(pp):
    pp.write(HALT_OPTION, 2)
    pp.profile(velocity=20_000, accel=100_000, decel=20_000, quick_stop_decel=100_000)
    pp.set_point(1_000_000)
    pp.trace(100)
    pp.cw(ENABLE_OPERATION | HALT)
    samples = pp.run_until(lambda s: s.velocity == 0)
    assert 19 <= len(samples) <= 21  # 2000 step/s at 0x6085 = 100000 step/s², not 0x6084
    assert pp.state == "operation enabled"
    assert pp.abort_of(HALT_OPTION, 3) == 0x0609_0030


QUICK_STOP_CASES = [
    # option, ramp cycles at 2000 step/s (0x6084 = 20000, 0x6085 = 100000), state after
    (1, 100, "switch on disabled"),
    (2, 20, "switch on disabled"),
    (5, 100, "quick stop active"),
    (6, 20, "quick stop active"),
]


@pytest.mark.parametrize("option, ramp_cycles, final", QUICK_STOP_CASES)
def test_quick_stop_option_code_ramp_and_final_state(pp, option, ramp_cycles, final):
    pp.write(QUICK_STOP_OPTION, option)
    pp.profile(velocity=20_000, accel=100_000, decel=20_000, quick_stop_decel=100_000)
    pp.set_point(1_000_000)
    pp.trace(100)
    assert pp.velocity == 20_000
    assert state_of(pp.cw(QUICK_STOP)) == "quick stop active"
    samples = pp.run_until(lambda s: s.velocity == 0)
    assert ramp_cycles - 1 <= len(samples) <= ramp_cycles + 1
    assert all(state_of(s.statusword) == "quick stop active" for s in samples[:-1])
    after = pp.trace(10)
    assert all(state_of(s.statusword) == final for s in after)
    assert len({s.position for s in after}) == 1
    if option in (5, 6):
        assert state_of(pp.cw(ENABLE_OPERATION)) == "operation enabled"  # transition 16
        target = after[-1].position + 500
        pp.set_point(target)
        pp.run_until(at_target(target))
    else:
        assert state_of(pp.cw(ENABLE_OPERATION)) == "switch on disabled"  # no 16 after 1/2


def test_quick_stop_option_0_disables_the_drive_at_once(pp):
    pp.write(QUICK_STOP_OPTION, 0)
    pp.profile(velocity=20_000, accel=100_000)
    pp.set_point(1_000_000)
    pp.trace(100)
    assert state_of(pp.cw(QUICK_STOP)) == "switch on disabled"
    assert pp.velocity == 0
    stopped_at = pp.position
    assert {s.position for s in pp.trace(20)} == {stopped_at}


def test_quick_stop_option_code_outside_the_list_is_refused(drive):
    assert drive.abort_of(QUICK_STOP_OPTION, 3) == 0x0609_0030
    assert drive.read(QUICK_STOP_OPTION) == 2


# =========================================================================================
# Modes of operation
# =========================================================================================
@pytest.mark.parametrize("mode", [1, 3, 6, 8, 1])
def test_mode_display_follows_modes_of_operation(drive, mode):
    drive.write(MODES, mode)
    assert drive.read(MODES_DISPLAY) == mode


def test_unsupported_mode_2_is_refused_and_changes_nothing(drive):
    drive.write(MODES, 1)
    assert drive.abort_of(MODES, 2) == 0x0609_0030
    assert (drive.read(MODES), drive.read(MODES_DISPLAY)) == (1, 1)
    assert not drive.read(0x6502) & (1 << 1)  # not advertised in supported drive modes


# =========================================================================================
# Profile position mode
# =========================================================================================
def test_target_reached_bit_10_is_clear_while_moving_and_set_at_the_target(pp):
    assert pp.sw & TARGET_REACHED
    pp.set_point(500)
    samples = pp.run_until(at_target(500))
    assert all(not s.statusword & TARGET_REACHED for s in samples[:-1])
    assert len(samples) > 100
    assert all(s.statusword & TARGET_REACHED and s.position == 500 for s in pp.trace(10))


def test_set_point_acknowledge_handshake(pp):
    pp.write(TARGET_POSITION, 200)
    assert not pp.sw & SET_POINT_ACK
    assert pp.cw(ENABLE_OPERATION | NEW_SET_POINT) & SET_POINT_ACK
    pp.sync(3)
    assert pp.sw & SET_POINT_ACK  # held while bit 4 is high
    assert not pp.cw(ENABLE_OPERATION) & SET_POINT_ACK  # bit 4 low, buffer free: released
    pp.run_until(at_target(200))


def test_new_set_point_needs_a_rising_edge_of_bit_4(pp):
    pp.set_point(100)
    pp.run_until(at_target(100))
    pp.cw(ENABLE_OPERATION | NEW_SET_POINT)
    pp.write(TARGET_POSITION, 900)
    pp.cw(ENABLE_OPERATION | NEW_SET_POINT)  # bit 4 still high: no new set-point
    assert {s.position for s in pp.trace(50)} == {100}
    pp.cw(ENABLE_OPERATION)
    pp.cw(ENABLE_OPERATION | NEW_SET_POINT)
    pp.cw(ENABLE_OPERATION)
    pp.run_until(at_target(900))


def test_relative_set_point_adds_to_the_previous_target(pp):
    pp.set_point(1000)
    pp.run_until(at_target(1000))
    pp.set_point(-300, relative=True)
    pp.run_until(at_target(700))
    pp.set_point(50, relative=True)
    pp.run_until(at_target(750))
    pp.set_point(400)  # absolute again
    pp.run_until(at_target(400))


def test_change_set_immediately_replaces_the_running_move(pp):
    pp.profile(velocity=20_000, accel=20_000, decel=20_000)
    pp.set_point(5000)
    pp.trace(300)
    assert not pp.sw & SET_POINT_ACK
    ack = pp.set_point(400, immediate=True)
    assert ack & SET_POINT_ACK
    samples = pp.run_until(at_target(400))
    assert max(s.position for s in samples) < 5000  # never went on to the old target
    assert all(s.position == 400 for s in pp.trace(20))


def test_buffered_set_point_starts_when_the_current_one_is_reached(pp):
    pp.profile(velocity=20_000, accel=20_000, decel=20_000)
    pp.set_point(1000)
    pp.trace(50)
    ack = pp.set_point(2000)  # bit 5 clear: buffered behind the running move
    assert ack & SET_POINT_ACK
    assert pp.sw & SET_POINT_ACK, "buffer full: acknowledge stays set after bit 4 falls"
    samples = pp.run_until(at_target(2000))
    positions = [s.position for s in samples]
    halt = next(i for i, s in enumerate(samples) if s.velocity == 0)
    assert samples[halt].position == 1000, "the first set-point is completed to standstill"
    assert all(not s.statusword & TARGET_REACHED for s in samples[:-1])
    assert max(positions) == 2000
    taken_over = next(i for i, s in enumerate(samples) if s.position > 1000)
    assert not samples[taken_over].statusword & SET_POINT_ACK, (
        "buffer free again once the buffered set-point is processed: bit 12 must drop"
    )
    assert not pp.sw & SET_POINT_ACK


def test_software_position_limits_clamp_the_target_and_set_bit_11(pp):
    pp.profile(velocity=50_000, accel=50_000, decel=50_000)
    pp.write(SOFTWARE_LIMIT, -500, sub=1)
    pp.write(SOFTWARE_LIMIT, 800, sub=2)
    assert pp.set_point(5000) & INTERNAL_LIMIT
    samples = pp.run_until(at_target(800))
    assert max(s.position for s in samples) == 800
    assert all(s.statusword & INTERNAL_LIMIT for s in samples)
    pp.set_point(-2000)
    samples = pp.run_until(at_target(-500))
    assert min(s.position for s in samples) == -500
    assert pp.sw & INTERNAL_LIMIT
    pp.set_point(100)  # inside the limits: bit 11 clears
    assert not pp.run_until(at_target(100))[-1].statusword & INTERNAL_LIMIT


# =========================================================================================
# Profile velocity, homing, cyclic synchronous position
# =========================================================================================
def test_profile_velocity_mode_reaches_the_target_velocity(drive):
    drive.profile(velocity=10_000, accel=50_000, decel=50_000)  # 0x6081 is a pp parameter
    drive.write(MODES, 3)
    drive.enable()
    drive.write(TARGET_VELOCITY, 30_000)  # 3000 step/s: above 0x6081, below 0x607F
    samples = drive.run_until(lambda s: s.statusword & TARGET_REACHED, limit=500)
    assert samples[-1].velocity == 30_000
    assert 59 <= len(samples) <= 61  # 3000 step/s at 50000 step/s²
    assert all(s.velocity == 30_000 for s in drive.trace(20))
    drive.write(TARGET_VELOCITY, -15_000)
    samples = drive.run_until(lambda s: s.statusword & TARGET_REACHED, limit=500)
    assert samples[-1].velocity == -15_000
    drive.write(MAX_PROFILE_VELOCITY, 5_000)  # 0x607F does limit pv
    drive.write(TARGET_VELOCITY, 30_000)
    drive.trace(200)
    assert drive.velocity == 5_000


def test_homing_method_37_sets_position_actual_to_the_home_offset(pp):
    pp.set_point(321)
    pp.run_until(at_target(321))
    pp.write(MODES, 6)
    pp.write(HOMING_METHOD, 37)
    pp.write(HOME_OFFSET, -1234)
    sw = pp.cw(ENABLE_OPERATION | NEW_SET_POINT)
    pp.sync()
    assert pp.position == -1234
    assert pp.sw & SET_POINT_ACK and pp.sw & TARGET_REACHED  # homing attained
    pp.cw(ENABLE_OPERATION)
    assert sw & SET_POINT_ACK
    pp.write(MODES, 1)
    pp.set_point(-1000)
    pp.run_until(at_target(-1000))
    assert pp.world.profile.position == -1000


def test_cyclic_synchronous_position_follows_targets_sent_every_cycle(drive):
    drive.write(MODES, 8)
    drive.enable()
    rpdo2 = 0x300 + NODE  # default RPDO2: target position axes 0 and 1, synchronous
    tpdo2 = 0x280 + NODE  # default TPDO2: position actual axes 0 and 1
    targets = [
        round(2000 * (1 - (1 - k / 100) ** 2)) if k < 100 else 2000 - 7 * (k - 100)
        for k in range(1, 200)
    ]
    seen = []
    for target in targets:
        drive.cell.send(rpdo2, struct.pack("<ii", target, 0))
        mark = drive.cell.mark()
        drive.sync()
        (frame,) = drive.cell.sent(tpdo2, since=mark)
        seen.append(struct.unpack_from("<i", frame.data)[0])
    assert seen == targets
    assert drive.velocity == -7 * 10_000  # -7 steps per 1 ms cycle, in 0.1 step/s


# =========================================================================================
# Ramps: on-the-fly speed change, S- and T-curve bounds, non-symmetric ramps
# =========================================================================================
def velocities_sps(samples: list[Sample]) -> list[float]:
    return [s.velocity * VELOCITY_UNIT for s in samples]


def test_on_the_fly_speed_change_alters_the_cruise_speed_mid_move(pp):
    pp.profile(velocity=10_000, accel=20_000, decel=20_000)  # 1000 step/s
    target = 3000
    pp.set_point(target)
    first = pp.trace(300)
    assert first[-1].velocity == 10_000
    pp.write(PROFILE_VELOCITY, 30_000)  # 3000 step/s, same target, change immediately
    assert pp.set_point(target, immediate=True) & SET_POINT_ACK
    faster = pp.run_until(lambda s: s.velocity == 30_000, limit=200)
    assert 99 <= len(faster) <= 101  # 1000 -> 3000 step/s at 20000 step/s²
    cruise = pp.trace(200)
    assert all(s.velocity == 30_000 for s in cruise)
    pp.write(PROFILE_VELOCITY, 20_000)  # and slower again
    pp.set_point(target, immediate=True)
    slower = pp.run_until(lambda s: s.velocity == 20_000, limit=200)
    assert 49 <= len(slower) <= 51  # 3000 -> 2000 step/s at 20000 step/s²
    rest = pp.run_until(at_target(target))
    assert max(s.velocity for s in rest) == 20_000


def ramp_limits_check(samples: list[Sample]) -> tuple[float, float, float]:
    """Largest |acceleration| while speeding up, while slowing down, and largest |jerk|,
    from per-cycle differences of velocity actual (step/s², step/s³)."""
    v = velocities_sps(samples)
    accel = [(b - a) / CYCLE_S for a, b in zip(v, v[1:])]
    speeding = [abs(a) for a, v0, v1 in zip(accel, v, v[1:]) if abs(v1) > abs(v0)]
    slowing = [abs(a) for a, v0, v1 in zip(accel, v, v[1:]) if abs(v1) < abs(v0)]
    jerk = [abs(b - a) / CYCLE_S for a, b in zip(accel, accel[1:])]
    return max(speeding), max(slowing), max(jerk)


# velocity actual is rounded to 0.1 step/s: a first difference over 1 ms may be off by
# 2 * 0.05 step/s / 1 ms = 100 step/s², a second difference by 4 * 0.05 / 1 ms² = 2e5 step/s³
ACCEL_ROUNDING = 100.0
JERK_ROUNDING = 2e5


def test_s_curve_is_jerk_bounded(pp):
    jerk = 4_000_000
    pp.profile(velocity=40_000, accel=40_000, decel=40_000, s_curve=True, jerk=jerk)
    pp.set_point(3000)
    samples = [Sample(0, 0, 0)] + pp.run_until(at_target(3000))
    accel_max, decel_max, jerk_max = ramp_limits_check(samples)
    assert jerk_max <= jerk + JERK_ROUNDING  # 2 x jerk would be far outside
    assert jerk_max >= 0.9 * jerk  # and the bound is what the ramp really uses
    assert accel_max <= 40_000 + ACCEL_ROUNDING and decel_max <= 40_000 + ACCEL_ROUNDING
    # jerk-limited: the acceleration needs a / jerk = 10 ms to build up
    v = velocities_sps(samples)
    assert (v[5] - v[4]) / CYCLE_S < 0.6 * 40_000


def test_t_curve_is_acceleration_bounded(pp):
    pp.profile(velocity=40_000, accel=20_000, decel=30_000, s_curve=False)
    pp.set_point(3000)
    samples = [Sample(0, 0, 0)] + pp.run_until(at_target(3000))
    accel_max, decel_max, _ = ramp_limits_check(samples)
    assert 0.98 * 20_000 <= accel_max <= 20_000 + ACCEL_ROUNDING
    assert 0.98 * 30_000 <= decel_max <= 30_000 + ACCEL_ROUNDING
    v = velocities_sps(samples)
    assert (v[2] - v[1]) / CYCLE_S >= 0.98 * 20_000  # full acceleration from the first cycle


def test_acceleration_and_deceleration_ramps_are_not_symmetric(pp):
    pp.profile(velocity=20_000, accel=10_000, decel=40_000)  # 200 ms up, 50 ms down
    pp.set_point(4000)
    samples = pp.run_until(at_target(4000))
    v = [s.velocity for s in samples]
    cruise_start = v.index(20_000)
    cruise_end = len(v) - 1 - v[::-1].index(20_000)
    ramp_up = cruise_start + 1
    ramp_down = len(v) - 1 - cruise_end
    assert 199 <= ramp_up <= 201
    assert 49 <= ramp_down <= 51


# =========================================================================================
# Parameter ranges
# =========================================================================================
@pytest.mark.parametrize(
    "steps, code",
    [(199, 0x0609_0032), (0, 0x0609_0032), (10_001, 0x0609_0031), (65_535, 0x0609_0031)],
)
def test_steps_per_revolution_outside_200_to_10000_is_refused(drive, steps, code):
    assert drive.abort_of(STEPS_PER_REV, steps, sub=1) == code
    assert drive.read(STEPS_PER_REV, sub=1) == 200


@pytest.mark.parametrize("steps", [200, 400, 1000, 10_000])
def test_steps_per_revolution_in_range_is_taken(drive, steps):
    drive.write(STEPS_PER_REV, steps, sub=1)
    assert drive.read(STEPS_PER_REV, sub=1) == steps
    assert drive.world.motor.steps_per_rev == steps


def test_steps_per_revolution_the_motor_cannot_take_is_answered_and_changes_nothing(drive):
    """210 is inside 200..10000 but no whole number of steps per rotor tooth (50 teeth):
    the card must answer (not leave the SDO client to time out) and keep its setting."""
    assert drive.abort_of(STEPS_PER_REV, 210, sub=1) == 0x0609_0030
    assert drive.read(STEPS_PER_REV, sub=1) == 200
    assert drive.world.motor.steps_per_rev == 200
    assert drive.cell.side.dispatcher.handler_errors == []


def test_profile_velocity_above_2_4_mpps_is_refused(drive):
    assert drive.abort_of(PROFILE_VELOCITY, 24_000_001) == 0x0609_0031
    assert drive.read(PROFILE_VELOCITY) == 10_000
    drive.write(PROFILE_VELOCITY, 24_000_000)
    assert drive.read(PROFILE_VELOCITY) == 24_000_000
    assert drive.abort_of(PROFILE_VELOCITY, 4) == 0x0609_0032  # below 0.5 pps


# =========================================================================================
# Open loop
# =========================================================================================
def test_overload_loses_steps_while_position_actual_stays_the_pulse_count(pp):
    pp.profile(velocity=20_000, accel=20_000, decel=20_000)
    pp.card.inject("load_torque", axis=0, torque_nm=5.0)  # above the 2 N·m pull-out torque
    pp.set_point(2000)
    pp.run_until(at_target(2000))
    motor = pp.world.motor
    assert motor.lost_steps != 0
    assert pp.position == 2000 == round(motor.commanded_steps)  # the issued pulses
    assert abs(motor.real_steps - 2000) >= abs(motor.lost_steps) - 1  # the shaft is elsewhere
    assert pp.state == "operation enabled"  # open loop: the card does not notice


def test_without_overload_no_steps_are_lost(pp):
    pp.card.inject("load_torque", axis=0, torque_nm=0.5)
    pp.set_point(2000)
    pp.run_until(at_target(2000))
    assert pp.world.motor.lost_steps == 0


def test_pulse_rate_has_16_bit_resolution_with_power_of_two_range():
    from devices.stepper.axis import pulse_rate_register

    assert pulse_rate_register(0.5) == 0.5
    assert pulse_rate_register(1234.25) == 1234.0  # 0.5 pps quantum below 32767.5 pps
    assert pulse_rate_register(32767.5) == 32767.5
    assert pulse_rate_register(40001.4) == 40001.0  # 1 pps quantum
    assert pulse_rate_register(2_400_000) == 2_400_000  # 64 pps quantum: 37500 x 64
    assert pulse_rate_register(2_399_990) == 2_400_000
    for rate in (0.7, 999.9, 65_000.3, 1_234_567.0):
        quantum = pulse_rate_register(rate)
        assert abs(quantum - rate) <= max(0.5, rate / 65535)
