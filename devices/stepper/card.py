"""Virtual 4-axis stepper motion controller card: CiA 402 multi-axis node (pulse/direction).

The card of the tentacle-arm source: four pulse/direction outputs with T- and
S-curve profiles, on-the-fly speed change, non-symmetric acceleration and
deceleration, and simultaneous start/stop of axes on one card or across cards.
Open loop: position actual (0x6064) is the issued pulse count; the motor shaft
(``devices.plants.stepper_motor``) may lose steps under load, which only the
world (telemetry, metrics) sees. Units and manufacturer objects: see
``hil.protocols.stepper_card_od``.

Per axis the CiA 402 state machine (``devices.cia402``) runs on controlword
writes; modes 1 (profile position), 3 (profile velocity), 6 (homing on the
current position, methods 35/37) and 8 (cyclic synchronous position).
Statusword bit 14 (manufacturer-specific) is set while a set-point waits for
the SYNC that releases it (start-on-SYNC, 0x2100); once released, controlword
bit 5 decides as for any set-point: replace the running move, or wait in the
one-set-point buffer (bit 12 stays set while the buffer is full).

Decisions where CiA 402 leaves room: profile velocity mode is bounded by max
profile velocity 0x607F only (0x6081 is a profile position parameter); steps
per revolution (0x2000+n sub 1) must also be a whole number of steps per
rotor tooth pitch of the 50-tooth motor (a multiple of 50), else 0x06090030.
"""

from __future__ import annotations

import dataclasses
import math

from devices.canopen.node import CanopenDevice
from devices.canopen.objects import one_of
from devices.cia402 import FAULT_REACTION_OPTIONS, HALT_OPTIONS, QUICK_STOP_OPTIONS
from devices.cia402 import DriveStateMachine, Reaction
from devices.plants.stepper_motor import StepperShaft
from devices.safe_motion import (SAFETY_PLC_NODE_PARAM, NotCommissioned, SafeMotion,
                                 SafeMotionDrive)
from devices.stepper.profile import AxisProfile, RampLimits, RampShape
from hil.clock import DeviceClock
from hil.params import Param, check_params
from hil.protocols import cia402 as p
from hil.protocols import stepper_card_od as card_od
from hil.protocols.cia301 import ErrorRegisterBit, SdoAbort, SdoAbortError
from hil.protocols.cia402 import Controlword as CW
from hil.protocols.cia402 import DigitalInput, Mode, State
from hil.protocols.cia402 import Statusword as SW
from hil.protocols.safe_motion import SAFE_MOTION_CONFIG, Stop

WAITING_FOR_SYNC = 1 << 14  # statusword bit 14: set-point armed, released at next SYNC
SAFETY_STOP_BIT = 1 << 15  # statusword bit 15: a safety stop (OS halt or ES) is active
VELOCITY_UNIT = 0.1  # step/s per velocity count (0x608B = -1)
POWER_STAGE_ALARM = 0x2310
# plain ints for the per-cycle path (IntFlag arithmetic costs microseconds)
_REMOTE, _VOLTAGE_ENABLED = int(SW.REMOTE), int(SW.VOLTAGE_ENABLED)
_TARGET_REACHED, _SET_POINT_ACK = int(SW.TARGET_REACHED), int(SW.SET_POINT_ACKNOWLEDGE)
_FOLLOWING_ERROR, _INTERNAL_LIMIT = int(SW.FOLLOWING_ERROR), int(SW.INTERNAL_LIMIT_ACTIVE)
_READY_RELAY = int(DigitalInput.READY_RELAY)
_DRIVER_ALARM = int(DigitalInput.DRIVER_ALARM)
_PP, _PV, _HOMING, _CSP = (int(m) for m in (Mode.PROFILE_POSITION, Mode.PROFILE_VELOCITY,
                                            Mode.HOMING, Mode.CYCLIC_SYNC_POSITION))


