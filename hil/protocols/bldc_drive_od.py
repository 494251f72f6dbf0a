"""Object dictionary of the PWM BLDC linear-motor drive (CiA 402 servo drive, one axis).

The drive of the two-axis arm motion generator: a voltage-driven BLDC power
stage (Hall commutation, PWM) behind a 12-bit ±10 V D/A input, a 12-bit
±10 V A/D on the current-sense signal, and a 0.5 µm optical encoder. Default
node IDs 2 (X axis) and 3 (Y axis).

Units and scaling, where CiA 402 leaves them to the device:

- positions (0x6062, 0x6064, 0x607A, 0x6065, 0x60F4, 0x607D) in encoder
  counts of 0.5 µm (2,000,000 counts per metre, 0x2003);
- velocities (0x606C, 0x60FF) in counts per second. 0x606C is computed as the
  source does: the count difference over one sampling period (the SYNC
  period), divided by that period, so at a 400 µs cycle it moves in steps of
  2500 counts/s (1.25 mm/s) and low speeds read as 0 or one step;
- currents and torques (0x6071, 0x6072, 0x6073, 0x6077, 0x6078) in per mille
  of the motor rated current 0x6075 (mA; torque is K_F·i, so per mille of
  rated torque equals per mille of rated current). 0x6078 is the A/D reading:
  the current-sense signal (0x2001:1, V/A) converted by a 12-bit ±10 V A/D
  (LSB 20 V / 4096 = 4.883 mV, i.e. 4.883 mA at 1 V/A), sampled at each SYNC
  and published at the next one (one sample of conversion delay), then
  expressed in per mille of rated current (rounded). The raw A/D code
  (-2048..2047) is 0x2001:2;
- voltages: the target voltage 0x2010 is in mV at the D/A (±10,000 mV, the
  D/A's ±10 V), quantised to the 12-bit D/A; the motor sees it times the
  drive gain 0x2000:1 (default 3.075, see below); 0x6079 DC link voltage in mV.

Modes of operation (0x6060):

- -1 voltage mode (manufacturer-specific; 0x6502 bit 16): the host closes the
  current loop over the bus, as the source's DSP did. The target voltage
  0x2010 takes effect when its RPDO arrives (RPDO 1 is event-driven, type
  255), so the loop has exactly one sample of delay: the A/D's. A synchronous
  RPDO (type 1-240) adds a second sample of delay and lowers the P-gain
  limit accordingly;
- 10 cyclic synchronous torque: the drive closes its own current loop, a PI
  on the A/D at the PWM rate (20 kHz, gains 0x2020), to target torque 0x6071
  (clamped to max current 0x6073 and max torque 0x6072);
- 9 cyclic synchronous velocity and 8 cyclic synchronous position: a
  velocity PI (0x2021) and a position P loop (0x2022) at the drive's internal
  1 kHz rate over the same current loop; targets 0x60FF / 0x607A are taken at
  SYNC (RPDOs 3 and 4 are synchronous).

The drive gain. The source reports a P-gain stability limit of about 9.5 for
the electrical part discretised at 400 µs with the one-sample A/D delay
(z² − a z + K g b = 0, a = e^(−R T_s/L), b = (1 − a)/R, so K = 1/(g b)). With
L = 10 mH, R = 8 Ω a unity gain gives 29.2; the default drive gain 3.075
gives 9.50. The power stage's 2.5 kHz bandwidth (0x2000:4) moves the limit of
the simulated drive to about 9.7.

Protection: a measured current above the over-current trip level 0x2001:5
(per mille, default 1750 = 3.5 A) switches the power stage off at once and
faults with EMCY 0x2310 (continuous over-current), whatever the fault
reaction option; in cyclic synchronous position mode a following error
larger than 0x6065 for longer than 0x6066 ms faults with EMCY 0x8611 and the
fault reaction 0x605E. Limit switches (0x60FD bits 0/1) close within 1 mm of
the mechanical end stops.
"""

from __future__ import annotations

from hil.protocols import cia301 as c
from hil.protocols import cia402 as p
from hil.protocols import safe_motion
from hil.protocols.cia301_od import PdoDefault, communication_objects
from hil.protocols.eds import DeviceInfo, Entry, Obj, record, var

VENDOR_ID = 0x0000_0F1E  # project-internal vendor number (no CiA-assigned ID)
PRODUCT_CODE = 0x0000_4B02
REVISION = 0x0001_0000

