"""The cell's safety data on the wire: the PLC's command SRDO and the drives' safe-speed SRDO.

Both sides import this: the safety PLC (node 1) produces the command and
consumes the speeds; every drive (BLDC drives 2-3, stepper cards 4-6)
consumes the command and produces its speed. Each is one SRDO (a normal frame
and its bit-inverted copy, ``hil.protocols.srdo``), little-endian:

Command SRDO (PLC SRDO 1, 6 bytes; objects 0x2300 normal / 0x2301 inverted)::

    byte 0     active mode        UNSIGNED8   1..4 = M1..M4
    byte 1     stop request       UNSIGNED8   0 none, 1 OS, 2 ES
    bytes 2-3  speed limit        UNSIGNED16  mm/s per drive axis (0xFFFF = none)
    bytes 4-5  force limit        UNSIGNED16  N (0xFFFF = none)

Safe-speed SRDO (drive SRDO 1, 5 bytes; objects 0x2310 normal / 0x2311 inverted)::

    bytes 0-1  speed              UNSIGNED16  mm/s, the fastest axis of the node,
                                              from the drive's own measurement
    bytes 2-3  limit in force     UNSIGNED16  mm/s the drive enforces (0xFFFF none)
    byte 4     safety state       UNSIGNED8   bit 0 command valid, bit 1 OS halt,
                                              bit 2 ES quick stop, bit 3 clamping,
                                              bit 4 consumer in safe state

The speed limit is per drive axis: on a Cartesian XY stage the tip may move
sqrt(2) times faster than each axis; a cell that must bound the tip speed
sends limit / sqrt(2). The stepper cards convert mm/s with their travel per
revolution (0x2312).

Drive-side EMCY codes (manufacturer-specific, next to 0xFF01/0xFF02):
0xFF03 the host commands more speed than the limit in force (the command is
clamped; info bytes 0-1 = limit mm/s); 0xFF04 a safety stop began (info byte
0 = 1 OS / 2 ES, byte 1 = cause, see ``StopCause``). The SRDO engine's own
codes are in ``hil.protocols.srdo`` (``SrdoEmcy``).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from hil.protocols import cia301 as c
from hil.protocols import srdo
from hil.protocols.eds import Entry, record
from hil.protocols.srdo_od import SrdoDefault, data_object, srdo_objects

SAFETY_COMMAND = 0x2300
SAFETY_COMMAND_INVERTED = 0x2301
SAFE_SPEED = 0x2310
SAFE_SPEED_INVERTED = 0x2311
SAFE_MOTION_CONFIG = 0x2312  # stepper: travel per revolution per axis (mm)
SAFE_MOTION_STATUS = 0x2313  # diagnostics: stop, limit in force, consumer state, reason

NO_LIMIT = 0xFFFF
SPEED_LIMIT_EXCEEDED_EMCY = 0xFF03
SAFETY_STOP_EMCY = 0xFF04
#: statusword bit 15 (manufacturer-specific) of every safe-motion drive: a safety stop
#: (OS halt or ES) is active
SAFETY_STOP_BIT = 1 << 15

COMMAND_LENGTH = 6
SAFE_SPEED_LENGTH = 5

_COMMAND = struct.Struct("<BBHH")
_SPEED = struct.Struct("<HHB")

#: (sub, name, bits) of the command objects 0x2300/0x2301 in SRDO mapping order
COMMAND_FIELDS = (
    (1, "Active mode", 8),
    (2, "Stop request", 8),
    (3, "Speed limit", 16),
    (4, "Force limit", 16),
)
#: (sub, name, bits) of the safe-speed objects 0x2310/0x2311
SAFE_SPEED_FIELDS = ((1, "Speed", 16), (2, "Limit in force", 16), (3, "Safety state", 8))


class Stop(enum.IntEnum):
    NONE = 0
    OS = 1  # operational stop: halt with the profile deceleration, hold, power kept
    ES = 2  # emergency stop: CiA 402 quick stop


class StopCause(enum.IntEnum):
    """Why a drive stops (EMCY 0xFF04 byte 1, 0x2313 sub 4)."""

    NONE = 0
    COMMAND = 1  # the PLC's command SRDO asks for it
    SRDO_SAFE_STATE = 2  # the command SRDO's consumer is in its safe state
    HEARTBEAT_LOST = 3  # the PLC's heartbeat is missing
    NO_COMMAND_YET = 4  # operational, but no valid command pair yet


class StateBit(enum.IntFlag):
    COMMAND_VALID = 0x01
    OS_HALT = 0x02
    ES_QUICK_STOP = 0x04
    CLAMPING = 0x08
    SAFE_STATE = 0x10


@dataclass(frozen=True)
class SafetyCommand:
    mode: int
    stop: Stop
    speed_limit_mm_s: int  # NO_LIMIT = none
    force_limit_n: int

    def pack(self) -> bytes:
        return _COMMAND.pack(self.mode, int(self.stop), self.speed_limit_mm_s, self.force_limit_n)

    @classmethod
    def unpack(cls, data: bytes) -> "SafetyCommand":
        mode, stop, speed, force = _COMMAND.unpack(bytes(data))
        return cls(mode, Stop(stop) if stop in (0, 1, 2) else Stop.ES, speed, force)


@dataclass(frozen=True)
class SafeSpeed:
    speed_mm_s: int
    limit_mm_s: int
    state: int

    def pack(self) -> bytes:
        return _SPEED.pack(self.speed_mm_s, self.limit_mm_s, self.state)

    @classmethod
    def unpack(cls, data: bytes) -> "SafeSpeed":
        return cls(*_SPEED.unpack(bytes(data)))


def speed_field(mm_s: float) -> int:
    """A speed as the UNSIGNED16 field carries it (rounded, saturated)."""
    return max(0, min(NO_LIMIT - 1, round(abs(mm_s))))


def mapping_words(index: int, fields) -> list[int]:
    """SRDO mapping words of one normal/inverted object pair: normal, inverted alternating."""
    words = []
    for sub, _name, bits in fields:
        words.append(index << 16 | sub << 8 | bits)
        words.append((index + 1) << 16 | sub << 8 | bits)
    return words


# --- timing and the drives' dictionary entries ------------------------------------------
PLC_NODE_ID = 1
REFRESH_MS = 10  # producers: one pair every 10 ms (and at once on a change of the command)
SCT_MS = 25  # consumers: a valid pair at least every 25 ms
SRVT_MS = 5  # the inverted copy within 5 ms of the normal frame

COMMAND_SRDO = 2  # the drives consume the PLC's command as their SRDO 2
SAFE_SPEED_SRDO = 1  # and produce their speed as their SRDO 1


def command_mapping() -> tuple[int, ...]:
    return tuple(mapping_words(SAFETY_COMMAND, COMMAND_FIELDS))


def safe_speed_mapping(index: int = SAFE_SPEED) -> tuple[int, ...]:
    return tuple(mapping_words(index, SAFE_SPEED_FIELDS))


def drive_safety_objects(stepper_axes: int = 0) -> list:
    """SRDO and safe-motion objects of a drive (BLDC drive, stepper card with ``stepper_axes``).

    Out of the box both SRDOs are invalid (direction 0): the drive is not part of
    a safety configuration until it is commissioned (``safety_plc_node``).
    """
    normal, inverted = srdo.default_cob_ids(1, PLC_NODE_ID)
    objs = srdo_objects(
        [
            SrdoDefault(
                srdo.DIRECTION_INVALID,
                REFRESH_MS,
                SRVT_MS,
                (0, 0),
                safe_speed_mapping(),
                "safe speed, produced",
            ),
            SrdoDefault(
                srdo.DIRECTION_INVALID,
                SCT_MS,
                SRVT_MS,
                (normal, inverted),
                command_mapping(),
                "safety command of the PLC, consumed",
            ),
        ]
    )
    objs.append(
        data_object(
            SAFETY_COMMAND,
            "Safety command",
            COMMAND_FIELDS,
            "ro",
            "as received from the PLC (hil.protocols.safe_motion)",
        )
    )
    objs.append(
        data_object(SAFETY_COMMAND_INVERTED, "Safety command (inverted)", COMMAND_FIELDS, "ro")
    )
    objs.append(
        data_object(
            SAFE_SPEED,
            "Safe speed",
            SAFE_SPEED_FIELDS,
            "ro",
            "mm/s; state bits: see hil.protocols.safe_motion",
        )
    )
    objs.append(data_object(SAFE_SPEED_INVERTED, "Safe speed (inverted)", SAFE_SPEED_FIELDS, "ro"))
    if stepper_axes:
        objs.append(
            record(
                SAFE_MOTION_CONFIG,
                "Safe motion configuration",
                {
                    n + 1: Entry(
                        f"Travel per revolution axis {n}",
                        c.REAL32,
                        "rw",
                        40.0,
                        0,
                        description="mm of travel per motor revolution (belt pulley, cable spool "
                        "circumference): converts step/s to the mm/s of the "
                        "speed limit and the safe speed",
                    )
                    for n in range(stepper_axes)
                },
            )
        )
    objs.append(
        record(
            SAFE_MOTION_STATUS,
            "Safe motion status",
            {
                1: Entry(
                    "Stop active",
                    c.UNSIGNED8,
                    "ro",
                    0,
                    pdo_mappable=True,
                    description="0 none, 1 OS halt, 2 ES quick stop",
                ),
                2: Entry(
                    "Limit in force",
                    c.UNSIGNED16,
                    "ro",
                    NO_LIMIT,
                    pdo_mappable=True,
                    description="mm/s (0xFFFF none)",
                ),
                3: Entry(
                    "Command consumer state",
                    c.UNSIGNED8,
                    "ro",
                    0,
                    pdo_mappable=True,
                    description="0 off (not commissioned or not operational), 1 waiting for "
                    "the first pair, 2 valid, 3 safe state (latched until the node "
                    "re-enters operational)",
                ),
                4: Entry(
                    "Stop cause",
                    c.UNSIGNED8,
                    "ro",
                    0,
                    description="StopCause: 1 command, 2 SRDO safe state, 3 PLC heartbeat "
                    "lost, 4 no valid command yet",
                ),
                5: Entry(
                    "Safe state reason",
                    c.UNSIGNED16,
                    "ro",
                    0,
                    description="the SRDO EMCY code (0xFF40..0xFF45) or 0x8130 (heartbeat)",
                ),
            },
        )
    )
    return objs
