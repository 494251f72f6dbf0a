"""The virtual BLDC linear-motor drive on raw frames: CiA 402 states and modes, the A/D
and encoder scaling, the plant behind them, protection and SDO answers."""

import math
import struct

import numpy as np
import pytest

from devices.bldc.drive import BldcDrive
from devices.bldc.electronics import LSB_V, converter_code
from hil.protocols import bldc_drive_od as od
from hil.protocols import cia301 as c
from hil.protocols import cia402 as p
from hil.protocols.cia301 import SdoAbort
from tests.helpers import abort_code, expedited_download, make_cell, upload_request

NODE = 3
PERIOD_US = 400


@pytest.fixture
def cell():
    made = make_cell((NODE,), factory=BldcDrive, period_us=PERIOD_US, host_nodes=False)
    yield made
    made.close()


def write(cell, index, value, sub=0, fmt="<h"):
    response = cell.sdo_raw(expedited_download(index, sub, struct.pack(fmt, value)))
    return abort_code(response)


def read(cell, index, sub=0, fmt="<h"):
    response = cell.sdo_raw(upload_request(index, sub))
    assert response[0] & 0xE0 == 0x40, response.hex()
    size = struct.calcsize(fmt)
    return (
        struct.unpack_from(fmt, response, 4 if response[0] & 0x02 else 4)[0] if size <= 4 else None
    )


def statusword(cell):
    return read(cell, p.STATUSWORD, fmt="<H")


def state(cell):
    return p.State.from_statusword(statusword(cell))


def enable(cell, mode=od.VOLTAGE_MODE):
    assert write(cell, p.MODES_OF_OPERATION, mode, fmt="<b") is None
    for cw in (0x06, 0x07, 0x0F):
        assert write(cell, p.CONTROLWORD, cw, fmt="<H") is None
    assert state(cell) is p.State.OPERATION_ENABLED


def operational(cell):
    cell.nmt(c.NmtCommand.START, NODE)


def tpdo1(cell, since):
    """(statusword, current per mille, position counts) of each TPDO 1 since a mark."""
    return [struct.unpack("<Hhi", f.data) for f in cell.sent(0x180 + NODE, since)]


def hold_lever(cell):
    """Block the mover (a very stiff hand) so back-EMF stays out of current tests."""
    drive = cell.card
    drive.load = lambda t, x, v: -1e6 * x - 2e3 * v


# --- state machine and modes ---------------------------------------------------------


def test_power_on_state_is_switch_on_disabled_with_no_mode(cell):
    assert state(cell) is p.State.SWITCH_ON_DISABLED
    assert read(cell, p.MODES_DISPLAY, fmt="<b") == 0
    assert read(cell, p.SUPPORTED_DRIVE_MODES, fmt="<I") == (1 << 7) | (1 << 8) | (1 << 9) | (
        1 << 16
    )


def test_enable_sequence_and_mode_display(cell):
    enable(cell, od.VOLTAGE_MODE)
    assert read(cell, p.MODES_DISPLAY, fmt="<b") == -1
    assert write(cell, p.CONTROLWORD, 0x07, fmt="<H") is None  # disable operation (5)
    assert state(cell) is p.State.SWITCHED_ON
    assert write(cell, p.CONTROLWORD, 0x00, fmt="<H") is None  # disable voltage (10)
    assert state(cell) is p.State.SWITCH_ON_DISABLED


@pytest.mark.parametrize("mode", [1, 3, 6, 7, -2, 11])
def test_unsupported_modes_are_refused_and_change_nothing(cell, mode):
    assert write(cell, p.MODES_OF_OPERATION, mode, fmt="<b") == SdoAbort.INVALID_VALUE
    assert read(cell, p.MODES_OF_OPERATION, fmt="<b") == 0


def test_target_voltage_outside_the_d_a_range_is_refused(cell):
    assert write(cell, od.TARGET_VOLTAGE, 10_001) == SdoAbort.VALUE_TOO_HIGH
    assert write(cell, od.TARGET_VOLTAGE, -10_001) == SdoAbort.VALUE_TOO_LOW
    assert read(cell, od.TARGET_VOLTAGE) == 0


def test_rated_current_changes_only_with_the_power_stage_off(cell):
    assert write(cell, p.MOTOR_RATED_CURRENT, 2500, fmt="<I") is None
    assert read(cell, p.MOTOR_RATED_TORQUE, fmt="<I") == round(19.0 * 2500)
    enable(cell)
    assert write(cell, p.MOTOR_RATED_CURRENT, 3000, fmt="<I") == (
        SdoAbort.CANNOT_STORE_DEVICE_STATE
    )
    assert read(cell, p.MOTOR_RATED_CURRENT, fmt="<I") == 2500