VOLTAGE_MODE = -1  # manufacturer-specific mode: host-closed current loop
VOLTAGE_MODE_SUPPORT_BIT = 16  # 0x6502 bits 16-31 are manufacturer-specific
SUPPORTED_MODES = (
    p.Mode.CYCLIC_SYNC_POSITION,
    p.Mode.CYCLIC_SYNC_VELOCITY,
    p.Mode.CYCLIC_SYNC_TORQUE,
)
MODES = (VOLTAGE_MODE, *(int(m) for m in SUPPORTED_MODES))

COUNTS_PER_M = 2_000_000  # 0.5 µm encoder
DEFAULT_DRIVE_GAIN = 3.075
DEFAULT_RATED_CURRENT_MA = 2000
FORCE_CONSTANT_N_A = 19.0
TARGET_VOLTAGE_MV_MAX = 10_000
PWM_FREQUENCY_HZ = 20_000
DC_LINK_MV = 48_000

POWER_STAGE = 0x2000
CURRENT_SENSE = 0x2001
ENCODER = 0x2003
TARGET_VOLTAGE = 0x2010
VOLTAGE_ACTUAL = 0x2011
CURRENT_LOOP = 0x2020
VELOCITY_LOOP = 0x2021
POSITION_LOOP = 0x2022

DEVICE_INFO = DeviceInfo(
    vendor_name="HIL virtual devices",
    vendor_number=VENDOR_ID,
    product_name="BLDC linear-motor drive",
    product_number=PRODUCT_CODE,
    revision_number=REVISION,
    order_code="HIL-BLDC1",
    n_rpdo=4,
    n_tpdo=4,
    description="PWM BLDC linear-motor drive with A/D current feedback, CiA 402 servo drive",
)


def supported_modes_word() -> int:
    return p.supported_modes_mask(SUPPORTED_MODES) | (1 << VOLTAGE_MODE_SUPPORT_BIT)


def _v(index, name, dtype, access="rw", default=0, low=None, high=None, pdo=False, desc=""):
    return var(index, Entry(name, dtype, access, default, low, high, pdo, description=desc))


