"""CANopen Safety SRDOs (EN 50325-5 / CiA 304): pair encoding, signature, timing.

A Safety Relevant Data Object is sent twice: the data on an odd COB-ID and its
bit-wise inverted copy on the next (even) COB-ID.  The consumer accepts the
pair only if the copy arrives within the SRVT after the normal frame and is
the exact inverse, and it must get such a pair at least every SCT; anything
else, or a Global Fail-safe Command (GFC, CAN-ID 0x001, no data), sends it to
the safe state, which is latched until the application resets it.

Object dictionary (CiA 304 "SRDO communication / mapping parameter"):

    0x1301 + n-1   SRDO n communication parameter (n = 1..64)
                   sub 1 information direction  UNSIGNED8   0 invalid, 1 tx, 2 rx
                   sub 2 refresh time (tx) / SCT (rx), ms  UNSIGNED16
                   sub 3 SRVT, ms                UNSIGNED8
                   sub 4 transmission type       UNSIGNED8   always 254
                   sub 5 COB-ID 1 (normal)       UNSIGNED32
                   sub 6 COB-ID 2 (inverted)     UNSIGNED32
    0x1381 + n-1   SRDO n mapping: sub 0 count (even), then normal / inverted
                   entries alternating (sub 1 normal obj 1, sub 2 inverted
                   obj 1, ...), each UNSIGNED32 index<<16 | sub<<8 | bits
    0x13FE         configuration valid, 0xA5 = valid
    0x13FF         sub n = CRC signature of SRDO n (UNSIGNED16)

Default COB-IDs.  Only SRDO 1 has node-ID based defaults: 0x0FF + 2*id
(normal) and 0x100 + 2*id (inverted) for node-ID 1..64, i.e. 0x101/0x102 for
node 1 up to 0x17F/0x180 for node 64, which fills the SRDO range 0x101..0x180.
SRDO 2..64 have no default (they are disabled, direction 0, until configured);
`default_cob_ids` raises for them.  Source: I had no copy of the CiA 304 text;
this follows CANopenNode's 304/CO_SRDO.c + CANopen.c, which pass the default
0x0FF (+2*node-ID) to SRDO 1 only and 0 to all others, and restrict defaults
to node-ID <= 64.

Signature (0x13FF).  CRC-16-CCITT as `hil.protocols.crc.crc16_ccitt`
(poly 0x1021, init 0, no reflection, no final XOR) over this byte stream, all
multi-byte values little-endian (CANopen byte order):

    1301h sub 1  direction       1 byte
    1301h sub 2  SCT/refresh ms  2 bytes
    1301h sub 3  SRVT ms         1 byte
    1301h sub 5  COB-ID 1        4 bytes   (the effective value, node-ID added)
    1301h sub 6  COB-ID 2        4 bytes
    1381h sub 0  entry count N   1 byte
    then for i = 1..N:  i (1 byte, the sub-index)  entry i (4 bytes)

Sub 4 (transmission type) is NOT part of the stream; it can only be 254, so
`srdo_signature` rejects any other value instead of ignoring it.  Source:
again not the standard's text but CANopenNode's 304/CO_SRDO.c (CO_SRDO_config,
2024 version), which builds exactly this stream with its crc16_ccitt seeded
0 ("zero for xmodem"); that CRC is the same function as ours, so the CRC
variant matches.  Whether CiA 304 itself says
"effective COB-ID" is unverified: the older CANopenNode release fed the
default COB-ID with node-ID added once, not twice, so signatures of the two
releases differ for default COB-IDs — treat the effective-COB-ID convention as
the one assumption here.

Time is integer microseconds supplied by the caller; nothing reads a clock.
Imports nothing of the project outside hil.protocols.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence

from hil.protocols.crc import crc16_ccitt

GFC_ID = 0x001  # Global fail-safe command: this CAN-ID, DLC 0

COMM_PARAM_INDEX = 0x1301  # SRDO 1; SRDO n at 0x1300 + n
MAPPING_INDEX = 0x1381  # SRDO 1; SRDO n at 0x1380 + n
CONFIG_VALID_INDEX = 0x13FE
CONFIG_VALID = 0xA5
SIGNATURE_INDEX = 0x13FF
MAX_SRDOS = 64

DIRECTION_INVALID = 0
DIRECTION_TX = 1  # producer
DIRECTION_RX = 2  # consumer
TRANSMISSION_TYPE = 254

COB_ID_MIN = 0x101  # SRDO COB-ID range: normal odd, inverted = normal + 1
COB_ID_MAX = 0x180
DEFAULT_COB_ID_BASE = 0x0FF  # SRDO 1 normal = base + 2*node-ID
MAX_DEFAULT_NODE_ID = 64

# comm_params keys by name, with the OD sub-index each one stands for
COMM_PARAM_SUBS = {
    "direction": 1,
    "cycle_time_ms": 2,  # refresh time (producer) / SCT (consumer)
    "srvt_ms": 3,
    "transmission_type": 4,
    "cob_id_1": 5,
    "cob_id_2": 6,
}


def comm_param_index(srdo_number: int) -> int:
    """OD index of SRDO n's communication parameter (0x1301 + n-1)."""
    _check_srdo_number(srdo_number)
    return COMM_PARAM_INDEX + srdo_number - 1