def test_negative_or_nan_loop_gains_are_refused(cell):
    assert write(cell, od.CURRENT_LOOP, -1.0, sub=1, fmt="<f") == SdoAbort.VALUE_TOO_LOW
    assert write(cell, od.CURRENT_LOOP, math.nan, sub=1, fmt="<f") == SdoAbort.INVALID_VALUE
    assert read(cell, od.CURRENT_LOOP, sub=1, fmt="<f") == pytest.approx(40.0)


def test_drive_gain_is_read_only_and_reports_the_cell_parameter():
    made = make_cell(
        (NODE,),
        factory=lambda n, clk: BldcDrive(n, clk, drive_gain=1.5),
        period_us=PERIOD_US,
        host_nodes=False,
    )
    try:
        assert read(made, od.POWER_STAGE, sub=1, fmt="<f") == pytest.approx(1.5)
        assert write(made, od.POWER_STAGE, 2.0, sub=1, fmt="<f") == SdoAbort.WRITE_OF_READ_ONLY
    finally:
        made.close()


# --- the A/D, the D/A and the plant behind them ----------------------------------------------


def test_voltage_mode_current_step_matches_the_discretised_plant_with_one_sample_delay(cell):
    """0x6078 at SYNC k is the A/D conversion of SYNC k-1: 12-bit, per mille of 2 A."""
    hold_lever(cell)
    operational(cell)
    enable(cell)
    mark = cell.mark()
    cell.send(0x200 + NODE, struct.pack("<h", 2000))  # 2 V at the D/A, event RPDO: acts now
    cell.sync(12)
    received = [per_mille for _sw, per_mille, _pos in tpdo1(cell, mark)]
    # expected: i(t) = g*u/R (1 - exp(-t R/L)) sampled at SYNCs, published one SYNC late
    g, u, r, l_h = od.DEFAULT_DRIVE_GAIN, converter_code(2.0) * LSB_V, 8.0, 0.010
    tau_stage = 1 / (2 * math.pi * 2500)
    expected = []
    for k in range(1, 13):
        t = (k - 1) * PERIOD_US * 1e-6  # the conversion published at SYNC k was taken at k-1
        i = g * u / r * (1 - math.exp(-t * r / l_h))
        code = converter_code(i)
        expected.append(round(code * LSB_V / 2.0 * 1000))
    assert received[0] == 0 and received[1] > 0  # the A/D delay: nothing yet at SYNC 1
    # the power stage's 64 us lag delays the rise a little: within 2 A/D codes
    tolerance = 2 * LSB_V / 2.0 * 1000 + g * u / r * tau_stage / l_h * r * 1000 / 2.0
    assert np.max(np.abs(np.array(received) - expected)) <= tolerance
    cell.sync(40)
    steady = g * u / r / 2.0 * 1000
    assert tpdo1(cell, mark)[-1][1] == pytest.approx(steady, abs=3)


def test_a_d_quantises_to_12_bits_over_plus_minus_10_v(cell):
    hold_lever(cell)
    operational(cell)
    enable(cell)
    cell.send(0x200 + NODE, struct.pack("<h", 1000))
    cell.sync(60)
    code = read(cell, od.CURRENT_SENSE, sub=2)
    current_a = cell.card.motor.current_a
    assert code == converter_code(current_a)  # settled: last two samples equal
    assert read(cell, p.CURRENT_ACTUAL) == round(code * LSB_V / 2.0 * 1000)
    assert LSB_V == pytest.approx(20 / 4096)


def test_d_a_voltage_is_quantised_and_reported(cell):
    operational(cell)
    enable(cell)
    cell.send(0x200 + NODE, struct.pack("<h", 1234))
    cell.sync(5)
    pwm_step_mv = 48.0 / 1000 / od.DEFAULT_DRIVE_GAIN * 1000  # duty in 1/1000 of 48 V
    assert read(cell, od.VOLTAGE_ACTUAL) == pytest.approx(
        converter_code(1.234) * LSB_V * 1000, abs=pwm_step_mv / 2 + 1
    )


def test_synchronous_target_voltage_waits_for_the_next_sync(cell):
    hold_lever(cell)
    assert write(cell, 0x1400, 1, sub=2, fmt="<B") is None  # RPDO 1 transmission type 1
    operational(cell)
    enable(cell)
    cell.send(0x200 + NODE, struct.pack("<h", 3000))
    assert cell.card.dac_code == 0  # not before the SYNC
    cell.sync(1)
    assert cell.card.dac_code == converter_code(3.0)


def test_encoder_counts_position_in_half_micrometres(cell):
    drive = cell.card
    drive.motor.reset(0.0123456)
    operational(cell)
    mark = cell.mark()
    cell.sync(1)
    ((_sw, _i, position),) = tpdo1(cell, mark)
    assert position == math.floor(0.0123456 * 2e6)


