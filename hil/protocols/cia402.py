"""CiA 402 (drives and motion control) vocabulary shared by devices and drivers.

Controlword/statusword bits and the state decoding masks of CiA 402-2 §8.1,
operation modes (§8.4, object 0x6060), option codes (0x605A, 0x605D,
0x605E), and the object offsets of a multi-axis device, where axis n's
profile objects sit at 0x6000 + 0x800·n (CiA 402-1 §5.1, "logical devices").
"""

from __future__ import annotations

import enum

AXIS_STRIDE = 0x800
MAX_AXES = 8


def axis_index(index: int, axis: int) -> int:
    """The index of a profile object (given as its axis-0 index 0x6xxx) for axis ``axis``."""
    if not 0x6000 <= index < 0x6800:
        raise ValueError(f"0x{index:04X} is not an axis-0 CiA 402 object (0x6000-0x67FF)")
    if not 0 <= axis < MAX_AXES:
        raise ValueError(f"axis {axis} outside 0..{MAX_AXES - 1}")
    return index + AXIS_STRIDE * axis


# --- objects (axis 0 indices) -----------------------------------------------
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
SHUTDOWN_OPTION = 0x605B
DISABLE_OPERATION_OPTION = 0x605C
HALT_OPTION = 0x605D
FAULT_REACTION_OPTION = 0x605E
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_DEMAND = 0x6062
POSITION_ACTUAL = 0x6064
FOLLOWING_ERROR_WINDOW = 0x6065
FOLLOWING_ERROR_TIMEOUT = 0x6066
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072
MAX_CURRENT = 0x6073
MOTOR_RATED_CURRENT = 0x6075
MOTOR_RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
CURRENT_ACTUAL = 0x6078
DC_LINK_VOLTAGE = 0x6079
TARGET_POSITION = 0x607A
HOME_OFFSET = 0x607C
SOFTWARE_POSITION_LIMIT = 0x607D
MAX_PROFILE_VELOCITY = 0x607F
PROFILE_VELOCITY = 0x6081
PROFILE_ACCELERATION = 0x6083
PROFILE_DECELERATION = 0x6084
QUICK_STOP_DECELERATION = 0x6085
MOTION_PROFILE_TYPE = 0x6086
VELOCITY_NOTATION_INDEX = 0x608B
HOMING_METHOD = 0x6098
PROFILE_JERK = 0x60A4
FOLLOWING_ERROR_ACTUAL = 0x60F4
DIGITAL_INPUTS = 0x60FD
TARGET_VELOCITY = 0x60FF
SUPPORTED_DRIVE_MODES = 0x6502
SINGLE_DEVICE_TYPE = 0x67FF

DEVICE_PROFILE = 402
DEVICE_TYPE_SERVO = 0x0002_0000 | DEVICE_PROFILE
DEVICE_TYPE_STEPPER = 0x0004_0000 | DEVICE_PROFILE
DEVICE_TYPE_MULTIPLE = 0x00FF_0000 | DEVICE_PROFILE  # multiple device module


class Controlword(enum.IntFlag):
    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  # active low: 0 requests quick stop
    ENABLE_OPERATION = 1 << 3
    NEW_SET_POINT = 1 << 4  # pp; homing: start homing
    CHANGE_SET_IMMEDIATELY = 1 << 5
    RELATIVE = 1 << 6
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


class Statusword(enum.IntFlag):
    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  # active low: 0 while quick stop is active
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT_ACTIVE = 1 << 11
    SET_POINT_ACKNOWLEDGE = 1 << 12  # pp; homing: homing attained
    FOLLOWING_ERROR = 1 << 13  # pp/csp; homing: homing error


