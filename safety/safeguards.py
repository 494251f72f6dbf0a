"""Safeguard sets of a human-robot cell as bit patterns, and the set-validity check.

Source: the safety monitoring system for human-robot cells (its Tab. 4 / Fig. 3):
each operating mode requires a set of safeguards drawn from five categories --
control, sensing, physical safeguards, awareness means, personnel measures -- and
a mode may only be entered when every required safeguard is installed:

    valid  <=>  installed AND required == required

The concrete bit assignments below are ours (the source names the categories,
not the bits): each category owns one nibble (4 bits) of a 20-bit word, so a set
fits a UNSIGNED32 object on the safety PLC.  No units; pure integers.
"""

from __future__ import annotations

import enum


class Safeguard(enum.IntFlag):
    """One installed/required safeguard; nibble k = category k (see ``CATEGORIES``)."""

    # control (bits 0-3)
    ENABLING_SWITCH = 1 << 0
    EMERGENCY_STOP_CIRCUIT = 1 << 1
    SPEED_MONITORING = 1 << 2
    SEPARATION_MONITORING = 1 << 3
    # sensing (bits 4-7)
    FORCE_TORQUE_SENSOR = 1 << 4
    LASER_SCANNER = 1 << 5
    LIGHT_CURTAIN = 1 << 6
    VISION_SYSTEM = 1 << 7
    # physical safeguards (bits 8-11)
    FENCE = 1 << 8
    INTERLOCKED_DOOR = 1 << 9
    SOFT_COVER = 1 << 10
    MECHANICAL_STOP = 1 << 11
    # awareness (bits 12-15)
    WARNING_LIGHT = 1 << 12
    FLOOR_MARKING = 1 << 13
    ACOUSTIC_SIGNAL = 1 << 14
    DISPLAY = 1 << 15
    # personnel (bits 16-19)
    TRAINED_OPERATOR = 1 << 16
    SUPERVISOR_PRESENT = 1 << 17
    PERSONAL_PROTECTIVE_EQUIPMENT = 1 << 18
    ACCESS_AUTHORISATION = 1 << 19


#: category name -> its nibble mask
CATEGORIES: dict[str, int] = {
    "control": 0x0000F,
    "sensing": 0x000F0,
    "physical": 0x00F00,
    "awareness": 0x0F000,
    "personnel": 0xF0000,
}


def is_valid(installed: int, required: int) -> bool:
    """True when every required safeguard is installed (extra ones do no harm)."""
    return int(installed) & int(required) == int(required)


def missing(installed: int, required: int) -> int:
    """The required bits that are not installed (0 when the set is valid)."""
    return int(required) & ~int(installed)


def missing_by_category(installed: int, required: int) -> dict[str, int]:
    """Missing bits split by category, only the categories that miss something."""
    gap = missing(installed, required)
    return {name: gap & mask for name, mask in CATEGORIES.items() if gap & mask}


def names(bits: int) -> list[str]:
    """Names of the safeguards in a bit pattern, lowest bit first (for event reasons)."""
    return [s.name for s in Safeguard if int(bits) & s]
