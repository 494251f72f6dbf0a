"""The JR3-to-CAN bridge dialect (roboticslab-uc3m/jr3-mbed-firmware-can): ids, codecs, DBC.

A JR3 6-axis force/torque sensor head hangs off an Mbed board that decouples
and low-pass filters its data and speaks a small CAN protocol of its own (not
CANopen). Everything both sides need to agree on lives here: the virtual
device (``devices.jr3.bridge``) and any host driver import it, and the DBC file
that describes the dialect to other tools (``hil/protocols/dbc/jr3_bridge.dbc``)
is generated from it: ``python -m hil.protocols.jr3_can`` rewrites the file
(deterministic text, no dates); ``tests/test_jr3_dbc.py`` fails when the
checked-in file is stale.

Frame layout (11-bit ids, little-endian payloads):

- CAN-ID = op code + node ID; node ID = ``id & 0x07F`` (1..127, default
  0x20), op code = ``id & 0x780``. The one exception is SYNC, exactly 0x080
  (the CANopen SYNC frame, any length), which is not offset by the node ID.
- In (host -> bridge): start sync 0x180 (uint16 cut-off), start async 0x200
  (uint16 cut-off, uint32 period in us), stop 0x280, zero offsets 0x300, set
  filter 0x380 (uint16 cut-off), get state 0x400, get full scales (forces)
  0x480, get full scales (moments) 0x500, reset 0x580. The cut-off is in
  0.01 Hz (1025 = 10.25 Hz; 0 = unfiltered). The firmware reads the cut-off
  only if the frame has >= 2 bytes and the period only if it has >= 6 bytes;
  missing fields read 0 (:func:`parse_cutoff`, :func:`parse_period`).
- Out (bridge -> host): acknowledge 0x100 (1 byte: :class:`State`; after a
  full-scale query 7 bytes: the state byte, then three uint16 full scales),
  force data 0x600 (int16 Fx, Fy, Fz, uint16 frame counter), moment data
  0x680 (int16 Mx, My, Mz, the same counter), bootup 0x700 (0 bytes, once the
  sensor is initialised after power-on; not CANopen's 1-byte boot-up).

Scaling: data are JR3 counts, ``FULL_SCALE_COUNTS`` (16384) counts = the
axis's full scale. The integer full scales (the JR3 EEPROM's, as the
full-scale acknowledges carry them) are in **N for forces and dN.m (0.1 N.m)
for moments** -- the unit the roboticslab host driver (yarp-devices Jr3Mbed)
assumes: N = counts * fs / 16384, N.m = counts * fs / (16384 * 10). int16
data saturate at -32768..32767 counts, i.e. at about twice the full scale.

The DBC's data signals carry ``scale = FS / 16384`` for the *default* full
scales (:data:`DEFAULT_FULL_SCALES_N`, :data:`DEFAULT_FULL_SCALES_DNM`), so a
DBC tool shows N and N.m directly for a sensor with those full scales; a
driver must use the full scales it reads with the full-scale queries.
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum
from pathlib import Path
from typing import Sequence

DBC_DIR = Path(__file__).with_name("dbc")
KIND = "jr3_bridge"

SYNC_ID = 0x080
NODE_ID_MASK = 0x07F
OP_MASK = 0x780
DEFAULT_NODE_ID = 0x20

FULL_SCALE_COUNTS = 16384
"""JR3 counts of one full scale."""
COUNTS_MIN, COUNTS_MAX = -32768, 32767
MOMENT_FS_UNIT_NM = 0.1
"""Integer moment full scales are in dN.m (0.1 N.m); force full scales in N."""

SAMPLE_RATE_HZ = 8000
SAMPLE_PERIOD_US = 125
"""The JR3 sensor head's sample rate (8 kHz): the bridge's filter runs at this rate."""

DEFAULT_FULL_SCALES_N = (200, 200, 400)
"""Fx, Fy, Fz full scales [N] (EEPROM integers)."""
DEFAULT_FULL_SCALES_DNM = (200, 200, 200)
"""Mx, My, Mz full scales [dN.m] (= 20 N.m each)."""

CUTOFF_UNIT_HZ = 0.01


class Op(IntEnum):
    """Op codes (bits 7..10 of the CAN-ID)."""

    SYNC = 0x080
    ACK = 0x100
    START_SYNC = 0x180
    START_ASYNC = 0x200
    STOP = 0x280
    ZERO_OFFSETS = 0x300
    SET_FILTER = 0x380
    GET_STATE = 0x400
    GET_FS_FORCES = 0x480
    GET_FS_MOMENTS = 0x500
    RESET = 0x580
    FORCES = 0x600
    MOMENTS = 0x680
    BOOTUP = 0x700
    GRIPPER_PWM = 0x780  # optional gripper channel of the firmware; not part of the JR3 bridge


INPUT_OPS = (
    Op.START_SYNC,
    Op.START_ASYNC,
    Op.STOP,
    Op.ZERO_OFFSETS,
    Op.SET_FILTER,
    Op.GET_STATE,
    Op.GET_FS_FORCES,
    Op.GET_FS_MOMENTS,
    Op.RESET,
)
"""The node-addressed commands the bridge acts on (SYNC is 0x080, not node-addressed)."""
OUTPUT_OPS = (Op.ACK, Op.FORCES, Op.MOMENTS, Op.BOOTUP)


class State(IntEnum):
    """The acknowledge's state byte."""

    READY = 0x00
    NOT_INITIALISED = 0x01


