"""The rotary joint drive on raw frames: CiA 402 states, cst torque and its clamp (bit 11),
encoder scaling, the one-cycle latching, brake and SDO answers; and its host driver."""

import math
import struct

import pytest

from devices.joint_drive.drive import JointDrive
from drivers.joint_drive import JointDriveDriver
from hil.protocols import cia301 as c
from hil.protocols import cia402 as p
from hil.protocols import joint_drive_od as od
from hil.protocols.cia301 import SdoAbort
from tests.helpers import abort_code, expedited_download, make_cell, upload_request

NODE = 8
CPR = od.COUNTS_PER_REV
LIMIT_BIT = 1 << 11
FOLLOWS_BIT = 1 << 12


@pytest.fixture
def cell():
    made = make_cell((NODE,), factory=JointDrive, host_nodes=False)
    yield made
    made.close()


def write(cell, index, value, sub=0, fmt="<h"):
    return abort_code(cell.sdo_raw(expedited_download(index, sub, struct.pack(fmt, value))))


def read(cell, index, sub=0, fmt="<h"):
    response = cell.sdo_raw(upload_request(index, sub))
    assert response[0] & 0xE0 == 0x40, response.hex()
    return struct.unpack_from(fmt, response, 4)[0]


def state(cell):
    return p.State.from_statusword(read(cell, p.STATUSWORD, fmt="<H"))


def enable(cell):
    assert write(cell, p.MODES_OF_OPERATION, 10, fmt="<b") is None
    for cw in (0x06, 0x07, 0x0F):
        assert write(cell, p.CONTROLWORD, cw, fmt="<H") is None
    assert state(cell) is p.State.OPERATION_ENABLED
    cell.nmt(c.NmtCommand.START, NODE)


def torque(cell, per_mille):
    cell.send(0x200 + NODE, struct.pack("<h", per_mille))


def tpdos(cell, since):
    """[(statusword, torque actual, position, velocity)] per SYNC since a mark."""
    state_frames = cell.sent(0x180 + NODE, since)
    velocity_frames = cell.sent(0x280 + NODE, since)
    return [
        struct.unpack("<Hhi", a.data) + struct.unpack("<i", b.data)
        for a, b in zip(state_frames, velocity_frames)
    ]


def test_power_on_dictionary(cell):
    assert state(cell) is p.State.SWITCH_ON_DISABLED
    assert read(cell, p.SUPPORTED_DRIVE_MODES, fmt="<I") == 1 << 9  # cst only
    assert read(cell, p.MOTOR_RATED_TORQUE, fmt="<I") == 100_000  # mN*m
    assert read(cell, p.MAX_TORQUE, fmt="<H") == 3000
    assert read(cell, od.POSITION_ENCODER_RESOLUTION, 1, fmt="<I") == CPR
    assert read(cell, od.POSITION_ENCODER_RESOLUTION, 2, fmt="<I") == 1
    assert read(cell, p.MODES_DISPLAY, fmt="<b") == 0


def test_bad_writes_get_their_abort_codes_and_change_nothing(cell):
    assert write(cell, p.MODES_OF_OPERATION, 8, fmt="<b") == SdoAbort.INVALID_VALUE
    assert read(cell, p.MODES_DISPLAY, fmt="<b") == 0
    assert write(cell, p.QUICK_STOP_OPTION, 3) == SdoAbort.INVALID_VALUE
    assert write(cell, p.MOTOR_RATED_TORQUE, 1, fmt="<I") == SdoAbort.WRITE_OF_READ_ONLY
    assert write(cell, p.MAX_TORQUE, 0, fmt="<H") == SdoAbort.VALUE_TOO_LOW
    assert read(cell, p.MAX_TORQUE, fmt="<H") == 3000


def test_cst_torque_acts_from_the_next_sync_on_the_rotor_exactly(cell):
    """100 per mille of 100 N*m = 10 N*m on the 1 kg*m^2 test rotor: 10 rad/s^2 from the
    SYNC that latches the target (SYNC 1 at t = 1 ms)."""
    enable(cell)
    mark = cell.mark()
    torque(cell, 100)
    cell.sync(6)
    rows = tpdos(cell, mark)
    assert len(rows) == 6
    for n, (sw, tq, counts, velocity) in enumerate(rows, start=1):
        assert sw & FOLLOWS_BIT and not sw & LIMIT_BIT
        assert tq == 100
        angle = 0.5 * 10.0 * ((n - 1) * 1e-3) ** 2
        assert counts == math.floor(angle / (2 * math.pi) * CPR + 0.5)
        if n > 1:
            assert velocity == round((counts - rows[n - 2][2]) * 1e6 / 1000)
    assert rows[0][3] == 0  # first SYNC: no difference yet


def test_clamp_at_max_torque_sets_bit_11_and_applies_the_limit(cell):
    assert write(cell, p.MAX_TORQUE, 50, fmt="<H") is None
    enable(cell)
    mark = cell.mark()
    torque(cell, 120)
    cell.sync(2)
    torque(cell, -30)
    cell.sync(1)
    torque(cell, -51)
    cell.sync(1)
    rows = tpdos(cell, mark)
    assert [r[1] for r in rows] == [50, 50, -30, -50]
    assert [bool(r[0] & LIMIT_BIT) for r in rows] == [True, True, False, True]
    assert state(cell) is p.State.OPERATION_ENABLED


