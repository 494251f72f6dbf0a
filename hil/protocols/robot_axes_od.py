"""Object dictionary of the robot TCP axis pair (CiA 402 multi-axis node, issue 17).

An industrial robot's open external interface seen as one CANopen node (default
node ID 7): axis 0 is the tool-centre-point feed axis in cyclic synchronous
velocity (csv, mode 9: target velocity 0x60FF, velocity actual 0x606C), axis 1
the axis perpendicular to the feed in the machining plane in cyclic synchronous
position (csp, mode 8: target position 0x607A, position actual 0x6064). Axis n
has its CiA 402 objects at 0x6000 + 0x800 n, as the stepper card's.

Units, chosen where CiA 402 leaves them to the device:

- positions (0x6064, 0x6062, 0x607A) in micrometres (um);
- velocities (0x606C, 0x607F, 0x60FF) in um/s;
- the quick stop deceleration 0x6085 in um/s^2.

Position actual is what the robot's joint encoders report (the commanded pose
followed by the robot's own loops): the tool's deflection under the process
force is not in it (only an external measurement sees that).

A target velocity beyond max profile velocity 0x607F is clamped to it
(statusword bit 11, internal limit active); a csp target that moves more than
0x607F allows in one cycle is followed at that speed (bit 13, following error).
Quick stop and fault reactions ramp the feed reference down with 0x6085 and hold
the perpendicular position. Mode 9 only on axis 0, mode 8 only on axis 1
(else 0x06090030).
"""

from __future__ import annotations

from hil.protocols import cia301 as c
from hil.protocols import cia402 as p
from hil.protocols.cia301_od import PdoDefault, communication_objects
from hil.protocols.eds import DeviceInfo, Entry, Obj, var

N_AXES = 2
FEED, NORMAL = 0, 1
VENDOR_ID = 0x0000_0F1E  # project-internal vendor number (no CiA-assigned ID)
PRODUCT_CODE = 0x0000_4A07
REVISION = 0x0001_0000
DEFAULT_NODE_ID = 7
CYCLE_US = 4000  # the robot's open controller runs at 250 Hz

#: the one mode each axis runs
AXIS_MODES = (p.Mode.CYCLIC_SYNC_VELOCITY, p.Mode.CYCLIC_SYNC_POSITION)
VELOCITY_MAX_UM_S = 500_000  # 0.5 m/s TCP speed limit of the interface
DEFAULT_MAX_VELOCITY_UM_S = (100_000, 50_000)
DEFAULT_QUICK_STOP_UM_S2 = 1_000_000

DEVICE_INFO = DeviceInfo(
    vendor_name="HIL virtual devices",
    vendor_number=VENDOR_ID,
    product_name="Robot TCP axes",
    product_number=PRODUCT_CODE,
    revision_number=REVISION,
    order_code="HIL-RTCP2",
    n_rpdo=2,
    n_tpdo=3,
    description="Industrial robot TCP axis pair, CiA 402 multi-axis: feed axis csv, "
    "perpendicular axis csp",
)