def _profile_objects() -> list[Obj]:
    per_mille = "per mille of motor rated current 0x6075"
    return [
        _v(p.ERROR_CODE, "Error code", c.UNSIGNED16, "ro", pdo=True),
        _v(p.CONTROLWORD, "Controlword", c.UNSIGNED16, pdo=True),
        _v(p.STATUSWORD, "Statusword", c.UNSIGNED16, "ro", pdo=True),
        _v(
            p.QUICK_STOP_OPTION,
            "Quick stop option code",
            c.INTEGER16,
            default=2,
            desc="0 disable drive; 1/2 slow-down/quick-stop ramp then switch on disabled; "
            "5/6 the same ramps staying in quick stop active",
        ),
        _v(
            p.FAULT_REACTION_OPTION,
            "Fault reaction option code",
            c.INTEGER16,
            default=2,
            desc="0 disable drive (no ramp); 1 slow-down ramp; 2 quick-stop ramp "
            "(an over-current trip always disables at once)",
        ),
        _v(
            p.MODES_OF_OPERATION,
            "Modes of operation",
            c.INTEGER8,
            pdo=True,
            desc="-1 voltage (host-closed current loop), 8 csp, 9 csv, 10 cst",
        ),
        _v(p.MODES_DISPLAY, "Modes of operation display", c.INTEGER8, "ro", pdo=True),
        _v(
            p.POSITION_DEMAND,
            "Position demand value",
            c.INTEGER32,
            "ro",
            pdo=True,
            desc="counts (0.5 um)",
        ),
        _v(
            p.POSITION_ACTUAL,
            "Position actual value",
            c.INTEGER32,
            "ro",
            pdo=True,
            desc="counts (0.5 um), latched at SYNC",
        ),
        _v(
            p.FOLLOWING_ERROR_WINDOW,
            "Following error window",
            c.UNSIGNED32,
            default=20_000,
            desc="counts; csp only",
        ),
        _v(
            p.FOLLOWING_ERROR_TIMEOUT,
            "Following error time out",
            c.UNSIGNED16,
            default=10,
            desc="ms",
        ),
        _v(
            p.VELOCITY_ACTUAL,
            "Velocity actual value",
            c.INTEGER32,
            "ro",
            pdo=True,
            desc="counts/s: count difference over one SYNC period / period",
        ),
        _v(
            p.TARGET_TORQUE,
            "Target torque",
            c.INTEGER16,
            pdo=True,
            low=-5000,
            high=5000,
            desc="per mille of rated torque (cst)",
        ),
        _v(
            p.MAX_TORQUE,
            "Max torque",
            c.UNSIGNED16,
            default=1500,
            low=1,
            high=5000,
            desc="per mille of rated torque",
        ),
        _v(
            p.MAX_CURRENT,
            "Max current",
            c.UNSIGNED16,
            default=1500,
            low=1,
            high=5000,
            desc=f"{per_mille}; limits the current reference of cst/csv/csp",
        ),
        _v(
            p.MOTOR_RATED_CURRENT,
            "Motor rated current",
            c.UNSIGNED32,
            default=DEFAULT_RATED_CURRENT_MA,
            low=100,
            high=10_000,
            desc="mA; scales 0x6071-0x6073, 0x6077, 0x6078; only while not operation enabled",
        ),
        _v(
            p.MOTOR_RATED_TORQUE,
            "Motor rated torque",
            c.UNSIGNED32,
            "ro",
            round(FORCE_CONSTANT_N_A * DEFAULT_RATED_CURRENT_MA),
            desc="mN (linear motor: rated force = K_F x rated current)",
        ),
        _v(
            p.TORQUE_ACTUAL,
            "Torque actual value",
            c.INTEGER16,
            "ro",
            pdo=True,
            desc="per mille of rated torque, from the A/D current (K_F i)",
        ),
        _v(
            p.CURRENT_ACTUAL,
            "Current actual value",
            c.INTEGER16,
            "ro",
            pdo=True,
            desc=f"{per_mille}; 12-bit +-10 V A/D of the current sense, one sample of "
            "conversion delay",
        ),
        _v(
            p.DC_LINK_VOLTAGE,
            "DC link circuit voltage",
            c.UNSIGNED32,
            "ro",
            DC_LINK_MV,
            pdo=True,
            desc="mV",
        ),
        _v(p.TARGET_POSITION, "Target position", c.INTEGER32, pdo=True, desc="counts (csp)"),
        record(
            p.SOFTWARE_POSITION_LIMIT,
            "Software position limit",
            {
                1: Entry("Min position limit", c.INTEGER32, "rw", -(2**31)),
                2: Entry("Max position limit", c.INTEGER32, "rw", 2**31 - 1),
            },
        ),
        _v(
            p.PROFILE_DECELERATION,
            "Profile deceleration",
            c.UNSIGNED32,
            default=2_000_000,
            low=1,
            desc="counts/s^2 (slow-down ramp)",
        ),
        _v(
            p.QUICK_STOP_DECELERATION,
            "Quick stop deceleration",
            c.UNSIGNED32,
            default=10_000_000,
            low=1,
            desc="counts/s^2",
        ),
        _v(
            p.FOLLOWING_ERROR_ACTUAL,
            "Following error actual value",
            c.INTEGER32,
            "ro",
            pdo=True,
            desc="counts (csp)",
        ),
        _v(
            p.DIGITAL_INPUTS,
            "Digital inputs",
            c.UNSIGNED32,
            "ro",
            pdo=True,
            desc="bit 0 negative, bit 1 positive limit switch (within 1 mm of the end stops)",
        ),
        _v(p.TARGET_VELOCITY, "Target velocity", c.INTEGER32, pdo=True, desc="counts/s (csv)"),
        _v(
            p.SUPPORTED_DRIVE_MODES,
            "Supported drive modes",
            c.UNSIGNED32,
            "ro",
            supported_modes_word(),
            desc="csp, csv, cst; bit 16 voltage mode (-1)",
        ),
    ]