# --- ids --------------------------------------------------------------------------------
def check_node_id(node_id: int) -> int:
    if not 1 <= int(node_id) <= 127:
        raise ValueError(f"JR3 bridge node ID must be 1..127, got {node_id}")
    return int(node_id)


def cob_id(op: int, node_id: int) -> int:
    """The CAN-ID of an op code for a node (SYNC: always 0x080)."""
    if op == Op.SYNC:
        return SYNC_ID
    return (int(op) & OP_MASK) | check_node_id(node_id)


def split_id(can_id: int) -> tuple[int, int]:
    """(op code, node ID) of a CAN-ID."""
    return can_id & OP_MASK, can_id & NODE_ID_MASK


# --- command payloads ---------------------------------------------------------------------
def cutoff_to_raw(cutoff_hz: float) -> int:
    """A cut-off frequency [Hz] as the uint16 in 0.01 Hz the bridge takes (0 = unfiltered)."""
    raw = round(cutoff_hz / CUTOFF_UNIT_HZ)
    if not 0 <= raw <= 0xFFFF:
        raise ValueError(f"cut-off {cutoff_hz} Hz outside 0..655.35 Hz")
    return raw


def parse_cutoff(data: bytes, offset: int = 0) -> int:
    """The firmware's parseCutOffFrequency: uint16 at ``offset`` if the frame holds it, else 0."""
    if len(data) >= offset + 2:
        return struct.unpack_from("<H", data, offset)[0]
    return 0


def parse_period(data: bytes, offset: int = 2) -> int:
    """The firmware's parseAsyncPeriod: uint32 [us] at ``offset`` if the frame holds it, else 0."""
    if len(data) >= offset + 4:
        return struct.unpack_from("<I", data, offset)[0]
    return 0


def encode_start_sync(cutoff_hz: float = 0.0) -> bytes:
    return struct.pack("<H", cutoff_to_raw(cutoff_hz))


def encode_set_filter(cutoff_hz: float = 0.0) -> bytes:
    return struct.pack("<H", cutoff_to_raw(cutoff_hz))


def encode_start_async(cutoff_hz: float, period_us: int) -> bytes:
    if not 0 <= int(period_us) <= 0xFFFFFFFF:
        raise ValueError(f"period {period_us} us outside uint32")
    return struct.pack("<HI", cutoff_to_raw(cutoff_hz), int(period_us))


def smoothing_factor(cutoff_raw: int, sample_period_s: float = SAMPLE_PERIOD_US * 1e-6) -> float:
    """The bridge EMA's alpha = Ts / (Ts + 1/(2 pi fc)) for a cut-off in 0.01 Hz (0: 1.0)."""
    if cutoff_raw == 0:
        return 1.0
    fc = cutoff_raw * CUTOFF_UNIT_HZ
    return sample_period_s / (sample_period_s + 1.0 / (2.0 * math.pi * fc))