def test_velocity_actual_is_counts_per_sync_period(cell):
    """At 400 us a count difference of n reads n x 2500 counts/s: low speeds are quantised."""
    drive = cell.card
    drive.load = lambda t, x, v: 0.0
    drive.motor.velocity_m_s = 0.0008  # 0.8 mm/s: 0.64 counts per 400 us period
    operational(cell)
    velocities = []
    for _ in range(40):
        cell.sync(1)
        velocities.append(read(cell, p.VELOCITY_ACTUAL, fmt="<i"))
    assert set(velocities) <= {0, 2500}  # never anything between
    assert 0 in velocities and 2500 in velocities


def test_cst_follows_the_target_torque_with_its_own_current_loop(cell):
    hold_lever(cell)
    operational(cell)
    enable(cell, int(p.Mode.CYCLIC_SYNC_TORQUE))
    cell.send(0x300 + NODE, struct.pack("<h", 500))  # 500 per mille of 2 A = 1 A, at SYNC
    cell.sync(20)
    assert read(cell, p.CURRENT_ACTUAL) == pytest.approx(500, abs=4)
    assert read(cell, p.TORQUE_ACTUAL) == pytest.approx(500, abs=4)
    assert statusword(cell) & p.Statusword.SET_POINT_ACKNOWLEDGE  # bit 12: follows the target


def test_cst_clamps_to_max_current_and_flags_internal_limit(cell):
    hold_lever(cell)
    assert write(cell, p.MAX_CURRENT, 400, fmt="<H") is None
    operational(cell)
    enable(cell, int(p.Mode.CYCLIC_SYNC_TORQUE))
    cell.send(0x300 + NODE, struct.pack("<h", 900))
    cell.sync(20)
    assert read(cell, p.CURRENT_ACTUAL) == pytest.approx(400, abs=4)
    assert statusword(cell) & p.Statusword.INTERNAL_LIMIT_ACTIVE


def test_csv_reaches_the_target_velocity(cell):
    cell.card.load = lambda t, x, v: 0.0
    operational(cell)
    enable(cell, int(p.Mode.CYCLIC_SYNC_VELOCITY))
    cell.send(0x400 + NODE, struct.pack("<i", 100_000))  # 50 mm/s
    cell.sync(1000)  # 0.4 s
    assert cell.card.motor.velocity_m_s == pytest.approx(0.05, rel=0.02)


def test_csp_tracks_a_ramp_without_following_error(cell):
    cell.card.load = lambda t, x, v: 0.0
    operational(cell)
    enable(cell, int(p.Mode.CYCLIC_SYNC_POSITION))
    for k in range(1, 1500):
        cell.send(0x500 + NODE, struct.pack("<i", 40 * k))  # 40 counts per 400 us = 50 mm/s
        cell.sync(1)
    assert abs(read(cell, p.FOLLOWING_ERROR_ACTUAL, fmt="<i")) < 400  # < 0.2 mm
    assert state(cell) is p.State.OPERATION_ENABLED


# --- protection ------------------------------------------------------------------------------


def test_over_current_trips_with_emcy_2310_and_fault(cell):
    hold_lever(cell)
    assert write(cell, od.CURRENT_SENSE, 500, sub=5, fmt="<H") is None  # trip at 1 A
    operational(cell)
    enable(cell)
    mark = cell.mark()
    cell.send(0x200 + NODE, struct.pack("<h", 5000))  # 5 V x 3.075 / 8 ohm = 1.9 A
    cell.sync(10)
    emcy = cell.sent(0x80 + NODE, mark)
    assert emcy and struct.unpack_from("<H", emcy[0].data)[0] == 0x2310
    assert emcy[0].data[2] & 0x03 == 0x03  # error register: generic + current
    assert state(cell) is p.State.FAULT
    assert read(cell, p.ERROR_CODE, fmt="<H") == 0x2310
    assert cell.card.motor.current_a == 0.0  # power stage off at once


def test_fault_reset_clears_the_error_with_emcy_0000(cell):
    cell.card.inject("over_current")
    operational(cell)
    mark = cell.mark()
    assert write(cell, p.CONTROLWORD, 0x80, fmt="<H") is None
    assert state(cell) is p.State.SWITCH_ON_DISABLED
    emcy = cell.sent(0x80 + NODE, mark)
    assert emcy and emcy[-1].data[:3] == b"\x00\x00\x00"
    assert read(cell, p.ERROR_CODE, fmt="<H") == 0


