"""The CiA 402 power drive system state machine of one axis (CiA 402-2 §8.1.3).

Pure logic shared by every CiA 402 device kind: it decodes controlwords into
the transitions 2-16, keeps the state, and tells the motion layer what to do
through :class:`Reaction` values (stop with a ramp, stop at once, enable).
The motion layer reports back when a ramp has ended (``motion_stopped``), which
completes quick stop (transition 12 for option codes 1, 2) and fault reaction
(transition 14).

Option codes handled: quick stop 0x605A (0, 1, 2, 5, 6), halt 0x605D (1, 2),
fault reaction 0x605E (0, 1, 2). A safety function (``devices.safe_motion``)
may force a quick stop and inhibit every transition into operation enabled
while its stop lasts. Shutdown and disable operation (transitions
5, 8, 9) disable the drive function at once (option code 0 of 0x605B/0x605C):
a stepper's pulses simply stop.

:class:`Cia402Axis` is what every drive kind keeps the same way around the
state machine: the option codes read from the dictionary, the error code
0x603F, the statusword's state, remote, voltage and safety-stop bits.
"""

from __future__ import annotations

import enum

from devices.canopen.objects import one_of
from hil.protocols import cia402 as p
from hil.protocols.cia402 import Controlword as CW
from hil.protocols.cia402 import State
from hil.protocols.cia402 import Statusword as SW
from hil.protocols.safe_motion import SAFETY_STOP_BIT

_REMOTE, _VOLTAGE_ENABLED = int(SW.REMOTE), int(SW.VOLTAGE_ENABLED)
_VOLTAGE_OFF_STATES = (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED)
#: per state: (its bits with remote, and with voltage enabled too unless a voltage-off
#: state); base_statusword runs per axis per cycle, so the table, not the enum's property
_BASE_BITS = {
    state: (
        state.bits | _REMOTE,
        state.bits | _REMOTE | (0 if state in _VOLTAGE_OFF_STATES else _VOLTAGE_ENABLED),
    )
    for state in State
}


class Reaction(enum.Enum):
    NONE = enum.auto()
    DISABLE = enum.auto()  # drive function off now (pulses stop, no ramp)
    SLOW_DOWN_RAMP = enum.auto()  # ramp with the profile deceleration
    QUICK_STOP_RAMP = enum.auto()  # ramp with the quick stop deceleration
    ENABLED = enum.auto()  # operation enabled: the mode's motion may run


_RAMP_OF_OPTION = {
    0: Reaction.DISABLE,
    1: Reaction.SLOW_DOWN_RAMP,
    2: Reaction.QUICK_STOP_RAMP,
    5: Reaction.SLOW_DOWN_RAMP,
    6: Reaction.QUICK_STOP_RAMP,
}
QUICK_STOP_OPTIONS = frozenset(_RAMP_OF_OPTION)
FAULT_REACTION_OPTIONS = frozenset({0, 1, 2})
HALT_OPTIONS = frozenset({1, 2})


class DriveStateMachine:
    """State, transitions and the reactions they ask of the motion layer."""

    def __init__(self):
        self.state = State.SWITCH_ON_DISABLED  # transitions 0 and 1 are immediate
        self.controlword = 0
        self.quick_stop_option = 2
        self.fault_reaction_option = 2
        self.fault_present = False  # the cause of the fault still exists
        #: a safety stop is active: transitions into operation enabled are refused
        self.enable_inhibited = False

    @property
    def enabled(self) -> bool:
        return self.state is State.OPERATION_ENABLED

    def on_controlword(self, cw: int) -> Reaction:
        """Apply a controlword; returns what the motion layer must do now."""
        rising = cw & ~self.controlword
        self.controlword = cw
        state = self.state
        if state is State.FAULT:
            if rising & CW.FAULT_RESET and not self.fault_present:
                self.state = State.SWITCH_ON_DISABLED  # 15
            return Reaction.NONE
        if state is State.FAULT_REACTION_ACTIVE:
            return Reaction.NONE
        command = cw & 0x8F
        disable_voltage = not cw & CW.ENABLE_VOLTAGE
        quick_stop = (cw & 0x06) == 0x02
        shutdown = (cw & 0x87) == 0x06
        switch_on = command == 0x07
        enable = command == 0x0F
        if state is State.SWITCH_ON_DISABLED:
            if shutdown:
                self.state = State.READY_TO_SWITCH_ON  # 2
        elif state is State.READY_TO_SWITCH_ON:
            if disable_voltage or quick_stop:
                self.state = State.SWITCH_ON_DISABLED  # 7
            elif switch_on:
                self.state = State.SWITCHED_ON  # 3
            elif enable and not self.enable_inhibited:
                self.state = State.OPERATION_ENABLED  # 3 + 4
                return Reaction.ENABLED
        elif state is State.SWITCHED_ON:
            if disable_voltage or quick_stop:
                self.state = State.SWITCH_ON_DISABLED  # 10
            elif shutdown:
                self.state = State.READY_TO_SWITCH_ON  # 6
            elif enable and not self.enable_inhibited:
                self.state = State.OPERATION_ENABLED  # 4
                return Reaction.ENABLED
        elif state is State.OPERATION_ENABLED:
            if disable_voltage:
                self.state = State.SWITCH_ON_DISABLED  # 9
                return Reaction.DISABLE
            if quick_stop:
                self.state = State.QUICK_STOP_ACTIVE  # 11
                reaction = _RAMP_OF_OPTION[self.quick_stop_option]
                if reaction is Reaction.DISABLE:
                    self.state = State.SWITCH_ON_DISABLED  # 11 + 12 at once
                return reaction
            if shutdown:
                self.state = State.READY_TO_SWITCH_ON  # 8
                return Reaction.DISABLE
            if switch_on:
                self.state = State.SWITCHED_ON  # 5
                return Reaction.DISABLE
        elif state is State.QUICK_STOP_ACTIVE:
            if disable_voltage:
                self.state = State.SWITCH_ON_DISABLED  # 12
                return Reaction.DISABLE
            if enable and self.quick_stop_option in (5, 6) and not self.enable_inhibited:
                self.state = State.OPERATION_ENABLED  # 16
                return Reaction.ENABLED
        return Reaction.NONE

    def force_quick_stop(self) -> Reaction:
        """A safety function demands a quick stop (transition 11 without a controlword)."""
        if self.state is not State.OPERATION_ENABLED:
            return Reaction.NONE
        self.state = State.QUICK_STOP_ACTIVE  # 11
        reaction = _RAMP_OF_OPTION[self.quick_stop_option]
        if reaction is Reaction.DISABLE:
            self.state = State.SWITCH_ON_DISABLED  # 11 + 12 at once
        return reaction

    def fault(self) -> Reaction:
        """A fault occurred (transition 13); returns the fault reaction's ramp."""
        self.fault_present = True
        if self.state.is_fault:
            return Reaction.NONE
        was_moving = self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
        self.state = State.FAULT_REACTION_ACTIVE
        reaction = _RAMP_OF_OPTION[self.fault_reaction_option] if was_moving else Reaction.DISABLE
        if reaction is Reaction.DISABLE:
            self.state = State.FAULT  # 14 at once: nothing to ramp down
        return reaction

    def clear_fault_cause(self) -> None:
        self.fault_present = False

    def motion_stopped(self) -> None:
        """The ramp the state machine asked for has ended at standstill."""
        if self.state is State.FAULT_REACTION_ACTIVE:
            self.state = State.FAULT  # 14
        elif self.state is State.QUICK_STOP_ACTIVE and self.quick_stop_option in (1, 2):
            self.state = State.SWITCH_ON_DISABLED  # 12