def _manufacturer_objects() -> list[Obj]:
    real = c.REAL32
    return [
        record(
            POWER_STAGE,
            "Power stage",
            {
                1: Entry(
                    "Drive gain",
                    real,
                    "ro",
                    DEFAULT_DRIVE_GAIN,
                    description="motor volts per D/A volt (cell parameter drive_gain)",
                ),
                2: Entry(
                    "D/A resolution", c.UNSIGNED8, "const", 12, description="bits over +-10 V"
                ),
                3: Entry(
                    "PWM frequency",
                    c.UNSIGNED32,
                    "const",
                    PWM_FREQUENCY_HZ,
                    description="Hz; duty in 1/1000 of the DC link, averaged per period",
                ),
                4: Entry(
                    "Bandwidth",
                    real,
                    "const",
                    2500.0,
                    description="Hz, first-order lag of the applied voltage",
                ),
            },
        ),
        record(
            CURRENT_SENSE,
            "Current sense",
            {
                1: Entry("Sensor scale", real, "ro", 1.0, description="V per A at the A/D input"),
                2: Entry(
                    "A/D code",
                    c.INTEGER16,
                    "ro",
                    0,
                    pdo_mappable=True,
                    description="raw 12-bit code -2048..2047 (LSB 20 V/4096) of the last "
                    "conversion published",
                ),
                3: Entry(
                    "A/D resolution", c.UNSIGNED8, "const", 12, description="bits over +-10 V"
                ),
                5: Entry(
                    "Over-current trip level",
                    c.UNSIGNED16,
                    "rw",
                    1750,
                    1,
                    5000,
                    description="per mille of rated current; above it: power stage off, "
                    "EMCY 0x2310, fault",
                ),
            },
        ),
        var(
            ENCODER,
            Entry(
                "Encoder resolution",
                c.UNSIGNED32,
                "const",
                COUNTS_PER_M,
                description="counts per metre (0.5 um per count)",
            ),
        ),
        _v(
            TARGET_VOLTAGE,
            "Target voltage",
            c.INTEGER16,
            pdo=True,
            low=-TARGET_VOLTAGE_MV_MAX,
            high=TARGET_VOLTAGE_MV_MAX,
            desc="mV at the 12-bit D/A (voltage mode -1); the motor gets it x drive gain",
        ),
        _v(
            VOLTAGE_ACTUAL,
            "Voltage actual",
            c.INTEGER16,
            "ro",
            pdo=True,
            desc="mV at the D/A scale: the mean motor voltage of the last PWM period / "
            "drive gain (so D/A and PWM duty quantisation both show; 0 while off)",
        ),
        record(
            CURRENT_LOOP,
            "Current loop (cst)",
            {
                1: Entry("Proportional gain", real, "rw", 40.0, description="V/A, motor volts"),
                2: Entry("Integral gain", real, "rw", 32000.0, description="V/(A s)"),
                3: Entry(
                    "Loop period",
                    c.UNSIGNED16,
                    "const",
                    1_000_000 // PWM_FREQUENCY_HZ,
                    description="us",
                ),
            },
        ),
        record(
            VELOCITY_LOOP,
            "Velocity loop (csv, csp)",
            {
                1: Entry("Proportional gain", real, "rw", 60.0, description="A per m/s"),
                2: Entry("Integral gain", real, "rw", 1200.0, description="A per m"),
                3: Entry("Loop period", c.UNSIGNED16, "const", 1000, description="us"),
            },
        ),
        record(
            POSITION_LOOP,
            "Position loop (csp)",
            {
                1: Entry("Proportional gain", real, "rw", 30.0, description="1/s"),
            },
        ),
    ]


def _default_pdos() -> tuple[list[PdoDefault], list[PdoDefault]]:
    rpdos = [
        PdoDefault(0x200, True, 255, ((TARGET_VOLTAGE, 0, 16),)),
        PdoDefault(0x300, True, 1, ((p.TARGET_TORQUE, 0, 16),)),
        PdoDefault(0x400, True, 1, ((p.TARGET_VELOCITY, 0, 32),)),
        PdoDefault(0x500, True, 1, ((p.TARGET_POSITION, 0, 32),)),
    ]
    tpdos = [
        PdoDefault(
            0x180,
            True,
            1,
            ((p.STATUSWORD, 0, 16), (p.CURRENT_ACTUAL, 0, 16), (p.POSITION_ACTUAL, 0, 32)),
        ),
        PdoDefault(
            0x280,
            False,
            1,
            ((p.VELOCITY_ACTUAL, 0, 32), (p.TORQUE_ACTUAL, 0, 16), (CURRENT_SENSE, 2, 16)),
        ),
        PdoDefault(0x380, False, 1, ()),
        PdoDefault(0x480, False, 1, ()),
    ]
    return rpdos, tpdos


def objects() -> list[Obj]:
    rpdos, tpdos = _default_pdos()
    objs = communication_objects(
        device_type=p.DEVICE_TYPE_SERVO,
        device_name="HIL BLDC linear-motor drive",
        hardware_version="BLDC1 rev A (virtual)",
        software_version="hil 0.1",
        vendor_id=VENDOR_ID,
        product_code=PRODUCT_CODE,
        revision=REVISION,
        cycle_period_us=400,
        cycle_period_use=(
            "a multiple of the 50 us PWM period (else 0x06090030); the csp "
            "velocity feed-forward is the target change over it (0: none)"
        ),
        heartbeat_ms=100,
        rpdos=rpdos,
        tpdos=tpdos,
    )
    return objs + _profile_objects() + _manufacturer_objects() + safe_motion.drive_safety_objects()