def mapping_index(srdo_number: int) -> int:
    """OD index of SRDO n's mapping parameter (0x1381 + n-1)."""
    _check_srdo_number(srdo_number)
    return MAPPING_INDEX + srdo_number - 1


def _check_srdo_number(srdo_number: int) -> None:
    if not 1 <= srdo_number <= MAX_SRDOS:
        raise ValueError(f"SRDO number {srdo_number} outside 1..{MAX_SRDOS}")


def default_cob_ids(srdo_number: int, node_id: int) -> tuple[int, int]:
    """(normal, inverted) default COB-IDs; defined only for SRDO 1, node-ID 1..64."""
    _check_srdo_number(srdo_number)
    if srdo_number != 1:
        raise ValueError(f"SRDO {srdo_number} has no default COB-ID (only SRDO 1 does)")
    if not 1 <= node_id <= MAX_DEFAULT_NODE_ID:
        raise ValueError(f"node-ID {node_id} has no default SRDO COB-ID (1..{MAX_DEFAULT_NODE_ID})")
    normal = DEFAULT_COB_ID_BASE + 2 * node_id
    return normal, normal + 1


def is_gfc(can_id: int, data: bytes) -> bool:
    """A GFC is CAN-ID 0x001 with no data; 0x001 with data is something else."""
    return can_id == GFC_ID and len(data) == 0


#: byte -> its bitwise NOT, for ``bytes.translate`` (one C call per payload; a payload is
#: inverted by every producer and checked by every consumer on each refresh)
_NOT = bytes(b ^ 0xFF for b in range(256))


def encode_pair(data: bytes) -> tuple[bytes, bytes]:
    """(normal, inverted) payloads: the inverted copy is the bitwise NOT of every byte."""
    normal = bytes(data)
    return normal, normal.translate(_NOT)


def check_pair(normal: bytes, inverted: bytes) -> bool:
    """True if `inverted` is exactly the bitwise NOT of `normal`, same length."""
    return len(normal) == len(inverted) and bytes(normal).translate(_NOT) == inverted


def encode_pair_reference(data: bytes) -> tuple[bytes, bytes]:
    """:func:`encode_pair` byte by byte (the form before ``translate``; tests compare)."""
    normal = bytes(data)
    return normal, bytes(b ^ 0xFF for b in normal)


def check_pair_reference(normal: bytes, inverted: bytes) -> bool:
    """:func:`check_pair` byte by byte (the form before ``translate``; tests compare)."""
    return len(normal) == len(inverted) and all((a ^ b) == 0xFF for a, b in zip(normal, inverted))


def _comm_value(comm_params: Mapping, name: str):
    sub = COMM_PARAM_SUBS[name]
    if name in comm_params:
        return comm_params[name]
    if sub in comm_params:
        return comm_params[sub]
    return None


def _uint(value, name: str, n_bytes: int) -> bytes:
    if value is None:
        raise ValueError(f"SRDO communication parameter {name!r} missing")
    value = int(value)
    if not 0 <= value < 1 << (8 * n_bytes):
        raise ValueError(f"{name} = {value} does not fit UNSIGNED{8 * n_bytes}")
    return value.to_bytes(n_bytes, "little")


def signature_bytes(comm_params: Mapping, mapping: Sequence[int]) -> bytes:
    """The exact byte stream the 0x13FF signature covers (see module docstring).

    `comm_params` keys are the names in COMM_PARAM_SUBS or the sub-indices
    1..6; `mapping` is the list of 0x1381 entries sub 1..N (N = len, even).
    """
    tx_type = _comm_value(comm_params, "transmission_type")
    if tx_type is not None and int(tx_type) != TRANSMISSION_TYPE:
        raise ValueError(f"transmission type {tx_type} invalid, SRDOs use {TRANSMISSION_TYPE}")
    if len(mapping) % 2:
        raise ValueError("SRDO mapping needs normal/inverted pairs: even entry count")
    stream = bytearray()
    stream += _uint(_comm_value(comm_params, "direction"), "direction", 1)
    stream += _uint(_comm_value(comm_params, "cycle_time_ms"), "cycle_time_ms", 2)
    stream += _uint(_comm_value(comm_params, "srvt_ms"), "srvt_ms", 1)
    stream += _uint(_comm_value(comm_params, "cob_id_1"), "cob_id_1", 4)
    stream += _uint(_comm_value(comm_params, "cob_id_2"), "cob_id_2", 4)
    stream += _uint(len(mapping), "mapping count", 1)
    for sub, entry in enumerate(mapping, start=1):
        stream.append(sub)
        stream += _uint(entry, f"mapping sub {sub}", 4)
    return bytes(stream)