# --- replies ------------------------------------------------------------------------------
def encode_ack(state: int, full_scales: Sequence[int] | None = None) -> bytes:
    """1-byte acknowledge, or 7 bytes with three uint16 full scales (N or dN.m)."""
    if full_scales is None:
        return bytes((int(state),))
    values = [int(v) for v in full_scales]
    if len(values) != 3 or not all(0 <= v <= 0xFFFF for v in values):
        raise ValueError(f"three uint16 full scales expected, got {full_scales}")
    return struct.pack("<B3H", int(state), *values)


def decode_ack(data: bytes) -> tuple[State, tuple[int, int, int] | None]:
    """(state, full scales or None) of an acknowledge."""
    if len(data) < 1:
        raise ValueError("an acknowledge has at least the state byte")
    state = State(data[0])
    if len(data) >= 7:
        return state, struct.unpack_from("<3H", data, 1)
    return state, None


def saturate(counts: float) -> int:
    """Round to the nearest count and saturate at int16 (what the bridge puts on the wire)."""
    value = math.floor(counts + 0.5)
    return COUNTS_MIN if value < COUNTS_MIN else COUNTS_MAX if value > COUNTS_MAX else value


def encode_data(counts: Sequence[float], counter: int) -> bytes:
    """A force or moment frame: three int16 counts (rounded, saturated) and the uint16 counter."""
    a, b, c = (saturate(v) for v in counts)
    return struct.pack("<3hH", a, b, c, int(counter) & 0xFFFF)


def decode_data(data: bytes) -> tuple[tuple[int, int, int], int]:
    """((x, y, z) counts, frame counter) of a force or moment frame."""
    *values, counter = struct.unpack("<3hH", bytes(data))
    return tuple(values), counter


def force_scale_n(full_scale_n: float) -> float:
    """N per count for a force full scale [N]."""
    return full_scale_n / FULL_SCALE_COUNTS


def moment_scale_nm(full_scale_dnm: float) -> float:
    """N.m per count for a moment full scale [dN.m]."""
    return full_scale_dnm * MOMENT_FS_UNIT_NM / FULL_SCALE_COUNTS


def counts_to_si(
    counts: Sequence[float], full_scales_n: Sequence[float], full_scales_dnm: Sequence[float]
) -> list[float]:
    """Six counts (Fx..Mz) to N and N.m, with the integer full scales (N, dN.m)."""
    scales = [force_scale_n(f) for f in full_scales_n] + [
        moment_scale_nm(m) for m in full_scales_dnm
    ]
    return [c * s for c, s in zip(counts, scales)]


# --- the DBC file ---------------------------------------------------------------------------
HOST, BRIDGE = "HOST", "JR3_BRIDGE"

CUTOFF_COMMENT = "Low-pass cut-off in 0.01 Hz, 0 = unfiltered; absent (short frame) = 0."
COUNTER_COMMENT = (
    "Counts force+moment pairs sent since power-on (uint16, wraps); a gap means lost frames."
)
FULL_SCALE_COMMENT = "Only in 7-byte acknowledges: full scale in N (forces) or dN.m (moments)."


def _num(x: float) -> str:
    """Shortest exact text of a number (integers without a decimal point)."""
    if float(x).is_integer():
        return str(int(x))
    return repr(float(x))


def _signal(
    name: str,
    start: int,
    length: int,
    signed: bool,
    scale: float,
    lo: float,
    hi: float,
    unit: str,
    receiver: str,
    comment: str,
) -> tuple[str, str, str]:
    """(name, SG_ line, comment) of a little-endian signal."""
    sign = "-" if signed else "+"
    line = (
        f" SG_ {name} : {start}|{length}@1{sign} ({_num(scale)},0) "
        f'[{_num(lo)}|{_num(hi)}] "{unit}" {receiver}'
    )
    return name, line, comment


def _cutoff_signal() -> tuple[str, str, str]:
    return _signal("cutoff", 0, 16, False, CUTOFF_UNIT_HZ, 0, 655.35, "Hz", BRIDGE, CUTOFF_COMMENT)