def _axis_objects(n: int) -> list[Obj]:
    def v(index, name, dtype, access="rw", default=0, low=None, high=None, pdo=False, desc=""):
        entry = Entry(name, dtype, access, default, low, high, pdo, description=desc)
        return var(p.axis_index(index, n), entry)

    mode = int(AXIS_MODES[n])
    return [
        v(p.ERROR_CODE, "Error code", c.UNSIGNED16, "ro", pdo=True),
        v(p.CONTROLWORD, "Controlword", c.UNSIGNED16, pdo=True),
        v(p.STATUSWORD, "Statusword", c.UNSIGNED16, "ro", pdo=True),
        v(
            p.QUICK_STOP_OPTION,
            "Quick stop option code",
            c.INTEGER16,
            default=2,
            desc="0 disable drive; 1/2 ramp (0x6085) then switch on disabled; "
            "5/6 the same ramp staying in quick stop active",
        ),
        v(
            p.FAULT_REACTION_OPTION,
            "Fault reaction option code",
            c.INTEGER16,
            default=2,
            desc="0 disable drive (no ramp); 1/2 ramp with 0x6085",
        ),
        v(
            p.MODES_OF_OPERATION,
            "Modes of operation",
            c.INTEGER8,
            pdo=True,
            desc=f"{mode} only ({'csv' if n == FEED else 'csp'})",
        ),
        v(p.MODES_DISPLAY, "Modes of operation display", c.INTEGER8, "ro", pdo=True),
        v(p.POSITION_DEMAND, "Position demand value", c.INTEGER32, "ro", pdo=True, desc="um"),
        v(
            p.POSITION_ACTUAL,
            "Position actual value",
            c.INTEGER32,
            "ro",
            pdo=True,
            desc="um (joint encoders: without the tool's deflection)",
        ),
        v(p.VELOCITY_ACTUAL, "Velocity actual value", c.INTEGER32, "ro", pdo=True, desc="um/s"),
        v(p.TARGET_POSITION, "Target position", c.INTEGER32, pdo=True, desc="um (csp)"),
        v(
            p.MAX_PROFILE_VELOCITY,
            "Max profile velocity",
            c.UNSIGNED32,
            default=DEFAULT_MAX_VELOCITY_UM_S[n],
            low=1,
            high=VELOCITY_MAX_UM_S,
            desc="um/s; bounds the target velocity (csv) and the csp speed",
        ),
        v(
            p.QUICK_STOP_DECELERATION,
            "Quick stop deceleration",
            c.UNSIGNED32,
            default=DEFAULT_QUICK_STOP_UM_S2,
            low=1,
            high=100_000_000,
            desc="um/s^2",
        ),
        v(
            p.TARGET_VELOCITY,
            "Target velocity",
            c.INTEGER32,
            pdo=True,
            low=-VELOCITY_MAX_UM_S,
            high=VELOCITY_MAX_UM_S,
            desc="um/s (csv); clamped to 0x607F with statusword bit 11",
        ),
        v(
            p.SUPPORTED_DRIVE_MODES,
            "Supported drive modes",
            c.UNSIGNED32,
            "ro",
            p.supported_modes_mask((AXIS_MODES[n],)),
        ),
        v(p.SINGLE_DEVICE_TYPE, "Single device type", c.UNSIGNED32, "const", p.DEVICE_TYPE_SERVO),
    ]


def _default_pdos() -> tuple[list[PdoDefault], list[PdoDefault]]:
    ix = p.axis_index
    rpdos = [
        PdoDefault(
            0x200,
            True,
            1,
            ((ix(p.TARGET_VELOCITY, FEED), 0, 32), (ix(p.TARGET_POSITION, NORMAL), 0, 32)),
        ),
        PdoDefault(0x300, False, 1, tuple((ix(p.CONTROLWORD, n), 0, 16) for n in range(N_AXES))),
    ]
    tpdos = [
        PdoDefault(0x180, True, 1, tuple((ix(p.STATUSWORD, n), 0, 16) for n in range(N_AXES))),
        PdoDefault(
            0x280,
            True,
            1,
            ((ix(p.VELOCITY_ACTUAL, FEED), 0, 32), (ix(p.POSITION_ACTUAL, FEED), 0, 32)),
        ),
        PdoDefault(0x380, True, 1, ((ix(p.POSITION_ACTUAL, NORMAL), 0, 32),)),
    ]
    return rpdos, tpdos


def objects() -> list[Obj]:
    rpdos, tpdos = _default_pdos()
    objs = communication_objects(
        device_type=p.DEVICE_TYPE_MULTIPLE,
        device_name="HIL robot TCP axes",
        hardware_version="RTCP2 (virtual)",
        software_version="hil 0.1",
        vendor_id=VENDOR_ID,
        product_code=PRODUCT_CODE,
        revision=REVISION,
        cycle_period_us=CYCLE_US,
        cycle_period_use=(
            "the robot controller interpolates at its own rate and takes a new set-point "
            "each SYNC; 0x1006 is informative"
        ),
        heartbeat_ms=100,
        rpdos=rpdos,
        tpdos=tpdos,
    )
    for n in range(N_AXES):
        objs += _axis_objects(n)
    return objs
