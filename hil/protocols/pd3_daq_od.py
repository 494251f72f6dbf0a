"""Object dictionary of the Nitta PD3 sensor-array DAQ: a CiA 404 measuring device, 9 AI channels.

Three 3-axis force sensors (Nitta PD3-32-10-15, rated 15 N, 500-900 mV per
full scale) on a 9-channel bridge-amplifier DAQ; channel 3s + a is sensor s,
axis a (x, y, z). Default node ID 16 (0x10).

Profile: CiA 404 (device profile for measuring devices and closed-loop
controllers), analogue input (AI) function block, in the numbering of CiA
404 v1.2 and its successors: REAL32 objects at 0x61xx, their INTEGER16
variants at 0x71xx (and INTEGER32 at 0x91xx, not implemented here). Device
type 0x00020194 (bits 0-15 = 404 = 0x0194, the profile number; bits 16-31 =
0x0002, analogue input: this device's reading of CiA 404's additional
information, whose table was not at hand). Per
channel (sub-index 1..9 of each array):

- 0x6100 AI input FV (REAL32, mV) and 0x7100 (INTEGER16, the 16-bit ADC code,
  LSB 2500 mV / 65536 = 38.15 µV over ±1250 mV): the bridge output, digitised
  every 0x6114 µs (ADC sample rate, default 1000 µs);
- 0x6110 AI sensor type (UNSIGNED16): 0x0064 = strain-gauge force bridge.
  CiA 404's table of sensor types was not at hand: this value is this
  device's, documented here, not a CiA assignment;
- 0x6112 AI operating mode (UNSIGNED8): 0 channel off (PV held, status not
  valid), 1 normal operation;
- scaling, two-point (CiA 404): PV = PV1 + (FV − FV1)·(PV2 − PV1)/(FV2 − FV1)
  − offset, with 0x6120/0x6121 scaling 1 FV/PV (0 mV, 0 N), 0x6122/0x6123
  scaling 2 FV/PV (the channel's own sensitivity in mV at 15 N: the factory
  calibration; rw for commissioning), 0x6124 AI input offset (N);
- 0x6125 AI autozero (UNSIGNED32, wo): writing the signature 0x6F72657A
  ("zero") sets 0x6124 so that the channel's PV reads 0 now; any other value
  is answered 0x08000020 and changes nothing;
- 0x6130 AI input PV (REAL32, N) and 0x7130 (INTEGER16, N × 10^decimal digits),
  0x6131 AI physical unit PV (UNSIGNED32, CiA 303-2: 0x00210000 = newton,
  const), 0x6132 AI decimal digits PV (UNSIGNED8, default 3: mN, ±32.767 N;
  0..4);
- 0x6150 AI status (UNSIGNED8): bit 0 not valid (open circuit: the bridge
  draws no excitation current; or channel off), bit 1 positive overload, bit
  2 negative overload (the ADC at its rail).

Manufacturer objects: 0x2150 AI status summary (UNSIGNED32, PDO-mappable):
bit n = channel n+1 not valid, bit 16+n = channel n+1 overloaded, so one
TPDO carries all nine statuses. EMCY 0x5000 (device hardware) with
manufacturer bytes [channel, 0x01] when a channel goes open circuit; EMCY
0x0000 when every channel is valid again.

Default TPDOs (synchronous, every SYNC): TPDO 1 = 0x7130:1-4, TPDO 2 =
0x7130:5-8, TPDO 3 = 0x7130:9 + 0x2150 (6 bytes). The PVs in a SYNC's TPDOs
are the last ADC sample at or before that SYNC.
"""

from __future__ import annotations

from hil.protocols import cia301 as c
from hil.protocols.cia301_od import PdoDefault, communication_objects
from hil.protocols.eds import ARRAY, DeviceInfo, Entry, Obj, var

N_CHANNELS = 9
VENDOR_ID = 0x0000_0F1E
PRODUCT_CODE = 0x0000_4C03
REVISION = 0x0001_0000
DEVICE_TYPE = 0x0002_0194  # CiA 404 (0x0194 = 404; 0x019A was 410, a bug), analogue input

FULL_SCALE_N = 15.0
DEFAULT_SENSITIVITY_MV = 700.0  # per full scale; each channel's own in 0x6122
ADC_BITS = 16
ADC_RANGE_MV = 1250.0
ADC_LSB_MV = 2 * ADC_RANGE_MV / (1 << ADC_BITS)
AUTOZERO_SIGNATURE = 0x6F72657A  # "zero", little-endian
UNIT_NEWTON = 0x0021_0000  # CiA 303-2
SENSOR_TYPE_FORCE_BRIDGE = 0x0064

AI_INPUT_FV = 0x6100
AI_INPUT_FV_INT16 = 0x7100
AI_SENSOR_TYPE = 0x6110
AI_OPERATING_MODE = 0x6112
AI_ADC_SAMPLE_RATE = 0x6114
AI_SCALING_1_FV = 0x6120
AI_SCALING_1_PV = 0x6121
AI_SCALING_2_FV = 0x6122
AI_SCALING_2_PV = 0x6123
AI_INPUT_OFFSET = 0x6124
AI_AUTOZERO = 0x6125
AI_INPUT_PV = 0x6130
AI_INPUT_PV_INT16 = 0x7130
AI_PHYSICAL_UNIT_PV = 0x6131
AI_DECIMAL_DIGITS_PV = 0x6132
AI_STATUS = 0x6150
AI_STATUS_SUMMARY = 0x2150

STATUS_NOT_VALID = 0x01
STATUS_POSITIVE_OVERLOAD = 0x02
STATUS_NEGATIVE_OVERLOAD = 0x04
EMCY_OPEN_CIRCUIT = 0x5000

