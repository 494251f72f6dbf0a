"""The robot TCP axis pair (kind robot_axes, node 7) on raw frames: CiA 402 multi-axis
objects at the 0x800 offset, one mode per axis, csv feed through G_v, csp perpendicular,
the default PDOs, clamping and quick stop."""

import struct

import pytest

from devices.plants.robot_feed_axis import RobotFeedAxis
from devices.robot_axes.device import RobotAxes
from hil.protocols import cia301 as c
from hil.protocols import cia402 as p
from hil.protocols import robot_axes_od as od
from hil.protocols.cia301 import SdoAbort
from tests.helpers import abort_code, expedited_download, make_cell, upload_request

NODE = 7
PERIOD_US = 4000
FMT = {16: "<H", 8: "<b", 32: "<i"}


def quiet(node_id, clock):
    return RobotAxes(node_id, clock, velocity_noise_um_s=0.0)


@pytest.fixture
def cell():
    made = make_cell((NODE,), factory=quiet, period_us=PERIOD_US, host_nodes=False)
    yield made
    made.close()


def write(cell, index, value, fmt="<i", sub=0):
    return abort_code(cell.sdo_raw(expedited_download(index, sub, struct.pack(fmt, value))))


def read(cell, index, fmt="<i", sub=0):
    response = cell.sdo_raw(upload_request(index, sub))
    assert response[0] & 0xE0 == 0x40, response.hex()
    return struct.unpack_from(fmt, response, 4)[0]


def ax(index, axis):
    return p.axis_index(index, axis)


def state(cell, axis):
    return p.State.from_statusword(read(cell, ax(p.STATUSWORD, axis), "<H"))


def enable(cell, axis):
    assert write(cell, ax(p.MODES_OF_OPERATION, axis), int(od.AXIS_MODES[axis]), "<b") is None
    for cw in (0x06, 0x07, 0x0F):
        assert write(cell, ax(p.CONTROLWORD, axis), cw, "<H") is None
    assert state(cell, axis) is p.State.OPERATION_ENABLED


def test_identity_and_axis_objects_at_the_0x800_offset(cell):
    assert read(cell, 0x1000, "<I") == p.DEVICE_TYPE_MULTIPLE
    assert read(cell, 0x1006, "<I") == od.CYCLE_US
    for axis, mode in enumerate(od.AXIS_MODES):
        assert state(cell, axis) is p.State.SWITCH_ON_DISABLED
        assert read(cell, ax(p.SUPPORTED_DRIVE_MODES, axis), "<I") == p.supported_modes_mask(
            (mode,)
        )
        assert read(cell, ax(p.SINGLE_DEVICE_TYPE, axis), "<I") == p.DEVICE_TYPE_SERVO
    assert RobotAxes.DEFAULT_NODE_IDS == (7,)


def test_each_axis_takes_only_its_mode(cell):
    csv, csp = int(p.Mode.CYCLIC_SYNC_VELOCITY), int(p.Mode.CYCLIC_SYNC_POSITION)
    assert write(cell, ax(p.MODES_OF_OPERATION, 0), csp, "<b") == SdoAbort.INVALID_VALUE
    assert write(cell, ax(p.MODES_OF_OPERATION, 1), csv, "<b") == SdoAbort.INVALID_VALUE
    assert read(cell, ax(p.MODES_DISPLAY, 0), "<b") == 0
    assert write(cell, ax(p.MODES_OF_OPERATION, 0), csv, "<b") is None
    assert read(cell, ax(p.MODES_DISPLAY, 0), "<b") == csv


def test_target_velocity_outside_the_range_is_refused(cell):
    big = od.VELOCITY_MAX_UM_S + 1
    assert write(cell, ax(p.TARGET_VELOCITY, 0), big) == SdoAbort.VALUE_TOO_HIGH


