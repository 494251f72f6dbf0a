"""Object dictionary of the 4-axis stepper motion controller card (CiA 402 multi-axis).

Axis n (0..3) has its CiA 402 objects at 0x6000 + 0x800·n. Units, chosen where
CiA 402 leaves them to the device:

- positions (0x6062, 0x6064, 0x607A, 0x607C, 0x607D) in steps (the card is open
  loop: position actual is the issued pulse count);
- velocities (0x606C, 0x607F, 0x6081, 0x60FF) in 0.1 step/s, as the velocity
  notation index 0x608B = -1 states, so the card's 0.5 pps minimum rate is
  representable; the accepted range 5 .. 24,000,000 (0.5 pps .. 2.4 Mpps) is
  the EDS LowLimit/HighLimit, answered with 0x06090032 / 0x06090031 outside;
  the pulse generator issues a profile velocity through a 16-bit speed
  register with a power-of-two range: exact to 0.5 pps up to 32,767.5 pps,
  then in 1, 2, 4 ... 64 pps steps up to 2.4 Mpps;
- accelerations (0x6083, 0x6084, 0x6085) in step/s², 1 .. 737,000,000;
- jerk (0x60A4 sub 1) in step/s³, used by motion profile type 3 (S-curve).

Manufacturer objects (0x2000-0x5FFF):

- 0x2000 + n, sub 1: steps per revolution of axis n's motor, 200..10000
  (1.8° .. 0.036°), a multiple of 50, changed only at standstill
  (0x08000022 while moving); sub 2: motor nominal torque in mN·m (informative).
- 0x2100 "Synchronised motion": sub 1 start-on-SYNC mask (bit n = axis n): a
  new set-point (controlword bit 4 edge, or a change of profile velocity with
  bit 5) on an armed axis is acknowledged at once but released at the next
  SYNC, so armed axes on any number of cards leave standstill in the same
  cycle; sub 2 stop-on-SYNC mask: written bits halt those axes (slow-down ramp)
  at the next SYNC, then clear themselves.

Digital inputs 0x60FD: bit 16 mirrors the readiness relay (closed = powered,
no alarm), bit 17 the power stage alarm. EMCY codes: 0x8612 reference
(limit switch) reached, 0x2310 power stage alarm (over-current), 0x6100
internal software error.
"""

from __future__ import annotations

from hil.protocols import cia301 as c
from hil.protocols import cia402 as p
from hil.protocols import safe_motion
from hil.protocols.cia301_od import PdoDefault, communication_objects
from hil.protocols.eds import ARRAY, DeviceInfo, Entry, Obj, record, var

N_AXES = 4
VENDOR_ID = 0x0000_0F1E  # project-internal vendor number (no CiA-assigned ID)
PRODUCT_CODE = 0x0000_4A01
REVISION = 0x0001_0000

VELOCITY_MIN, VELOCITY_MAX = 5, 24_000_000  # 0.1 step/s
ACCEL_MIN, ACCEL_MAX = 1, 737_000_000  # step/s^2
STEPS_PER_REV_MIN, STEPS_PER_REV_MAX = 200, 10_000
SUPPORTED_MODES = (
    p.Mode.PROFILE_POSITION,
    p.Mode.PROFILE_VELOCITY,
    p.Mode.HOMING,
    p.Mode.CYCLIC_SYNC_POSITION,
)
SYNC_MOTION = 0x2100
#: statusword bit 14 (manufacturer-specific): a set-point is armed, released at the next SYNC
WAITING_FOR_SYNC = 1 << 14

DEVICE_INFO = DeviceInfo(
    vendor_name="HIL virtual devices",
    vendor_number=VENDOR_ID,
    product_name="Stepper card 4-axis",
    product_number=PRODUCT_CODE,
    revision_number=REVISION,
    order_code="HIL-SMC4",
    n_rpdo=4,
    n_tpdo=4,
    description="4-axis stepper motion controller card, CiA 402 multi-axis (pulse/direction)",
)


def steps_per_rev_index(axis: int) -> int:
    return 0x2000 + axis