def srdo_signature(comm_params: Mapping, mapping: Sequence[int]) -> int:
    """CRC-16-CCITT (init 0) over `signature_bytes`: the value 0x13FF sub n must hold."""
    return crc16_ccitt(signature_bytes(comm_params, mapping))


class SrdoEmcy(enum.IntEnum):
    """EMCY codes of the SRDO layer (CiA 304 leaves them to the device; ours).

    0x6300 is CiA 301's "data set" error: the SRDO configuration is not valid
    (info byte 0 = the SRDO number whose signature 0x13FF does not match, or 0
    when 0x13FE is not 0xA5), so the node refuses NMT start. The 0xFF4x codes
    are a consumer entering its safe state (info byte 0 = SRDO number).
    """

    CONFIGURATION_INVALID = 0x6300
    SCT_EXPIRED = 0xFF40
    SRVT_EXCEEDED = 0xFF41
    INVERSE_MISMATCH = 0xFF42
    WRONG_LENGTH = 0xFF43
    GFC = 0xFF44
    SEQUENCE = 0xFF45  # inverted frame without its normal, or a second normal


# Consumer monitor reason codes
REASON_NOT_STARTED = "not_started"  # no valid pair yet since start/reset (not a fault)
REASON_OK = "ok"  # last pair valid, deadlines met
REASON_SCT_EXPIRED = "sct_expired"  # no valid pair completed within SCT
REASON_SRVT_EXCEEDED = "srvt_exceeded"  # inverted copy later than SRVT after the normal
REASON_INVERSE_MISMATCH = "inverse_mismatch"  # copy is not the exact bitwise inverse
REASON_WRONG_LENGTH = "wrong_length"  # normal or inverted frame not `length` bytes
REASON_GFC = "gfc"  # global fail-safe command received
REASON_UNEXPECTED_INVERTED = "unexpected_inverted"  # inverted frame with no normal pending
REASON_DUPLICATE_NORMAL = "duplicate_normal"  # second normal before the inverse of the first
FAULT_REASONS = frozenset(
    {
        REASON_SCT_EXPIRED,
        REASON_SRVT_EXCEEDED,
        REASON_INVERSE_MISMATCH,
        REASON_WRONG_LENGTH,
        REASON_GFC,
        REASON_UNEXPECTED_INVERTED,
        REASON_DUPLICATE_NORMAL,
    }
)


#: the EMCY code a consumer sends when it enters its safe state for a reason
SAFE_STATE_EMCY = {
    "sct_expired": SrdoEmcy.SCT_EXPIRED,
    "srvt_exceeded": SrdoEmcy.SRVT_EXCEEDED,
    "inverse_mismatch": SrdoEmcy.INVERSE_MISMATCH,
    "wrong_length": SrdoEmcy.WRONG_LENGTH,
    "gfc": SrdoEmcy.GFC,
    "unexpected_inverted": SrdoEmcy.SEQUENCE,
    "duplicate_normal": SrdoEmcy.SEQUENCE,
}