def test_max_torque_parameter_commissions_0x6072():
    made = make_cell((NODE,), factory=lambda n, clk: JointDrive(n, clk, max_torque_nm=80.0))
    try:
        assert abort_code(made.sdo_raw(upload_request(p.MAX_TORQUE, 0))) is None
        assert struct.unpack_from("<H", made.sdo_raw(upload_request(p.MAX_TORQUE, 0)), 4)[0] == 800
    finally:
        made.close()


def test_disable_removes_the_torque_and_the_brake_holds(cell):
    enable(cell)
    torque(cell, 200)
    cell.sync(5)
    assert write(cell, p.CONTROLWORD, 0x06, fmt="<H") is None  # shutdown
    assert state(cell) is p.State.READY_TO_SWITCH_ON
    mark = cell.mark()
    cell.sync(3)
    rows = tpdos(cell, mark)
    assert all(r[1] == 0 for r in rows)
    assert rows[0][2] == rows[1][2] == rows[2][2]  # held by the brake
    assert rows[1][3] == rows[2][3] == 0
    assert not any(r[0] & (LIMIT_BIT | FOLLOWS_BIT) for r in rows)


@pytest.mark.parametrize(
    "option, end",
    [
        (0, p.State.SWITCH_ON_DISABLED),
        (2, p.State.SWITCH_ON_DISABLED),
        (6, p.State.QUICK_STOP_ACTIVE),
    ],
)
def test_quick_stop_removes_the_torque_at_once(cell, option, end):
    assert write(cell, p.QUICK_STOP_OPTION, option) is None
    enable(cell)
    torque(cell, 200)
    cell.sync(2)
    assert write(cell, p.CONTROLWORD, 0x02, fmt="<H") is None
    assert state(cell) is end
    assert read(cell, p.TORQUE_ACTUAL) == 0
    mark = cell.mark()
    cell.sync(2)
    rows = tpdos(cell, mark)
    assert rows[0][2] == rows[1][2] and rows[1][3] == 0


def test_no_mode_applies_no_torque(cell):
    for cw in (0x06, 0x07, 0x0F):
        write(cell, p.CONTROLWORD, cw, fmt="<H")
    cell.nmt(c.NmtCommand.START, NODE)
    mark = cell.mark()
    torque(cell, 100)
    cell.sync(2)
    rows = tpdos(cell, mark)
    assert [r[1] for r in rows] == [0, 0] and rows[1][2] == 0


def test_driver_configures_and_reads_si_units():
    made = make_cell((9,), factory=JointDrive, host_nodes=False)
    try:
        driver = JointDriveDriver(made.net, 9)
        ids = driver.configure(cycle_us=1000, max_torque_nm=80.0)
        assert ids == [0x189, 0x289]
        assert driver.rated_torque_nm == 100.0 and driver.max_torque_nm == pytest.approx(80.0)
        assert driver.rad_per_count == 2 * math.pi / CPR
        driver.start()
        driver.enable()
        driver.command_torque(95.0)  # above the limit
        made.sync(3)
        driver.read()
        assert driver.limit_active and driver.torque_nm == pytest.approx(80.0)
        assert driver.angle_rad == pytest.approx(0.5 * 80.0 * 2e-3**2, rel=1e-3)
        # the count difference over 1 ms: one count per ms is 3.7e-4 rad/s
        assert driver.velocity_rad_s == pytest.approx(80.0 * 1.5e-3, abs=4e-4)
        driver.command_torque(-20.0)
        made.sync(1)
        driver.read()
        assert not driver.limit_active and driver.torque_nm == pytest.approx(-20.0)
    finally:
        made.close()


def test_statusword_from_the_kept_base_bits_equals_the_reference_form(cell, monkeypatch):
    """_refresh_status asks base_statusword only when the state or the stop changed; after
    every call, the reference form (asked every time) writes the same word, through
    enable, torque and its clamp, a mode change, the safety stops, quick stop, disable."""
    from hil.protocols.safe_motion import Stop

    drive = cell.card
    fast = JointDrive._refresh_status
    checked, differing = [], []

    def checking(self, cst=None):  # no assert here: the firmware catches what SYNC raises
        fast(self, cst)
        word = self.store.values[(p.STATUSWORD, 0)]
        JointDrive._refresh_status_reference(self, cst)
        if self.store.values[(p.STATUSWORD, 0)] != word:
            differing.append((word, self.store.values[(p.STATUSWORD, 0)]))
        checked.append(word)

    monkeypatch.setattr(JointDrive, "_refresh_status", checking)
    assert write(cell, p.MAX_TORQUE, 50, fmt="<H") is None
    enable(cell)
    for per_mille in (20, 120, -60, 10):
        torque(cell, per_mille)
        cell.sync(2)
    for stop in (Stop.OS, Stop.ES, Stop.NONE):
        drive.safety.stop = stop
        cell.sync(2)
    assert write(cell, p.MODES_OF_OPERATION, 0, fmt="<b") is None  # no mode
    cell.sync(1)
    assert write(cell, p.MODES_OF_OPERATION, 10, fmt="<b") is None
    for cw in (0x02, 0x06, 0x07, 0x0F, 0x06, 0x00):
        write(cell, p.CONTROLWORD, cw, fmt="<H")
        cell.sync(2)
    assert differing == []
    assert drive.fault_code == 0  # nothing raised in the firmware
    # the words seen: states, bit 11 (clamp), bit 12 (cst follows), bit 15 (safety stop)
    assert {0x1A37, 0x9237, 0x0233}.issubset(checked)