class State(enum.Enum):
    """The power drive system states with their (mask, value) statusword decoding."""

    NOT_READY_TO_SWITCH_ON = (0x4F, 0x00)
    SWITCH_ON_DISABLED = (0x4F, 0x40)
    READY_TO_SWITCH_ON = (0x6F, 0x21)
    SWITCHED_ON = (0x6F, 0x23)
    OPERATION_ENABLED = (0x6F, 0x27)
    QUICK_STOP_ACTIVE = (0x6F, 0x07)
    FAULT_REACTION_ACTIVE = (0x4F, 0x0F)
    FAULT = (0x4F, 0x08)

    @property
    def bits(self) -> int:
        """The state's statusword bits 0-3, 5, 6."""
        return self.value[1]

    @property
    def is_fault(self) -> bool:
        """Fault or fault reaction active: what a master resets with a fault reset."""
        return self in _FAULT_STATES

    @classmethod
    def from_statusword(cls, statusword: int) -> "State":
        """The state a statusword encodes: a lookup of its bits 0-6 (drivers and programs
        decode it every cycle), built from :meth:`from_statusword_reference`."""
        state = _STATE_BY_BITS_0_TO_6[statusword & 0x7F]
        if state is None:
            raise ValueError(f"statusword 0x{statusword:04X} encodes no CiA 402 state")
        return state

    @classmethod
    def from_statusword_reference(cls, statusword: int) -> "State":
        """The decoding as CiA 402 tables it: the first state whose (mask, value) matches."""
        for state in cls:
            mask, value = state.value
            if statusword & mask == value:
                return state
        raise ValueError(f"statusword 0x{statusword:04X} encodes no CiA 402 state")


def _state_or_none(bits: int) -> State | None:
    try:
        return State.from_statusword_reference(bits)
    except ValueError:
        return None


#: every state mask lies in bits 0-6, so those bits decide the state (None: no state)
_STATE_BY_BITS_0_TO_6 = tuple(_state_or_none(bits) for bits in range(0x80))
_FAULT_STATES = frozenset((State.FAULT, State.FAULT_REACTION_ACTIVE))


class Command(enum.IntEnum):
    """Device control commands: the controlword values a master sends (bits 0-3, 7)."""

    SHUTDOWN = 0x06
    SWITCH_ON = 0x07
    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    DISABLE_OPERATION = 0x07
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80


class Mode(enum.IntEnum):
    """Modes of operation (0x6060); negative values are manufacturer-specific."""

    NO_MODE = 0
    PROFILE_POSITION = 1
    VELOCITY = 2
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    HOMING = 6
    INTERPOLATED_POSITION = 7
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


#: bit of each mode in 0x6502 supported drive modes
SUPPORTED_MODE_BIT = {
    Mode.PROFILE_POSITION: 0,
    Mode.VELOCITY: 1,
    Mode.PROFILE_VELOCITY: 2,
    Mode.PROFILE_TORQUE: 3,
    Mode.HOMING: 5,
    Mode.INTERPOLATED_POSITION: 6,
    Mode.CYCLIC_SYNC_POSITION: 7,
    Mode.CYCLIC_SYNC_VELOCITY: 8,
    Mode.CYCLIC_SYNC_TORQUE: 9,
}


def supported_modes_mask(modes) -> int:
    return sum(1 << SUPPORTED_MODE_BIT[Mode(m)] for m in modes)


class QuickStopOption(enum.IntEnum):
    DISABLE_DRIVE = 0
    SLOW_DOWN_RAMP = 1  # then switch on disabled
    QUICK_STOP_RAMP = 2  # then switch on disabled
    SLOW_DOWN_RAMP_STAY = 5  # stay in quick stop active
    QUICK_STOP_RAMP_STAY = 6


class HaltOption(enum.IntEnum):
    SLOW_DOWN_RAMP = 1
    QUICK_STOP_RAMP = 2


class FaultReactionOption(enum.IntEnum):
    DISABLE_DRIVE = 0
    SLOW_DOWN_RAMP = 1
    QUICK_STOP_RAMP = 2


class HomingMethod(enum.IntEnum):
    CURRENT_POSITION_LEGACY = 35  # CiA 402 v2: homing on the current position
    CURRENT_POSITION = 37  # CiA 402-2 v4


class DigitalInput(enum.IntFlag):
    """0x60FD bits: 0-2 per CiA 402, 16+ manufacturer-specific."""

    NEGATIVE_LIMIT = 1 << 0
    POSITIVE_LIMIT = 1 << 1
    HOME_SWITCH = 1 << 2
    READY_RELAY = 1 << 16  # the card's readiness relay contact (closed = ready)
    DRIVER_ALARM = 1 << 17  # the pulse/direction power stage's alarm output