class SrdoConsumerMonitor:
    """Validity and timing supervision of one consumed SRDO (pure state machine).

    Deadlines for frames are inclusive: a pair whose inverted frame arrives
    exactly SCT after the previous valid pair (or after start/reset), or
    exactly SRVT after its normal frame, is in time; one microsecond later is
    a fault. A timer check (`poll`) at exactly the SCT deadline with no pair
    completed is the safe state (the SCT has fully elapsed).
    The SCT runs from pair completion (the inverted frame) to pair completion.
    Every call first applies the deadlines up to its `t_us`, so a late frame
    is judged late even if `poll` was never called in between.

    Out-of-order frames are faults, not resynchronisation points: an inverted
    frame with no normal pending ("unexpected_inverted") or a second normal
    before the first one's inverse ("duplicate_normal") means a lost or
    duplicated frame, and the consumer cannot tell which copy is right.

    The safe state is latched: later frames are ignored (not counted) until
    `reset(t_us)`, which restarts the SCT from `t_us` and forgets the data.
    `data` is None until the first valid pair; treat None as "use safe values".
    """

    def __init__(self, sct_us: int, srvt_us: int, length: int, start_us: int = 0) -> None:
        if sct_us <= 0 or srvt_us <= 0:
            raise ValueError("SCT and SRVT must be positive")
        if not 1 <= length <= 8:
            raise ValueError(f"SRDO length {length} outside 1..8 bytes (classic CAN)")
        self.sct_us = int(sct_us)
        self.srvt_us = int(srvt_us)
        self.length = int(length)
        self.reset(start_us)

    def reset(self, t_us: int) -> None:
        """Leave the safe state; the SCT starts again at `t_us`."""
        self.safe_state = False
        self.reason = REASON_NOT_STARTED
        self.data: bytes | None = None
        self.valid_pairs = 0
        self.safe_since_us: int | None = None
        self._now_us = int(t_us)
        self._cycle_start_us = int(t_us)  # last valid pair completion, or start/reset
        self._pending: tuple[int, bytes] | None = None  # (t_us, data) of a normal frame

    def _advance(self, t_us: int) -> None:
        if t_us < self._now_us:
            raise ValueError(f"time went backwards: {t_us} < {self._now_us} us")
        self._now_us = t_us

    def _enter_safe(self, t_us: int, reason: str) -> None:
        self.safe_state = True
        self.reason = reason
        self.safe_since_us = t_us
        self._pending = None

    def poll(self, t_us: int, timer: bool = True) -> None:
        """Apply the SCT and SRVT deadlines at `t_us`; the earliest missed one is the reason.

        As a timer check (the default) the SCT has expired once it has fully elapsed
        (t >= deadline: CANopenNode's ``cycleTimer >= SCT``); frames handled at the
        same instant are checked first (`on_frame` calls this with ``timer=False``,
        which only faults after the deadline), so a pair completing exactly at the
        deadline is in time if it is handled before the timer.
        """
        if t_us < self._now_us:  # _advance, written out: every drive polls at every step
            self._advance(t_us)  # raises
        self._now_us = t_us
        if self.safe_state:
            return
        missed = []
        sct_deadline_us = self._cycle_start_us + self.sct_us
        if t_us > sct_deadline_us or (timer and t_us == sct_deadline_us):
            missed.append((sct_deadline_us, REASON_SCT_EXPIRED))
        if self._pending is not None:
            srvt_deadline_us = self._pending[0] + self.srvt_us
            if t_us > srvt_deadline_us:
                missed.append((srvt_deadline_us, REASON_SRVT_EXCEEDED))
        if missed:
            self._enter_safe(t_us, min(missed)[1])

    def on_gfc(self, t_us: int) -> None:
        """GFC: safe state at once, whatever the SRDO stream looks like."""
        self.poll(t_us)
        if not self.safe_state:
            self._enter_safe(t_us, REASON_GFC)

    def on_frame(self, t_us: int, normal: bool, data: bytes) -> None:
        """One received SRDO frame: `normal` True for COB-ID 1, False for the inverted COB-ID 2."""
        self.poll(t_us, timer=False)
        if self.safe_state:
            return
        data = bytes(data)
        if len(data) != self.length:
            self._enter_safe(t_us, REASON_WRONG_LENGTH)
        elif normal:
            if self._pending is not None:
                self._enter_safe(t_us, REASON_DUPLICATE_NORMAL)
            else:
                self._pending = (t_us, data)
        elif self._pending is None:
            self._enter_safe(t_us, REASON_UNEXPECTED_INVERTED)
        elif not check_pair(self._pending[1], data):
            self._enter_safe(t_us, REASON_INVERSE_MISMATCH)
        else:
            self.data = self._pending[1]
            self._pending = None
            self.valid_pairs += 1
            self._cycle_start_us = t_us
            self.reason = REASON_OK


class SrdoProducerSchedule:
    """When to send the next SRDO pair: on the grid start + k*refresh.

    Exact: on a clock stepping in divisors of the refresh time the pair goes
    out on every grid point.  No catch-up: after `sent(t)` the next due time
    is the first grid point strictly after `t`, so cycles missed while the
    sender was late are dropped rather than sent back-to-back (a burst would
    not help the consumer's SCT and would load the bus).  Send the inverted
    frame right after the normal one; its SRVT is the consumer's business.
    """

    def __init__(self, refresh_us: int, start_us: int = 0) -> None:
        if refresh_us <= 0:
            raise ValueError("refresh time must be positive")
        self.refresh_us = int(refresh_us)
        self.start_us = int(start_us)
        self.next_due_us = self.start_us

    def due(self, t_us: int) -> bool:
        """True once the next grid point has been reached and not yet served."""
        return t_us >= self.next_due_us

    def sent(self, t_us: int) -> None:
        """The pair went out at `t_us`: next due is the first grid point after it."""
        if t_us < self.start_us:
            self.next_due_us = self.start_us
            return
        k = (t_us - self.start_us) // self.refresh_us + 1
        self.next_due_us = self.start_us + k * self.refresh_us