def dbc_text(
    node_id: int = DEFAULT_NODE_ID,
    full_scales_n: Sequence[int] = DEFAULT_FULL_SCALES_N,
    full_scales_dnm: Sequence[int] = DEFAULT_FULL_SCALES_DNM,
) -> str:
    """The DBC description of one bridge at ``node_id`` (deterministic text).

    The data signals' scales are ``fs / 16384`` for the full scales given (N, dN.m)."""
    check_node_id(node_id)
    #: (frame id, name, DLC, sender, signals, comment)
    messages: list[tuple[int, str, int, str, list[tuple[str, str, str]], str]] = []

    def message(op: Op, name: str, dlc: int, sender: str, signals: list, comment: str) -> None:
        messages.append((cob_id(op, node_id), name, dlc, sender, signals, comment))

    message(
        Op.SYNC,
        "sync",
        0,
        HOST,
        [],
        "CANopen SYNC (exactly 0x080, not offset by the node ID, any length). A bridge "
        "started in sync mode answers with one force_data and one moment_data frame.",
    )
    message(
        Op.START_SYNC,
        "start_sync",
        2,
        HOST,
        [_cutoff_signal()],
        "Start streaming on SYNC; also zeroes the offsets. Acknowledged.",
    )
    message(
        Op.START_ASYNC,
        "start_async",
        6,
        HOST,
        [
            _cutoff_signal(),
            _signal(
                "period",
                16,
                32,
                False,
                1,
                0,
                4294967295,
                "us",
                BRIDGE,
                "Streaming period in us; absent (frame shorter than 6 bytes) = 0.",
            ),
        ],
        "Start streaming every period us of device time (first pair at once); also zeroes "
        "the offsets. Acknowledged.",
    )
    message(Op.STOP, "stop", 0, HOST, [], "Stop streaming. Acknowledged.")
    message(
        Op.ZERO_OFFSETS,
        "zero_offsets",
        0,
        HOST,
        [],
        "Offsets := the next decoupled sample. Acknowledged.",
    )
    message(
        Op.SET_FILTER,
        "set_filter",
        2,
        HOST,
        [_cutoff_signal()],
        "Set the cut-off of the first-order low-pass (EMA). Acknowledged.",
    )
    message(Op.GET_STATE, "get_state", 0, HOST, [], "Acknowledged with the state byte.")
    message(
        Op.GET_FS_FORCES,
        "get_fs_forces",
        0,
        HOST,
        [],
        "Acknowledged with 7 bytes: state, Fx, Fy, Fz full scales in N.",
    )
    message(
        Op.GET_FS_MOMENTS,
        "get_fs_moments",
        0,
        HOST,
        [],
        "Acknowledged with 7 bytes: state, Mx, My, Mz full scales in dN.m (0.1 N.m).",
    )
    message(
        Op.RESET,
        "reset",
        0,
        HOST,
        [],
        "Re-initialise the sensor (stops streaming); acknowledged once done.",
    )
    message(
        Op.ACK,
        "acknowledge",
        7,
        BRIDGE,
        [
            _signal(
                "state", 0, 8, False, 1, 0, 1, "", HOST, "0x00 sensor ready, 0x01 not initialised."
            )
        ]
        + [
            _signal(
                f"full_scale_{axis}",
                8 + 16 * i,
                16,
                False,
                1,
                0,
                65535,
                "",
                HOST,
                FULL_SCALE_COMMENT,
            )
            for i, axis in enumerate("xyz")
        ],
        "Reply to every command but SYNC. Plain acknowledges are 1 byte (state only; "
        "decode with allow_truncated); after get_fs_forces / get_fs_moments 7 bytes: "
        "state and three full scales.",
    )
    for op, name, axes, unit, scales, fs_ints, fs_unit, what in (
        (
            Op.FORCES,
            "force_data",
            ("Fx", "Fy", "Fz"),
            "N",
            [force_scale_n(f) for f in full_scales_n],
            full_scales_n,
            "N",
            "forces",
        ),
        (
            Op.MOMENTS,
            "moment_data",
            ("Mx", "My", "Mz"),
            "N.m",
            [moment_scale_nm(m) for m in full_scales_dnm],
            full_scales_dnm,
            "dN.m",
            "moments",
        ),
    ):
        signals = [
            _signal(
                axis,
                16 * i,
                16,
                True,
                scale,
                COUNTS_MIN * scale,
                COUNTS_MAX * scale,
                unit,
                HOST,
                f"{axis} [{unit}] = counts * scale (16384 counts = full scale); "
                "filtered, offsets removed.",
            )
            for i, (axis, scale) in enumerate(zip(axes, scales))
        ]
        signals.append(
            _signal("frame_counter", 48, 16, False, 1, 0, 65535, "", HOST, COUNTER_COMMENT)
        )
        fs_text = ", ".join(_num(f) for f in fs_ints)
        message(
            op,
            name,
            8,
            BRIDGE,
            signals,
            f"Filtered, offset-free {what} in JR3 counts (16384 = full scale, int16 "
            f"saturated). The scales assume the full scales {fs_text} {fs_unit} (the "
            "defaults); a driver uses the full scales it reads.",
        )
    message(
        Op.BOOTUP,
        "bootup",
        0,
        BRIDGE,
        [],
        "Sent once, with no data, when the power-on initialisation of the sensor is done.",
    )

    out = [
        'VERSION ""',
        "",
        "NS_ :",
        "    CM_",
        "    BA_DEF_",
        "    BA_",
        "    VAL_",
        "",
        "BS_:",
        "",
        f"BU_: {HOST} {BRIDGE}",
        "",
    ]
    for can_id, name, dlc, sender, signals, _comment in messages:
        out.append(f"BO_ {can_id} {name}: {dlc} {sender}")
        out += [line for _name, line, _c in signals]
        out.append("")
    out.append(
        f'CM_ "JR3-to-CAN bridge dialect (roboticslab-uc3m/jr3-mbed-firmware-can), node '
        f'ID 0x{node_id:02X}. Generated by python -m hil.protocols.jr3_can.";'
    )
    out.append(f'CM_ BU_ {HOST} "The host (master) node.";')
    out.append(f'CM_ BU_ {BRIDGE} "The Mbed JR3 bridge at node ID 0x{node_id:02X}.";')
    for can_id, _name, _dlc, _sender, signals, comment in messages:
        out.append(f'CM_ BO_ {can_id} "{comment}";')
        out += [f'CM_ SG_ {can_id} {name} "{text}";' for name, _line, text in signals]
    out += ['BA_DEF_  "BusType" STRING ;', 'BA_DEF_DEF_  "BusType" "CAN";', 'BA_ "BusType" "CAN";']
    out.append(f'VAL_ {cob_id(Op.ACK, node_id)} state 0 "ready" 1 "not_initialised" ;')
    out.append("")
    return "\n".join(out)


