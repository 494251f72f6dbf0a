"""CiA 301 (CANopen application layer) vocabulary shared by devices and drivers.

Function codes and COB-IDs of the pre-defined connection set (CiA 301 §7.3.3),
NMT commands and states (§7.3.2), SDO command specifiers (§7.2.4.3) and abort
codes (§7.2.4.3.17), EMCY error codes (§7.2.7.1) and the CANopen data type
numbers (§7.1.6). Constants only: it imports nothing of the project.
"""

from __future__ import annotations

import enum
import struct

# --- pre-defined connection set (function code << 7 | node ID) --------------
NMT_ID = 0x000
GFC_ID = 0x001  # CANopen Safety global fail-safe command (EN 50325-5)
SYNC_ID = 0x080
EMCY_BASE = 0x080
TIME_ID = 0x100
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580  # server -> client
SDO_RX_BASE = 0x600  # client -> server
HEARTBEAT_BASE = 0x700

COB_ID_INVALID = 0x8000_0000  # bit 31 of a PDO/EMCY COB-ID: object not valid
COB_ID_NO_RTR = 0x4000_0000  # bit 30 of a PDO COB-ID: no RTR allowed
COB_ID_EXTENDED = 0x2000_0000  # bit 29: 29-bit identifier
#: 0x1006, µs: the cycle the master runs (written at configuration); 0 = not configured
COMMUNICATION_CYCLE_PERIOD = 0x1006


class NmtCommand(enum.IntEnum):
    """NMT command specifiers (byte 0 of the 0x000 frame)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """NMT states as the heartbeat frame encodes them."""

    BOOTUP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


# --- SDO command specifiers (top 3 bits of byte 0) --------------------------
class SdoCcs(enum.IntEnum):
    """Client command specifiers (client -> server)."""

    DOWNLOAD_SEGMENT = 0
    INITIATE_DOWNLOAD = 1
    INITIATE_UPLOAD = 2
    UPLOAD_SEGMENT = 3
    ABORT = 4
    BLOCK_UPLOAD = 5
    BLOCK_DOWNLOAD = 6


class SdoScs(enum.IntEnum):
    """Server command specifiers (server -> client)."""

    UPLOAD_SEGMENT = 0
    DOWNLOAD_SEGMENT = 1
    INITIATE_UPLOAD = 2
    INITIATE_DOWNLOAD = 3
    ABORT = 4
    BLOCK_DOWNLOAD = 5
    BLOCK_UPLOAD = 6


class SdoAbort(enum.IntEnum):
    """SDO abort codes, CiA 301 table 22."""

    TOGGLE_BIT_NOT_ALTERNATED = 0x0503_0000
    TIMED_OUT = 0x0504_0000
    INVALID_COMMAND_SPECIFIER = 0x0504_0001
    INVALID_BLOCK_SIZE = 0x0504_0002
    INVALID_SEQUENCE_NUMBER = 0x0504_0003
    CRC_ERROR = 0x0504_0004
    OUT_OF_MEMORY = 0x0504_0005
    UNSUPPORTED_ACCESS = 0x0601_0000
    READ_OF_WRITE_ONLY = 0x0601_0001
    WRITE_OF_READ_ONLY = 0x0601_0002
    OBJECT_DOES_NOT_EXIST = 0x0602_0000
    OBJECT_CANNOT_BE_MAPPED = 0x0604_0041
    PDO_LENGTH_EXCEEDED = 0x0604_0042
    PARAMETER_INCOMPATIBILITY = 0x0604_0043
    INTERNAL_INCOMPATIBILITY = 0x0604_0047
    HARDWARE_ERROR = 0x0606_0000
    LENGTH_MISMATCH = 0x0607_0010
    LENGTH_TOO_HIGH = 0x0607_0012
    LENGTH_TOO_LOW = 0x0607_0013
    SUBINDEX_DOES_NOT_EXIST = 0x0609_0011
    INVALID_VALUE = 0x0609_0030
    VALUE_TOO_HIGH = 0x0609_0031
    VALUE_TOO_LOW = 0x0609_0032
    MAX_LESS_THAN_MIN = 0x0609_0036
    GENERAL_ERROR = 0x0800_0000
    CANNOT_STORE = 0x0800_0020
    CANNOT_STORE_LOCAL_CONTROL = 0x0800_0021
    CANNOT_STORE_DEVICE_STATE = 0x0800_0022
    NO_DATA_AVAILABLE = 0x0800_0024


class SdoAbortError(Exception):
    """Raised inside a device when an SDO access must be answered with an abort."""

    def __init__(self, code: int, detail: str = ""):
        super().__init__(f"SDO abort 0x{code:08X}{': ' + detail if detail else ''}")
        self.code = int(code)


# --- EMCY (CiA 301 §7.2.7.1 table 21, CiA 402 §8.2 error codes) -----------
class EmcyCode(enum.IntEnum):
    """Emergency error codes used by the virtual devices."""

    NO_ERROR = 0x0000
    GENERIC = 0x1000
    CURRENT = 0x2000
    CONTINUOUS_OVER_CURRENT = 0x2310  # device output side (drive power stage)
    VOLTAGE = 0x3000
    TEMPERATURE = 0x4000
    DEVICE_HARDWARE = 0x5000
    SOFTWARE_RESET_WATCHDOG = 0x6010  # CiA 402 refinement of 6xxx: a watchdog expired
    SOFTWARE_INTERNAL = 0x6100
    ADDITIONAL_MODULES = 0x7000
    MONITORING = 0x8000
    HEARTBEAT_ERROR = 0x8130  # life guard / heartbeat error (consumer timeout)
    CAN_OVERRUN = 0x8110
    PROTOCOL_ERROR = 0x8200
    PDO_LENGTH_ERROR = 0x8210  # PDO not processed due to length error
    RPDO_TIMEOUT = 0x8250
    FOLLOWING_ERROR = 0x8611  # CiA 402: position control following error
    SPEED_EXCEEDED = 0x8400  # CiA 402: velocity speed controller
    SOFTWARE_POSITION_LIMIT = 0xFF01  # manufacturer-specific (documented in EDS)
    LOST_STEPS = 0xFF02  # manufacturer-specific: pull-out torque exceeded
    EXTERNAL_ERROR = 0x9000


class ErrorRegisterBit(enum.IntFlag):
    """Error register 0x1001 bits."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