def test_csv_feed_follows_g_v_over_sync_pdos(cell):
    """RPDO 1 (target velocity feed, target position perpendicular), latched at SYNC;
    TPDO 2 (velocity and position actual of the feed) equals G_v stepped exactly."""
    enable(cell, 0)
    cell.nmt(c.NmtCommand.START, NODE)
    reference = RobotFeedAxis(step_s=125e-6)
    cell.send(0x200 + NODE, struct.pack("<ii", 10_000, 0))  # 10 mm/s
    mark = cell.mark()
    cell.sync(50)
    frames = [struct.unpack("<ii", f.data) for f in cell.sent(0x280 + NODE, mark)]
    assert len(frames) == 50
    expected = []  # latched at SYNC 1: acts from then on
    for _ in range(50):
        expected.append((round(reference.velocity_mm_s * 1e3), round(reference.position_mm * 1e3)))
        for _ in range(PERIOD_US // 125):
            reference.step(10.0)
    assert frames == expected
    assert abs(frames[-1][0] - 10_000) < 300  # 0.2 s: close to the reference (8 Hz loop)
    statuswords = [struct.unpack("<HH", f.data) for f in cell.sent(0x180 + NODE, mark)]
    assert statuswords[-1][0] & p.Statusword.SET_POINT_ACKNOWLEDGE  # follows the target


def test_target_velocity_is_clamped_to_max_profile_velocity(cell):
    enable(cell, 0)
    cell.nmt(c.NmtCommand.START, NODE)
    assert write(cell, ax(p.MAX_PROFILE_VELOCITY, 0), 5_000, "<I") is None
    cell.send(0x200 + NODE, struct.pack("<ii", 20_000, 0))
    cell.sync(150)
    assert read(cell, ax(p.STATUSWORD, 0), "<H") & p.Statusword.INTERNAL_LIMIT_ACTIVE
    assert abs(read(cell, ax(p.VELOCITY_ACTUAL, 0)) - 5_000) <= 2


def test_not_enabled_means_no_motion(cell):
    cell.nmt(c.NmtCommand.START, NODE)
    cell.send(0x200 + NODE, struct.pack("<ii", 10_000, 500))
    cell.sync(20)
    assert read(cell, ax(p.VELOCITY_ACTUAL, 0)) == 0
    assert read(cell, ax(p.POSITION_ACTUAL, 1)) == 0


def test_csp_perpendicular_reaches_target_within_the_cycle_bounded_by_0x607f(cell):
    enable(cell, 1)
    cell.nmt(c.NmtCommand.START, NODE)
    cell.send(0x200 + NODE, struct.pack("<ii", 0, 120))  # 0.12 mm
    cell.sync(1)
    assert read(cell, ax(p.POSITION_ACTUAL, 1)) == 120
    # 0x607F 50 mm/s: 200 um per 4 ms cycle at most
    cell.send(0x200 + NODE, struct.pack("<ii", 0, 1_120))
    cell.sync(1)
    assert read(cell, ax(p.POSITION_ACTUAL, 1)) == 320
    assert read(cell, ax(p.STATUSWORD, 1), "<H") & p.Statusword.FOLLOWING_ERROR
    cell.sync(5)
    assert read(cell, ax(p.POSITION_ACTUAL, 1)) == 1_120
    assert not read(cell, ax(p.STATUSWORD, 1), "<H") & p.Statusword.FOLLOWING_ERROR


def test_quick_stop_ramps_the_feed_down_then_switch_on_disabled(cell):
    enable(cell, 0)
    cell.nmt(c.NmtCommand.START, NODE)
    cell.send(0x200 + NODE, struct.pack("<ii", 20_000, 0))
    cell.sync(100)
    assert write(cell, ax(p.CONTROLWORD, 0), int(p.Command.QUICK_STOP), "<H") is None
    assert state(cell, 0) is p.State.QUICK_STOP_ACTIVE
    cell.sync(10)  # 1 m/s^2: 20 mm/s gone in 20 ms, then G_v settles
    assert read(cell, ax(p.VELOCITY_ACTUAL, 0)) < 20_000
    cell.sync(400)
    assert state(cell, 0) is p.State.SWITCH_ON_DISABLED
    assert abs(read(cell, ax(p.VELOCITY_ACTUAL, 0))) <= 1


def test_injected_axis_fault_and_reset(cell):
    enable(cell, 1)
    cell.card.inject("axis_fault", axis=1)
    assert state(cell, 1) is p.State.FAULT
    assert read(cell, ax(p.ERROR_CODE, 1), "<H") == 0x5400
    assert state(cell, 0) is p.State.SWITCH_ON_DISABLED  # the other axis is untouched
    for cw in (0x00, 0x80, 0x00):
        assert write(cell, ax(p.CONTROLWORD, 1), cw, "<H") is None
    assert state(cell, 1) is p.State.SWITCH_ON_DISABLED
    assert read(cell, ax(p.ERROR_CODE, 1), "<H") == 0