SPEED_REGISTER_STEPS = 65535  # 16-bit speed resolution
SPEED_QUANTUM_MIN = 0.5  # pps, the card's slowest rate


def pulse_rate_register(rate_sps: float) -> float:
    """The pulse rate the card really issues for a commanded rate.

    The pulse generator has a 16-bit speed register and a power-of-two range
    multiplier: the quantum is 0.5 pps · 2^k with the smallest k for which
    65535 quanta reach the rate, so rates up to 32 767.5 pps are exact to
    0.5 pps and 2.4 Mpps is issued in 64 pps steps.
    """
    quantum = SPEED_QUANTUM_MIN
    while SPEED_REGISTER_STEPS * quantum < rate_sps:
        quantum *= 2
    return max(SPEED_QUANTUM_MIN, round(rate_sps / quantum) * quantum)


class _AxisKeys:
    """Dictionary keys of one axis's per-cycle objects."""

    def __init__(self, n: int):
        def key(index: int) -> tuple[int, int]:
            return (p.axis_index(index, n), 0)

        self.position_actual = key(p.POSITION_ACTUAL)
        self.position_demand = key(p.POSITION_DEMAND)
        self.velocity_actual = key(p.VELOCITY_ACTUAL)
        self.statusword = key(p.STATUSWORD)
        self.digital_inputs = key(p.DIGITAL_INPUTS)
        self.mode = key(p.MODES_OF_OPERATION)