# --- data types (CiA 301 table 44) ------------------------------------------
BOOLEAN = 0x01
INTEGER8 = 0x02
INTEGER16 = 0x03
INTEGER32 = 0x04
UNSIGNED8 = 0x05
UNSIGNED16 = 0x06
UNSIGNED32 = 0x07
REAL32 = 0x08
VISIBLE_STRING = 0x09
OCTET_STRING = 0x0A
DOMAIN = 0x0F
INTEGER64 = 0x15
UNSIGNED64 = 0x1B

#: struct codes of the fixed-size types (little-endian, as on the wire)
STRUCT_CODES: dict[int, str] = {
    BOOLEAN: "?",
    INTEGER8: "b",
    INTEGER16: "h",
    INTEGER32: "i",
    INTEGER64: "q",
    UNSIGNED8: "B",
    UNSIGNED16: "H",
    UNSIGNED32: "I",
    UNSIGNED64: "Q",
    REAL32: "f",
}
VARIABLE_SIZE_TYPES = frozenset({VISIBLE_STRING, OCTET_STRING, DOMAIN})

#: inclusive value ranges of the integer types
INTEGER_RANGES: dict[int, tuple[int, int]] = {
    BOOLEAN: (0, 1),
    INTEGER8: (-(2**7), 2**7 - 1),
    INTEGER16: (-(2**15), 2**15 - 1),
    INTEGER32: (-(2**31), 2**31 - 1),
    INTEGER64: (-(2**63), 2**63 - 1),
    UNSIGNED8: (0, 2**8 - 1),
    UNSIGNED16: (0, 2**16 - 1),
    UNSIGNED32: (0, 2**32 - 1),
    UNSIGNED64: (0, 2**64 - 1),
}


def type_size(data_type: int) -> int | None:
    """Size in bytes of a fixed-size CANopen type, None for variable-size ones."""
    code = STRUCT_CODES.get(data_type)
    return None if code is None else struct.calcsize("<" + code)


def emcy_frame(code: int, error_register: int, manufacturer: bytes = b"") -> bytes:
    """EMCY payload: error code (u16), error register (u8), 5 manufacturer bytes."""
    return struct.pack("<HB", code, error_register) + manufacturer[:5].ljust(5, b"\0")


def heartbeat_frame(state: NmtState) -> bytes:
    """Heartbeat / boot-up payload: the NMT state byte (toggle bit 7 unused)."""
    return bytes((int(state),))