class FrameDescriber:
    """One line of meaning per frame of a JR3 bridge node, decoded with its DBC by cantools
    (for ``hil dump`` and replay reports: these IDs would read as SDO in CANopen terms)."""

    def __init__(self, node_id: int = DEFAULT_NODE_ID):
        import cantools  # the DBC's reader; only needed when a JR3 bus is decoded

        self.node_id = check_node_id(node_id)
        self.db = cantools.database.load_string(dbc_text(self.node_id), database_format="dbc")

    def describe(self, can_id: int, data: bytes) -> str:
        op, node = split_id(can_id)
        try:
            message = self.db.get_message_by_frame_id(can_id)
        except KeyError:
            return f"JR3 node 0x{node:02X}: op code 0x{op:03X} (ignored by the bridge)"
        if not message.signals:
            return f"JR3 {message.name}"
        try:
            values = message.decode(bytes(data), decode_choices=True, allow_truncated=True)
        except Exception as err:  # a malformed frame is reported, not raised
            return f"JR3 {message.name} (undecodable: {err})"
        parts = []
        for signal in message.signals:
            if signal.name in values:
                value = values[signal.name]
                unit = f" {signal.unit}" if signal.unit else ""
                text = f"{value:.4g}" if isinstance(value, float) else str(value)
                parts.append(f"{signal.name}={text}{unit}")
        return f"JR3 {message.name}: " + ", ".join(parts)


def dbc_path(kind: str = KIND) -> Path:
    """Where the DBC file of a device kind lives (installed with the package)."""
    return DBC_DIR / f"{kind}.dbc"


def main() -> None:
    """Regenerate ``hil/protocols/dbc/jr3_bridge.dbc`` (node 0x20, default full scales)."""
    path = dbc_path()
    path.parent.mkdir(exist_ok=True)
    path.write_text(dbc_text())
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