class Cia402Axis:
    """The CiA 402 bookkeeping of one axis, the same in every drive kind (a mixin).

    The host class provides ``store`` (the node's ``ObjectStore``) and
    ``axis_offset`` (axis n of a multi-axis node: 0x800 n), calls
    :meth:`reset_axis` at power-on and :meth:`install_option_rules` once, and
    may override :meth:`on_fault_reset`. The dictionary is read and written
    with the store's ``get``/``set`` and the index constants of the OD modules;
    :meth:`get`/:meth:`set` are the same at this axis's offset, for the
    profile objects 0x6000-0x67FF.
    """

    axis_offset = 0

    def reset_axis(self) -> None:
        self.drive = DriveStateMachine()
        self.fault_code = 0  # the error code 0x603F holds

    # the store's get/set at this axis's offset, on its values written out (per-cycle path)
    def get(self, index: int, sub: int = 0):
        return self.store.values[(index + self.axis_offset, sub)]

    def set(self, index: int, sub: int, value) -> None:
        self.store.values[(index + self.axis_offset, sub)] = value

    def install_option_rules(self, halt: bool = False) -> None:
        """Refuse option codes the state machine does not implement (0x06090030)."""
        store, offset = self.store, self.axis_offset
        store.validate(
            p.QUICK_STOP_OPTION + offset, 0, one_of(QUICK_STOP_OPTIONS, "quick stop option code")
        )
        store.validate(
            p.FAULT_REACTION_OPTION + offset,
            0,
            one_of(FAULT_REACTION_OPTIONS, "fault reaction option code"),
        )
        if halt:
            store.validate(p.HALT_OPTION + offset, 0, one_of(HALT_OPTIONS, "halt option code"))

    def apply_controlword(self, cw: int) -> Reaction:
        """A controlword with the option codes the dictionary holds now; a fault reset
        (transition 15) clears the error code and calls :meth:`on_fault_reset`."""
        drive = self.drive
        drive.quick_stop_option = self.get(p.QUICK_STOP_OPTION)
        drive.fault_reaction_option = self.get(p.FAULT_REACTION_OPTION)
        was_fault = drive.state is State.FAULT
        reaction = drive.on_controlword(cw)
        if was_fault and drive.state is not State.FAULT:
            self.fault_code = 0
            self.set(p.ERROR_CODE, 0, 0)
            self.on_fault_reset()
        return reaction

    def on_fault_reset(self) -> None:
        """The fault was reset (the node sends EMCY 0x0000 when no error remains)."""

    def force_quick_stop(self) -> Reaction:
        """A safety function's quick stop, with the quick stop option held now."""
        self.drive.quick_stop_option = self.get(p.QUICK_STOP_OPTION)
        return self.drive.force_quick_stop()

    def enter_fault(self, code: int) -> Reaction:
        """Transition 13 with error code ``code`` (0x603F); returns the fault reaction."""
        self.fault_code = code
        self.set(p.ERROR_CODE, 0, code)
        return self.drive.fault()

    def base_statusword(self, power_alarm: bool, safety_stop: bool) -> int:
        """The state bits, remote (bit 9), voltage enabled (bit 4: not while the power
        stage reports an alarm) and the safety-stop bit 15; the mode's bits are the kind's."""
        sw = _BASE_BITS[self.drive.state][not power_alarm]
        if safety_stop:
            sw |= SAFETY_STOP_BIT
        return sw