class StepperAxis:
    """One axis: its objects, state machine, profile generator and motor."""

    def __init__(self, card: "StepperCard", n: int, pull_out_torque_nm: float):
        self.card, self.n = card, n
        self.ix = {name: p.axis_index(index, n) for name, index in vars(p).items()
                   if isinstance(index, int) and 0x6000 <= index < 0x6800}
        self.keys = _AxisKeys(n)
        self.pull_out_torque_nm = pull_out_torque_nm
        self.load_torque_nm = 0.0
        self.motor = StepperShaft(steps_per_rev=self._steps_per_rev(),
                                  pull_out_torque_nm=pull_out_torque_nm)
        self.reset()

    def _steps_per_rev(self) -> int:
        return self.card.store.get(card_od.steps_per_rev_index(self.n), 1)

    def reset(self) -> None:
        """Power-on state of the axis firmware; the motor shaft keeps its real angle."""
        self.drive = DriveStateMachine()
        self.profile = AxisProfile()
        self.reset_motor()  # issued pulse 0 is wherever the shaft stands now
        self.csp_velocity = 0.0
        self.pending_move: tuple | None = None  # ((target, limits), bit 5) waiting for SYNC
        self.buffered_move: tuple | None = None  # next pp set-point after this one
        self.set_point_ack = False
        self.internal_limit = False
        self.following_error = False
        self.homing_attained = False
        self.halted = False
        self.safety_halt = False  # OS from the safety PLC: halt as controlword bit 8 does
        self.asks_more = False  # the host commands more than the safety speed limit
        self.ramping_to_stop = False  # a stop the state machine asked for
        self.move_target: float | None = None
        self.last_target = 0
        self.csp_target = 0.0
        self.fault_code = 0

    # --- dictionary access ---------------------------------------------------
    def get(self, name: str, sub: int = 0):
        return self.card.store.get(self.ix[name], sub)

    def set(self, name: str, value, sub: int = 0) -> None:
        self.card.store.set(self.ix[name], sub, value)

    def mode(self) -> int:
        return self.get("MODES_OF_OPERATION")

    def safe_limit_sps(self) -> float | None:
        """The safety speed limit in step/s (None: no limit), floored to the 0.5 pps grid."""
        limit_mm_s = self.card.safety.limit_mm_s
        if limit_mm_s is None:
            return None
        travel_mm = self.card.store.get(SAFE_MOTION_CONFIG, self.n + 1)
        sps = limit_mm_s / travel_mm * self._steps_per_rev() if travel_mm > 0 else 0.0
        return math.floor(sps / SPEED_QUANTUM_MIN) * SPEED_QUANTUM_MIN

    def speed_mm_s(self) -> float:
        """The issued pulse rate as travel speed (open loop: no encoder to measure)."""
        velocity = self.csp_velocity if (self.mode() == _CSP and self.drive.enabled) else (
            self.profile.velocity)
        travel_mm = self.card.store.get(SAFE_MOTION_CONFIG, self.n + 1)
        return abs(velocity) * travel_mm / self._steps_per_rev()

    def _clamped(self, rate_sps: float) -> float:
        limit = self.safe_limit_sps()
        return rate_sps if limit is None else max(SPEED_QUANTUM_MIN, min(rate_sps, limit))

    def _requested_sps(self) -> float:
        return pulse_rate_register(min(self.get("PROFILE_VELOCITY"),
                                       self.get("MAX_PROFILE_VELOCITY")) * VELOCITY_UNIT)

    def requests_more(self) -> bool:
        """Does the host command more speed than the safety limit (pp move, pv, csp)?"""
        limit = self.safe_limit_sps()
        if limit is None or not self.drive.enabled or self.halted:
            return False
        mode = self.mode()
        if mode == _PP:
            return self.move_target is not None and not self.profile.target_reached and (
                self._requested_sps() > limit)
        if mode == _PV:
            return abs(self.get("TARGET_VELOCITY") * VELOCITY_UNIT) > limit
        return mode == _CSP and self.asks_more

    def limits(self) -> RampLimits:
        shape = RampShape(self.get("MOTION_PROFILE_TYPE"))
        return RampLimits(
            v_max=self._clamped(self._requested_sps()),
            accel=float(self.get("PROFILE_ACCELERATION")),
            decel=float(self.get("PROFILE_DECELERATION")),
            jerk=float(self.get("PROFILE_JERK", 1)) if shape is RampShape.S_CURVE else None,
            shape=shape,
        )

    def _jerk(self) -> float | None:
        if self.get("MOTION_PROFILE_TYPE") == RampShape.S_CURVE:
            return float(self.get("PROFILE_JERK", 1))
        return None

    # --- controlword ----------------------------------------------------------
    def on_controlword(self, cw: int) -> None:
        previous = self.drive.controlword
        self.drive.quick_stop_option = self.get("QUICK_STOP_OPTION")
        self.drive.fault_reaction_option = self.get("FAULT_REACTION_OPTION")
        was_fault = self.drive.state is State.FAULT
        self._react(self.drive.on_controlword(cw))
        if was_fault and self.drive.state is not State.FAULT:
            self.fault_code = 0
            self.set("ERROR_CODE", 0)
            self.card.fault_cleared()
        rising = cw & ~previous
        if not self.drive.enabled:
            self.set_point_ack = False
            return
        self._on_halt(bool(cw & CW.HALT) or self.safety_halt)
        mode = self.mode()
        if mode == Mode.PROFILE_POSITION:
            if rising & CW.NEW_SET_POINT:
                self._new_set_point(cw)
            elif not cw & CW.NEW_SET_POINT and self.buffered_move is None:
                self.set_point_ack = False
        elif mode == Mode.HOMING:
            if rising & CW.NEW_SET_POINT:
                self._home()

    def _react(self, reaction: Reaction) -> None:
        if reaction is Reaction.DISABLE:
            self.profile.hold()
            self._forget_moves()
        elif reaction is Reaction.SLOW_DOWN_RAMP:
            self._ramp_stop(float(self.get("PROFILE_DECELERATION")))
        elif reaction is Reaction.QUICK_STOP_RAMP:
            self._ramp_stop(float(self.get("QUICK_STOP_DECELERATION")))
        elif reaction is Reaction.ENABLED:
            self.halted = False
            self.csp_target = self.profile.position
            if self.safety_halt:
                self._on_halt(True)
                return
            if self.mode() == Mode.PROFILE_VELOCITY:
                self._run_velocity()

    def _ramp_stop(self, decel: float) -> None:
        self._forget_moves()
        self.profile.stop(decel, self._jerk())
        self.ramping_to_stop = True

    def _forget_moves(self) -> None:
        self.pending_move = None
        self.buffered_move = None
        self.move_target = None

    def apply_safety(self, stop: Stop, limit_changed: bool) -> None:
        """ES: quick stop, enabling refused; OS: halt (0x605D) and hold; a new speed limit
        re-plans the running move or velocity on the fly."""
        self.drive.enable_inhibited = stop == Stop.ES
        if stop == Stop.ES:
            self.safety_halt = False
            self.drive.quick_stop_option = self.get("QUICK_STOP_OPTION")
            reaction = self.drive.force_quick_stop()
            self._react(reaction)
            return
        halt = stop == Stop.OS
        if halt != self.safety_halt:
            self.safety_halt = halt
            if self.drive.enabled:
                self._on_halt(halt or bool(self.drive.controlword & CW.HALT))
        elif limit_changed and self.drive.enabled and not self.halted:
            mode = self.mode()
            if mode == _PP and self.move_target is not None and not self.profile.target_reached:
                self.profile.move_to(self.move_target, self.limits())
            elif mode == _PV:
                self._run_velocity()

    def _on_halt(self, halt: bool) -> None:
        if halt == self.halted:
            return
        self.halted = halt
        if halt:
            option = self.get("HALT_OPTION")
            decel = self.get("QUICK_STOP_DECELERATION") if option == 2 else self.get(
                "PROFILE_DECELERATION")
            self.profile.stop(float(decel), self._jerk())
        elif self.mode() == Mode.PROFILE_POSITION and self.move_target is not None:
            self.profile.move_to(self.move_target, self.limits())  # resume positioning
        elif self.mode() == Mode.PROFILE_VELOCITY:
            self._run_velocity()

    # --- profile position -------------------------------------------------------
    def _new_set_point(self, cw: int) -> None:
        target = self.get("TARGET_POSITION")
        if cw & CW.RELATIVE:
            target += self.last_target
        target = self._clamp(target)
        self.last_target = target
        move = (float(target), self.limits())
        self.set_point_ack = True
        immediate = bool(cw & CW.CHANGE_SET_IMMEDIATELY)
        if self.card.start_on_sync_mask & (1 << self.n):
            self.pending_move = (move, immediate)
        else:
            self._take_set_point(move, immediate)

    def _take_set_point(self, move: tuple, immediate: bool) -> None:
        """Bit 5 set, or nothing running: start now; else buffer behind the running move."""
        if immediate or self.profile.target_reached or self.move_target is None:
            self._start_move(move)
        else:
            self.buffered_move = move
            self.set_point_ack = True  # the one-set-point buffer is full

    def _clamp(self, target: int) -> int:
        low = self.get("SOFTWARE_POSITION_LIMIT", 1)
        high = self.get("SOFTWARE_POSITION_LIMIT", 2)
        self.internal_limit = False
        if low < high:
            if target < low or target > high:
                self.internal_limit = True
            target = min(max(target, low), high)
        return target

    def _start_move(self, move: tuple) -> None:
        target, limits = move
        self.move_target = target
        if not self.halted:
            self.profile.move_to(target, limits)

    def release_on_sync(self) -> None:
        if self.pending_move is not None and self.drive.enabled:
            (move, immediate), self.pending_move = self.pending_move, None
            self._take_set_point(move, immediate)  # bit 5 still decides: replace or buffer
        if self.card.stop_on_sync_pending & (1 << self.n) and self.drive.enabled:
            self._forget_moves()
            self.profile.stop(float(self.get("PROFILE_DECELERATION")), self._jerk())

    # --- other modes ------------------------------------------------------------------
    def _run_velocity(self) -> None:
        if self.drive.enabled and not self.halted:
            # pv: 0x60FF is bounded by max profile velocity 0x607F only; profile
            # velocity 0x6081 is a profile position parameter (CiA 402-2, pv mode)
            v_max = self._clamped(self.get("MAX_PROFILE_VELOCITY") * VELOCITY_UNIT)
            limits = dataclasses.replace(self.limits(), v_max=v_max)
            target = self.get("TARGET_VELOCITY") * VELOCITY_UNIT
            self.internal_limit = abs(target) > v_max  # statusword bit 11
            self.profile.run_at(max(-v_max, min(v_max, target)), limits)

    def on_target_velocity(self, value: int) -> None:
        if self.mode() == Mode.PROFILE_VELOCITY:
            self._run_velocity()

    def on_mode(self, mode: int) -> None:
        self.set("MODES_DISPLAY", mode)
        self._forget_moves()
        if not self.profile.at_rest:
            self.profile.stop(float(self.get("QUICK_STOP_DECELERATION")), self._jerk())
        self.csp_target = self.profile.position
        if mode == Mode.PROFILE_VELOCITY:
            self._run_velocity()

    def _home(self) -> None:
        self.homing_attained = False
        if not self.profile.at_rest:
            return
        offset = self.get("HOME_OFFSET")
        shift = offset - self.profile.position
        self.profile.set_position(float(offset))
        self.motor_shift -= shift  # homing renumbers the pulses; the shaft does not move
        self.last_target = offset
        self.homing_attained = True

    def reset_motor(self) -> None:
        """New motor model (reset, new steps per revolution): the shaft keeps its real angle."""
        steps_per_rev = self._steps_per_rev()
        real_steps = self.motor.real_angle_rad / (2 * math.pi) * steps_per_rev
        self.motor = StepperShaft(steps_per_rev=steps_per_rev,
                                  pull_out_torque_nm=self.pull_out_torque_nm,
                                  initial_steps=real_steps)
        self.motor_shift = real_steps - self.profile.position

    def on_csp_target(self) -> None:
        self.csp_target = float(self._clamp(self.get("TARGET_POSITION")))

    # --- time -------------------------------------------------------------------
    def at_standstill(self) -> bool:
        """No motion planned or running, no load torque and the motor already where a step
        of any length leaves it (issued pulses reached, no load angle): ``advance`` and
        ``sample`` change nothing, however long the step."""
        if (self.card.store.values[self.keys.mode] == _CSP and self.drive.enabled) or (
                not self.profile.at_rest or self.buffered_move is not None
                or self.ramping_to_stop or self.load_torque_nm != 0.0):
            return False
        motor = self.motor
        issued = self.profile.position + self.motor_shift
        real = issued - motor.lost_steps + motor._load_angle_steps * math.asin(0.0)
        return (motor.commanded_steps == issued and motor.real_steps == real
                and math.copysign(1.0, motor.real_steps) == math.copysign(1.0, real))

    def advance(self, dt_s: float, period_s: float) -> None:
        if self.card.store.values[self.keys.mode] == _CSP and self.drive.enabled:
            self._advance_csp(dt_s, period_s)
        else:
            self.profile.advance(dt_s)
        if self.buffered_move is not None and self.profile.target_reached:
            move, self.buffered_move = self.buffered_move, None
            self._start_move(move)
            if not self.drive.controlword & CW.NEW_SET_POINT:
                self.set_point_ack = False  # buffer free again (CiA 402-2 set-point handling)
        if self.ramping_to_stop and self.profile.at_rest:
            self.ramping_to_stop = False
            self.drive.motion_stopped()
        issued = self.profile.position + self.motor_shift
        self.motor.update(issued, self.load_torque_nm, dt_s)

    def _advance_csp(self, dt_s: float, period_s: float) -> None:
        """Cyclic synchronous position: reach each SYNC's target within one cycle."""
        v_max = self.get("MAX_PROFILE_VELOCITY") * VELOCITY_UNIT
        step = self.csp_target - self.profile.position
        limit = self.safe_limit_sps()
        self.asks_more = limit is not None and abs(step) > limit * dt_s + 1e-9
        if self.asks_more:
            v_max = min(v_max, limit)
        allowed = v_max * dt_s
        self.following_error = abs(step) > allowed + 1e-9
        if self.following_error:
            step = allowed if step > 0 else -allowed
        self.profile.set_position(self.profile.position + step)
        self.csp_velocity = step / dt_s if dt_s > 0 else 0.0

    def sample(self) -> None:
        """Refresh the axis's readable objects from the firmware state (per cycle: lean)."""
        values, keys = self.card.store.values, self.keys
        position = round(self.profile.position)
        values[keys.position_actual] = position
        values[keys.position_demand] = position
        csp = values[keys.mode] == _CSP and self.drive.enabled
        velocity = self.csp_velocity if csp else self.profile.velocity
        values[keys.velocity_actual] = round(velocity * 10)  # 0.1 step/s units
        values[keys.statusword] = self.statusword()
        alarm = self.card.alarm_axes >> self.n & 1
        values[keys.digital_inputs] = _DRIVER_ALARM if alarm else _READY_RELAY

    def statusword(self) -> int:
        drive = self.drive
        state = drive.state
        sw = state.value[1] | _REMOTE
        if state is not State.SWITCH_ON_DISABLED and not self.card.alarm_axes >> self.n & 1:
            sw |= _VOLTAGE_ENABLED
        profile = self.profile
        if state is State.OPERATION_ENABLED:
            mode = self.card.store.values[self.keys.mode]
            if mode == _PP:
                if profile.target_reached and self.pending_move is None and (
                        self.buffered_move is None):
                    sw |= _TARGET_REACHED
                if self.set_point_ack:
                    sw |= _SET_POINT_ACK
            elif mode == _PV:
                v_max = self.get("MAX_PROFILE_VELOCITY") * VELOCITY_UNIT
                target = max(-v_max, min(v_max, self.get("TARGET_VELOCITY") * VELOCITY_UNIT))
                if abs(profile.velocity - (0.0 if self.halted else target)) < 1e-6:
                    sw |= _TARGET_REACHED
                if profile.velocity == 0.0:
                    sw |= _SET_POINT_ACK  # pv: bit 12 = speed is zero
            elif mode == _HOMING:
                if self.homing_attained:
                    sw |= _SET_POINT_ACK | _TARGET_REACHED
            elif mode == _CSP:
                sw |= _SET_POINT_ACK  # csp: target position followed
                if self.following_error:
                    sw |= _FOLLOWING_ERROR
            if self.halted and profile.at_rest:
                sw |= _TARGET_REACHED
        elif profile.at_rest:
            sw |= _TARGET_REACHED
        if self.internal_limit:
            sw |= _INTERNAL_LIMIT
        if self.pending_move is not None:
            sw |= WAITING_FOR_SYNC
        if self.card.safety.stop != Stop.NONE:
            sw |= SAFETY_STOP_BIT
        if self.asks_more:
            sw |= _INTERNAL_LIMIT
        return sw

    def fault(self, code: int) -> None:
        self.fault_code = code
        self.set("ERROR_CODE", code)
        self._react(self.drive.fault())
        self.ramping_to_stop = self.drive.state is State.FAULT_REACTION_ACTIVE