def _axis_objects(n: int) -> list[Obj]:
    def ax(index: int) -> int:
        return p.axis_index(index, n)

    def v(index, name, dtype, access="rw", default=0, low=None, high=None, pdo=False, desc=""):
        return var(ax(index), Entry(name, dtype, access, default, low, high, pdo, description=desc))

    return [
        v(p.ERROR_CODE, "Error code", c.UNSIGNED16, "ro", pdo=True),
        v(p.CONTROLWORD, "Controlword", c.UNSIGNED16, pdo=True),
        v(p.STATUSWORD, "Statusword", c.UNSIGNED16, "ro", pdo=True),
        v(
            p.QUICK_STOP_OPTION,
            "Quick stop option code",
            c.INTEGER16,
            default=2,
            desc="0 disable drive; 1/2 slow-down/quick-stop ramp then switch on disabled; "
            "5/6 the same ramps staying in quick stop active",
        ),
        v(
            p.HALT_OPTION,
            "Halt option code",
            c.INTEGER16,
            default=1,
            desc="1 slow-down ramp; 2 quick-stop ramp",
        ),
        v(
            p.FAULT_REACTION_OPTION,
            "Fault reaction option code",
            c.INTEGER16,
            default=2,
            desc="0 disable drive (no ramp); 1 slow-down ramp; 2 quick-stop ramp",
        ),
        v(
            p.MODES_OF_OPERATION,
            "Modes of operation",
            c.INTEGER8,
            pdo=True,
            desc="1 pp, 3 pv, 6 homing, 8 csp",
        ),
        v(p.MODES_DISPLAY, "Modes of operation display", c.INTEGER8, "ro", pdo=True),
        v(p.POSITION_DEMAND, "Position demand value", c.INTEGER32, "ro", pdo=True, desc="steps"),
        v(
            p.POSITION_ACTUAL,
            "Position actual value",
            c.INTEGER32,
            "ro",
            pdo=True,
            desc="steps (issued pulse count: open loop)",
        ),
        v(
            p.VELOCITY_ACTUAL,
            "Velocity actual value",
            c.INTEGER32,
            "ro",
            pdo=True,
            desc="0.1 step/s (issued pulse rate)",
        ),
        v(p.TARGET_POSITION, "Target position", c.INTEGER32, pdo=True, desc="steps"),
        v(p.HOME_OFFSET, "Home offset", c.INTEGER32, desc="steps"),
        record(
            ax(p.SOFTWARE_POSITION_LIMIT),
            "Software position limit",
            {
                1: Entry("Min position limit", c.INTEGER32, "rw", -(2**31)),
                2: Entry("Max position limit", c.INTEGER32, "rw", 2**31 - 1),
            },
        ),
        v(
            p.MAX_PROFILE_VELOCITY,
            "Max profile velocity",
            c.UNSIGNED32,
            default=VELOCITY_MAX,
            low=VELOCITY_MIN,
            high=VELOCITY_MAX,
            desc="0.1 step/s",
        ),
        v(
            p.PROFILE_VELOCITY,
            "Profile velocity",
            c.UNSIGNED32,
            default=10_000,
            low=VELOCITY_MIN,
            high=VELOCITY_MAX,
            pdo=True,
            desc="0.1 step/s",
        ),
        v(
            p.PROFILE_ACCELERATION,
            "Profile acceleration",
            c.UNSIGNED32,
            default=10_000,
            low=ACCEL_MIN,
            high=ACCEL_MAX,
            pdo=True,
            desc="step/s^2",
        ),
        v(
            p.PROFILE_DECELERATION,
            "Profile deceleration",
            c.UNSIGNED32,
            default=10_000,
            low=ACCEL_MIN,
            high=ACCEL_MAX,
            pdo=True,
            desc="step/s^2",
        ),
        v(
            p.QUICK_STOP_DECELERATION,
            "Quick stop deceleration",
            c.UNSIGNED32,
            default=100_000,
            low=ACCEL_MIN,
            high=ACCEL_MAX,
            desc="step/s^2",
        ),
        v(
            p.MOTION_PROFILE_TYPE,
            "Motion profile type",
            c.INTEGER16,
            desc="0 linear ramp (trapezoid); 3 jerk-limited ramp (S-curve, jerk 0x60A4:1)",
        ),
        v(
            p.VELOCITY_NOTATION_INDEX,
            "Velocity notation index",
            c.INTEGER8,
            "const",
            -1,
            desc="velocity objects are in 10^-1 step/s",
        ),
        v(
            p.HOMING_METHOD,
            "Homing method",
            c.INTEGER8,
            default=37,
            desc="35 or 37: homing on the current position (position := home offset)",
        ),
        Obj(
            ax(p.PROFILE_JERK),
            "Profile jerk",
            ARRAY,
            {
                0: Entry("Highest sub-index supported", c.UNSIGNED8, "const", 1),
                1: Entry(
                    "Profile jerk 1",
                    c.UNSIGNED32,
                    "rw",
                    1_000_000,
                    1,
                    None,
                    description="step/s^3, all ramp phases",
                ),
            },
        ),
        v(
            p.DIGITAL_INPUTS,
            "Digital inputs",
            c.UNSIGNED32,
            "ro",
            pdo=True,
            desc="bit 16 readiness relay closed, bit 17 power stage alarm",
        ),
        v(
            p.TARGET_VELOCITY,
            "Target velocity",
            c.INTEGER32,
            pdo=True,
            low=-VELOCITY_MAX,
            high=VELOCITY_MAX,
            desc="0.1 step/s (profile velocity mode); clamped to 0x607F with statusword bit 11",
        ),
        v(
            p.SUPPORTED_DRIVE_MODES,
            "Supported drive modes",
            c.UNSIGNED32,
            "ro",
            p.supported_modes_mask(SUPPORTED_MODES),
        ),
        v(p.SINGLE_DEVICE_TYPE, "Single device type", c.UNSIGNED32, "const", p.DEVICE_TYPE_STEPPER),
        record(
            steps_per_rev_index(n),
            f"Axis {n} motor",
            {
                1: Entry(
                    "Steps per revolution",
                    c.UNSIGNED16,
                    "rw",
                    200,
                    STEPS_PER_REV_MIN,
                    STEPS_PER_REV_MAX,
                    description="a multiple of 50 (whole steps per rotor tooth of the "
                    "50-tooth motor), else abort 0x06090030; only at standstill",
                ),
                2: Entry("Nominal torque", c.UNSIGNED16, "ro", 2000, description="mN.m"),
            },
        ),
    ]