DEVICE_INFO = DeviceInfo(
    vendor_name="HIL virtual devices",
    vendor_number=VENDOR_ID,
    product_name="PD3 sensor array DAQ",
    product_number=PRODUCT_CODE,
    revision_number=REVISION,
    order_code="HIL-PD3DAQ9",
    n_rpdo=0,
    n_tpdo=4,
    description="9-channel bridge DAQ for three Nitta PD3 3-axis force sensors, CiA 404 AI",
)


def _channel_array(
    index: int,
    name: str,
    dtype: int,
    access: str,
    default,
    *,
    low=None,
    high=None,
    pdo=False,
    desc="",
) -> Obj:
    subs = {0: Entry("Number of channels", c.UNSIGNED8, "const", N_CHANNELS)}
    for n in range(1, N_CHANNELS + 1):
        subs[n] = Entry(f"{name} {n}", dtype, access, default, low, high, pdo, description=desc)
    return Obj(index, name, ARRAY, subs)


def _profile_objects() -> list[Obj]:
    r = c.REAL32
    return [
        _channel_array(
            AI_INPUT_FV,
            "AI input FV",
            r,
            "ro",
            0.0,
            pdo=True,
            desc="mV, bridge output as digitised",
        ),
        _channel_array(
            AI_INPUT_FV_INT16,
            "AI input FV (16 bit)",
            c.INTEGER16,
            "ro",
            0,
            pdo=True,
            desc="ADC code, LSB 38.15 uV over +-1250 mV",
        ),
        _channel_array(
            AI_SENSOR_TYPE,
            "AI sensor type",
            c.UNSIGNED16,
            "ro",
            SENSOR_TYPE_FORCE_BRIDGE,
            desc="0x0064: strain-gauge force bridge",
        ),
        _channel_array(
            AI_OPERATING_MODE,
            "AI operating mode",
            c.UNSIGNED8,
            "rw",
            1,
            high=1,
            desc="0 channel off, 1 normal operation",
        ),
        var(
            AI_ADC_SAMPLE_RATE,
            Entry(
                "AI ADC sample rate",
                c.UNSIGNED32,
                "rw",
                1000,
                100,
                100_000,
                description="us, all channels",
            ),
        ),
        _channel_array(AI_SCALING_1_FV, "AI input scaling 1 FV", r, "rw", 0.0, desc="mV"),
        _channel_array(AI_SCALING_1_PV, "AI input scaling 1 PV", r, "rw", 0.0, desc="N"),
        _channel_array(
            AI_SCALING_2_FV,
            "AI input scaling 2 FV",
            r,
            "rw",
            DEFAULT_SENSITIVITY_MV,
            desc="mV at scaling 2 PV: the channel's sensitivity per full scale",
        ),
        _channel_array(AI_SCALING_2_PV, "AI input scaling 2 PV", r, "rw", FULL_SCALE_N, desc="N"),
        _channel_array(
            AI_INPUT_OFFSET,
            "AI input offset",
            r,
            "rw",
            0.0,
            desc="N, subtracted from the scaled value (set by autozero)",
        ),
        _channel_array(
            AI_AUTOZERO,
            "AI autozero",
            c.UNSIGNED32,
            "wo",
            0,
            desc="write 0x6F72657A ('zero'): offset := PV now",
        ),
        _channel_array(AI_INPUT_PV, "AI input PV", r, "ro", 0.0, pdo=True, desc="N"),
        _channel_array(
            AI_INPUT_PV_INT16,
            "AI input PV (16 bit)",
            c.INTEGER16,
            "ro",
            0,
            pdo=True,
            desc="N x 10^(AI decimal digits PV)",
        ),
        _channel_array(
            AI_PHYSICAL_UNIT_PV,
            "AI physical unit PV",
            c.UNSIGNED32,
            "const",
            UNIT_NEWTON,
            desc="CiA 303-2: newton",
        ),
        _channel_array(AI_DECIMAL_DIGITS_PV, "AI decimal digits PV", c.UNSIGNED8, "rw", 3, high=4),
        _channel_array(
            AI_STATUS,
            "AI status",
            c.UNSIGNED8,
            "ro",
            0,
            pdo=True,
            desc="bit 0 not valid, bit 1 positive overload, bit 2 negative overload",
        ),
    ]


def _default_tpdos() -> list[PdoDefault]:
    pv = [(AI_INPUT_PV_INT16, n, 16) for n in range(1, N_CHANNELS + 1)]
    return [
        PdoDefault(0x180, True, 1, tuple(pv[0:4])),
        PdoDefault(0x280, True, 1, tuple(pv[4:8])),
        PdoDefault(0x380, True, 1, (pv[8], (AI_STATUS_SUMMARY, 0, 32))),
        PdoDefault(0x480, False, 1, ()),
    ]


def objects() -> list[Obj]:
    objs = communication_objects(
        device_type=DEVICE_TYPE,
        device_name="HIL PD3 sensor array DAQ",
        hardware_version="PD3DAQ9 rev A (virtual)",
        software_version="hil 0.1",
        vendor_id=VENDOR_ID,
        product_code=PRODUCT_CODE,
        revision=REVISION,
        cycle_period_us=1000,
        heartbeat_ms=100,
        rpdos=[],
        tpdos=_default_tpdos(),
    )
    objs.append(
        var(
            AI_STATUS_SUMMARY,
            Entry(
                "AI status summary",
                c.UNSIGNED32,
                "ro",
                0,
                pdo_mappable=True,
                description="bit n: channel n+1 not valid; bit 16+n: channel n+1 overloaded",
            ),
        )
    )
    return objs + _profile_objects()