class StepperCard(SafeMotionDrive, CanopenDevice):
    """The 4-axis card as a CANopen node."""

    kind = "stepper_card"
    protocol = "CANopen CiA 402 (4-axis stepper)"
    DEFAULT_NODE_IDS = (4, 5, 6)  # cards 0..2

    #: the cell parameters (``[[device]]`` keys) and what each accepts; also the
    #: constructor's keyword arguments
    PARAMS = {
        "pull_out_torque_nm": Param(float, 2.0, 0.0, low_open=True, unit="N*m",
                                    doc="each axis motor's nominal pull-out torque"),
        "travel_mm_per_rev": Param(float, 40.0, 0.0, low_open=True, unit="mm",
                                   doc="converts step/s to the safety limit's mm/s"),
        "safety_plc_node": SAFETY_PLC_NODE_PARAM,
    }

    def __init__(self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None,
                 **params):
        """``params``: :attr:`PARAMS` (a bad one raises a ValueError naming it)."""
        params = check_params(self.PARAMS, params)
        super().__init__(node_id, clock, serial_number)
        self.start_on_sync_mask = 0
        self.stop_on_sync_pending = 0
        self.alarm_axes = 0
        self._applied_limit: float | None = None
        self._last_step_us = 0
        self.safety = NotCommissioned()  # until the axes exist
        self.travel_mm_per_rev = params["travel_mm_per_rev"]
        self.axes = [StepperAxis(self, n, params["pull_out_torque_nm"])
                     for n in range(card_od.N_AXES)]
        self.firmware_reset()
        self._install_profile_rules()
        self.safety = SafeMotion(self, params["safety_plc_node"])
        self.apply_safety(self.safety.stop, self.safety.limit_mm_s)

    # --- firmware hooks -----------------------------------------------------------
    def firmware_reset(self) -> None:
        self.start_on_sync_mask = 0
        self.stop_on_sync_pending = 0
        self._last_step_us = self.clock.now_us
        for n in range(card_od.N_AXES):
            self.store.set(SAFE_MOTION_CONFIG, n + 1, self.travel_mm_per_rev)
        for axis in getattr(self, "axes", ()):
            axis.reset()
            axis.sample()
        if isinstance(self.safety, SafeMotion):  # the new state machines know the stop too
            self.apply_safety(self.safety.stop, self.safety.limit_mm_s)

    # --- safety (devices.safe_motion) -----------------------------------------------
    def apply_safety(self, stop: Stop, limit_mm_s: float | None) -> None:
        changed = limit_mm_s != self._applied_limit
        self._applied_limit = limit_mm_s
        self.step(self.clock.now_us)
        for axis in self.axes:
            axis.apply_safety(stop, changed)
            axis.sample()

    def on_sync_latched(self) -> None:
        for axis in self.axes:
            axis.release_on_sync()
        if self.stop_on_sync_pending:
            self.stop_on_sync_pending = 0
            self.store.set(card_od.SYNC_MOTION, 2, 0)

    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: nothing is due while every axis is at standstill (see
        ``StepperAxis.at_standstill``) and the card is not commissioned into a PLC (its
        safe speed report runs each step); else every tick. ``step`` over an idle gap is
        one step: the profiles do not move, the motors see a zero pulse rate."""
        if self.safety.commissioned:
            return now_us
        return None if all(axis.at_standstill() for axis in self.axes) else now_us

    def step(self, now_us: int) -> None:
        dt_us = now_us - self._last_step_us
        if dt_us <= 0:
            return
        self._last_step_us = now_us
        dt_s = dt_us * 1e-6
        period_s = self.store.get(0x1006, 0) * 1e-6 or dt_s
        for axis in self.axes:
            axis.advance(dt_s, period_s)
            axis.sample()
        safety = self.safety
        if safety.commissioned:
            safety.set_clamping(any(axis.requests_more() for axis in self.axes))
            safety.report(max(axis.speed_mm_s() for axis in self.axes))

    # --- faults -------------------------------------------------------------------
    def inject(self, fault: str, axis: int = 0, **params) -> None:
        if not 0 <= axis < card_od.N_AXES:
            raise ValueError(f"axis {axis} outside 0..{card_od.N_AXES - 1}")
        if fault == "driver_alarm":
            self.alarm_axes |= 1 << axis
            self.axes[axis].fault(POWER_STAGE_ALARM)
            self.emcy(POWER_STAGE_ALARM, ErrorRegisterBit.CURRENT, bytes((axis,)))
        elif fault == "clear_driver_alarm":
            self.alarm_axes &= ~(1 << axis)
            self.axes[axis].drive.clear_fault_cause()
        elif fault == "load_torque":
            self.axes[axis].load_torque_nm = float(params.get("torque_nm", 0.0))
        else:
            super().inject(fault, **params)
        self.axes[axis].sample()

    def fault_cleared(self) -> None:
        if not any(axis.fault_code for axis in self.axes):
            self.emcy_reset()

    def world_state(self) -> dict[str, float]:
        state = {}
        for axis in self.axes:
            state[f"axis{axis.n}.real_steps"] = axis.motor.real_steps
            state[f"axis{axis.n}.issued_steps"] = axis.profile.position
            state[f"axis{axis.n}.lost_steps"] = float(axis.motor.lost_steps)
        return state

    # --- dictionary rules -----------------------------------------------------------
    def _install_profile_rules(self) -> None:
        store = self.store
        for axis in self.axes:
            ix = axis.ix

            def after(hook):
                def run(value, hook=hook):
                    hook(value)
                    for a in self.axes:
                        a.sample()
                return run

            store.on_write(ix["CONTROLWORD"], 0, after(axis.on_controlword))
            store.validate(ix["MODES_OF_OPERATION"], 0, one_of(
                (Mode.NO_MODE, *card_od.SUPPORTED_MODES), "modes of operation"))
            store.on_write(ix["MODES_OF_OPERATION"], 0, after(axis.on_mode))
            store.on_write(ix["TARGET_VELOCITY"], 0, after(axis.on_target_velocity))
            store.on_write(ix["TARGET_POSITION"], 0, after(
                lambda v, axis=axis: axis.on_csp_target()
                if axis.mode() == Mode.CYCLIC_SYNC_POSITION else None))
            store.validate(ix["QUICK_STOP_OPTION"], 0, one_of(QUICK_STOP_OPTIONS,
                                                                "quick stop option code"))
            store.validate(ix["HALT_OPTION"], 0, one_of(HALT_OPTIONS, "halt option code"))
            store.validate(ix["FAULT_REACTION_OPTION"], 0, one_of(
                FAULT_REACTION_OPTIONS, "fault reaction option code"))
            store.validate(ix["MOTION_PROFILE_TYPE"], 0, one_of(
                (RampShape.TRAPEZOID, RampShape.S_CURVE), "motion profile type"))
            store.validate(ix["HOMING_METHOD"], 0, one_of(
                tuple(p.HomingMethod), "homing method"))
            index = card_od.steps_per_rev_index(axis.n)
            store.validate(index, 1, self._steps_per_rev_rule(axis))
            store.on_write(index, 1, lambda v, axis=axis: axis.reset_motor())
        store.on_write(card_od.SYNC_MOTION, 1, self._set_start_mask)
        store.on_write(card_od.SYNC_MOTION, 2, self._set_stop_mask)

    def _steps_per_rev_rule(self, axis: StepperAxis):
        def check(value: int) -> None:
            if not axis.profile.at_rest:
                raise SdoAbortError(SdoAbort.CANNOT_STORE_DEVICE_STATE,
                                    "steps per revolution change while moving")
            try:  # the motor model takes whole steps per rotor tooth pitch only
                StepperShaft(steps_per_rev=value, pull_out_torque_nm=axis.pull_out_torque_nm)
            except ValueError as err:
                raise SdoAbortError(SdoAbort.INVALID_VALUE,
                                    f"steps per revolution {value}: {err}") from None
        return check

    def _set_start_mask(self, value: int) -> None:
        self.start_on_sync_mask = value

    def _set_stop_mask(self, value: int) -> None:
        self.stop_on_sync_pending |= value