def test_csp_following_error_faults_with_emcy_8611_after_the_time_out(cell):
    hold_lever(cell)  # the lever cannot follow
    assert write(cell, p.FOLLOWING_ERROR_WINDOW, 1000, fmt="<I") is None
    assert write(cell, p.FOLLOWING_ERROR_TIMEOUT, 4, fmt="<H") is None
    assert write(cell, p.FAULT_REACTION_OPTION, 0, fmt="<h") is None
    operational(cell)
    enable(cell, int(p.Mode.CYCLIC_SYNC_POSITION))
    mark = cell.mark()
    cell.send(0x500 + NODE, struct.pack("<i", 20_000))  # 10 mm away
    cell.sync(8)
    assert statusword(cell) & p.Statusword.FOLLOWING_ERROR or state(cell) is p.State.FAULT
    cell.sync(12)
    emcy = cell.sent(0x80 + NODE, mark)
    assert any(struct.unpack_from("<H", f.data)[0] == 0x8611 for f in emcy)
    assert state(cell) is p.State.FAULT


def test_quick_stop_ramps_the_mover_to_standstill_then_switch_on_disabled(cell):
    drive = cell.card
    drive.load = lambda t, x, v: 0.0
    operational(cell)
    enable(cell, int(p.Mode.CYCLIC_SYNC_VELOCITY))
    cell.send(0x400 + NODE, struct.pack("<i", 200_000))  # 100 mm/s
    cell.sync(500)
    assert drive.motor.velocity_m_s == pytest.approx(0.1, rel=0.05)
    assert write(cell, p.CONTROLWORD, 0x02, fmt="<H") is None  # quick stop, option 2
    assert state(cell) is p.State.QUICK_STOP_ACTIVE
    cell.sync(250)  # 0.1 s; 5 m/s^2 stops 100 mm/s in 20 ms
    assert state(cell) is p.State.SWITCH_ON_DISABLED
    assert abs(drive.motor.velocity_m_s) < 0.002


def test_power_stage_off_lets_the_mover_coast_without_back_emf_braking(cell):
    drive = cell.card
    drive.load = lambda t, x, v: 0.0
    drive.motor.velocity_m_s = 0.01
    cell.sync(250)  # 0.1 s, guides only: v = v0 exp(-c t / m)
    assert drive.motor.velocity_m_s == pytest.approx(0.01 * math.exp(-20 * 0.1 / 5.8), rel=1e-3)
    assert drive.motor.current_a == 0.0


# --- the cycle period on the wire (0x1006) --------------------------------------------------


@pytest.fixture
def slow_cell():
    """A 4000 us cycle, ten times the drive's EDS default (cell_safety runs so)."""
    made = make_cell((NODE,), factory=BldcDrive, period_us=4000, host_nodes=False)
    yield made
    made.close()


def csp_ramp(cell, counts_per_cycle, cycles):
    cell.card.load = lambda t, x, v: 0.0
    operational(cell)
    enable(cell, int(p.Mode.CYCLIC_SYNC_POSITION))
    for k in range(1, cycles + 1):
        cell.send(0x500 + NODE, struct.pack("<i", counts_per_cycle * k))
        cell.sync(1)


def test_cycle_period_defaults_to_the_eds_value_until_the_master_writes_it(slow_cell):
    assert read(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, fmt="<I") == 400
    assert write(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, 4000, fmt="<I") is None
    assert read(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, fmt="<I") == 4000


@pytest.mark.parametrize("period_us, feedforward_m_s", [(4000, 0.05), (400, 0.5)])
def test_csp_feedforward_is_the_target_change_over_the_written_cycle_period(
    slow_cell, period_us, feedforward_m_s
):
    """400 counts per 4000 us cycle is 50 mm/s; a drive left at 400 us feeds 10x forward."""
    assert write(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, period_us, fmt="<I") is None
    csp_ramp(slow_cell, 400, 100)
    assert slow_cell.card._csp_feedforward_m_s == pytest.approx(feedforward_m_s)


def test_csp_follows_a_ramp_at_the_written_cycle_period(slow_cell):
    assert write(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, 4000, fmt="<I") is None
    csp_ramp(slow_cell, 400, 100)  # 50 mm/s for 0.4 s
    assert slow_cell.card.motor.velocity_m_s == pytest.approx(0.05, rel=0.05)
    assert abs(read(slow_cell, p.FOLLOWING_ERROR_ACTUAL, fmt="<i")) < 400  # < 0.2 mm
    assert state(slow_cell) is p.State.OPERATION_ENABLED


def test_cycle_period_zero_means_not_configured_no_feedforward(slow_cell):
    assert write(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, 0, fmt="<I") is None
    csp_ramp(slow_cell, 400, 100)
    assert slow_cell.card._csp_feedforward_m_s == 0.0
    assert slow_cell.card.motor.velocity_m_s == pytest.approx(0.05, rel=0.2)  # P loop alone


def test_cycle_period_off_the_pwm_grid_is_refused_with_0609_0030(slow_cell):
    assert write(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, 4025, fmt="<I") == (
        SdoAbort.INVALID_VALUE
    )
    assert read(slow_cell, c.COMMUNICATION_CYCLE_PERIOD, fmt="<I") == 400  # unchanged