def _default_pdos() -> tuple[list[PdoDefault], list[PdoDefault]]:
    sw = [(p.axis_index(p.STATUSWORD, n), 0, 16) for n in range(N_AXES)]
    cw = [(p.axis_index(p.CONTROLWORD, n), 0, 16) for n in range(N_AXES)]
    pos = [(p.axis_index(p.POSITION_ACTUAL, n), 0, 32) for n in range(N_AXES)]
    tgt = [(p.axis_index(p.TARGET_POSITION, n), 0, 32) for n in range(N_AXES)]
    modes = [(p.axis_index(p.MODES_OF_OPERATION, n), 0, 8) for n in range(N_AXES)]
    mdisp = [(p.axis_index(p.MODES_DISPLAY, n), 0, 8) for n in range(N_AXES)]
    rpdos = [
        PdoDefault(0x200, True, 1, tuple(cw)),
        PdoDefault(0x300, True, 1, tuple(tgt[:2])),
        PdoDefault(0x400, True, 1, tuple(tgt[2:])),
        PdoDefault(0x500, False, 1, tuple(modes)),
    ]
    tpdos = [
        PdoDefault(0x180, True, 1, tuple(sw)),
        PdoDefault(0x280, True, 1, tuple(pos[:2])),
        PdoDefault(0x380, True, 1, tuple(pos[2:])),
        PdoDefault(0x480, False, 1, tuple(mdisp)),
    ]
    return rpdos, tpdos


def objects() -> list[Obj]:
    rpdos, tpdos = _default_pdos()
    objs = communication_objects(
        device_type=p.DEVICE_TYPE_MULTIPLE,
        device_name="HIL 4-axis stepper card",
        hardware_version="SMC4 rev B (virtual)",
        software_version="hil 0.1",
        vendor_id=VENDOR_ID,
        product_code=PRODUCT_CODE,
        revision=REVISION,
        cycle_period_us=1000,
        heartbeat_ms=100,
        rpdos=rpdos,
        tpdos=tpdos,
    )
    objs.append(
        record(
            SYNC_MOTION,
            "Synchronised motion",
            {
                1: Entry(
                    "Start on SYNC mask",
                    c.UNSIGNED8,
                    "rw",
                    0,
                    0,
                    0x0F,
                    pdo_mappable=True,
                    description="bit n: axis n's new set-points wait for the next SYNC",
                ),
                2: Entry(
                    "Stop on SYNC mask",
                    c.UNSIGNED8,
                    "rw",
                    0,
                    0,
                    0x0F,
                    pdo_mappable=True,
                    description="bit n: halt axis n at the next SYNC (self-clearing)",
                ),
            },
        )
    )
    for n in range(N_AXES):
        objs += _axis_objects(n)
    return objs + safe_motion.drive_safety_objects(stepper_axes=N_AXES)
