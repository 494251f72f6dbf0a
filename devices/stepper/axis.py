"""One axis of the stepper card: its CiA 402 objects, state machine, profile and motor.

Modes 1 (profile position), 3 (profile velocity), 6 (homing on the current
position, methods 35/37) and 8 (cyclic synchronous position: each SYNC's
target is reached within one step, bounded by 0x607F and the safety limit).
Statusword bit 14 (manufacturer-specific) is set while a set-point waits for
the SYNC that releases it (start-on-SYNC, 0x2100); once released, controlword
bit 5 decides as for any set-point: replace the running move, or wait in the
one-set-point buffer (bit 12 stays set while the buffer is full). Open loop:
position actual (0x6064) is the issued pulse count; the motor shaft may lose
steps under load, which only the world sees.

Profile velocity mode is bounded by max profile velocity 0x607F only (0x6081
is a profile position parameter).
"""

from __future__ import annotations

import dataclasses
import math

from devices.cia402 import Cia402Axis, Reaction
from devices.plants.stepper_motor import StepperShaft
from devices.stepper.profile import AxisProfile, RampLimits, RampShape
from hil.protocols import cia402 as p
from hil.protocols import stepper_card_od as card_od
from hil.protocols.cia402 import Controlword as CW
from hil.protocols.cia402 import DigitalInput, Mode, State
from hil.protocols.cia402 import Statusword as SW
from hil.protocols.safe_motion import SAFE_MOTION_CONFIG, Stop

VELOCITY_UNIT = 0.1  # step/s per velocity count (0x608B = -1)
# plain ints for the per-cycle path (IntFlag arithmetic costs microseconds)
_TARGET_REACHED, _SET_POINT_ACK = int(SW.TARGET_REACHED), int(SW.SET_POINT_ACKNOWLEDGE)
_FOLLOWING_ERROR, _INTERNAL_LIMIT = int(SW.FOLLOWING_ERROR), int(SW.INTERNAL_LIMIT_ACTIVE)
_READY_RELAY = int(DigitalInput.READY_RELAY)
_ENABLED = State.OPERATION_ENABLED
_NEW_SET_POINT = int(CW.NEW_SET_POINT)
_DRIVER_ALARM = int(DigitalInput.DRIVER_ALARM)
_PP, _PV, _HOMING, _CSP = (
    int(m)
    for m in (Mode.PROFILE_POSITION, Mode.PROFILE_VELOCITY, Mode.HOMING, Mode.CYCLIC_SYNC_POSITION)
)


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
    """Store keys of one axis's per-cycle objects (``sample`` writes ``store.values``
    directly: the per-cycle form of ``set``)."""

    def __init__(self, n: int):
        def key(index: int) -> tuple[int, int]:
            return (p.axis_index(index, n), 0)

        self.position_actual = key(p.POSITION_ACTUAL)
        self.position_demand = key(p.POSITION_DEMAND)
        self.velocity_actual = key(p.VELOCITY_ACTUAL)
        self.statusword = key(p.STATUSWORD)
        self.digital_inputs = key(p.DIGITAL_INPUTS)
        self.mode = key(p.MODES_OF_OPERATION)
        self.target_velocity = key(p.TARGET_VELOCITY)
        self.travel = (SAFE_MOTION_CONFIG, n + 1)  # mm per revolution (the safety's unit)
        self.steps_per_rev = (card_od.steps_per_rev_index(n), 1)


class StepperAxis(Cia402Axis):
    """One axis: its objects, state machine, profile generator and motor."""

    def __init__(self, card, n: int, pull_out_torque_nm: float):
        self.card, self.n = card, n
        self.store = card.store
        self.axis_offset = p.axis_index(0x6000, n) - 0x6000
        self.keys = _AxisKeys(n)
        self.pull_out_torque_nm = pull_out_torque_nm
        self.load_torque_nm = 0.0
        self.motor = StepperShaft(
            steps_per_rev=self._steps_per_rev(), pull_out_torque_nm=pull_out_torque_nm
        )
        self.reset()

    def _steps_per_rev(self) -> int:
        return self.store.get(card_od.steps_per_rev_index(self.n), 1)

    def reset(self) -> None:
        """Power-on state of the axis firmware; the motor shaft keeps its real angle."""
        self.reset_axis()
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
        self.resting = False  # see ``settle``
        self._base_state = self._base_alarm = self._base_stop = None  # see ``_base_bits``
        self._base = 0

    def mode(self) -> int:
        return self.get(p.MODES_OF_OPERATION)

    def safe_limit_sps(self) -> float | None:
        """The safety speed limit in step/s (None: no limit), floored to the 0.5 pps grid."""
        limit_mm_s = self.card.safety.limit_mm_s
        if limit_mm_s is None:
            return None
        travel_mm = self.store.get(SAFE_MOTION_CONFIG, self.n + 1)
        sps = limit_mm_s / travel_mm * self._steps_per_rev() if travel_mm > 0 else 0.0
        return math.floor(sps / SPEED_QUANTUM_MIN) * SPEED_QUANTUM_MIN

    def speed_mm_s(self) -> float:
        """The issued pulse rate as travel speed (open loop: no encoder to measure)."""
        velocity = (
            self.csp_velocity
            if (self.mode() == _CSP and self.drive.enabled)
            else (self.profile.velocity)
        )
        travel_mm = self.store.get(SAFE_MOTION_CONFIG, self.n + 1)
        return abs(velocity) * travel_mm / self._steps_per_rev()

    def _clamped(self, rate_sps: float) -> float:
        limit = self.safe_limit_sps()
        return rate_sps if limit is None else max(SPEED_QUANTUM_MIN, min(rate_sps, limit))

    def _requested_sps(self) -> float:
        return pulse_rate_register(
            min(self.get(p.PROFILE_VELOCITY), self.get(p.MAX_PROFILE_VELOCITY)) * VELOCITY_UNIT
        )

    def requests_more(self) -> bool:
        """Does the host command more speed than the safety limit (pp move, pv, csp)?"""
        limit = self.safe_limit_sps()
        if limit is None or not self.drive.enabled or self.halted:
            return False
        mode = self.mode()
        if mode == _PP:
            return (
                self.move_target is not None
                and not self.profile.target_reached
                and (self._requested_sps() > limit)
            )
        if mode == _PV:
            return abs(self.get(p.TARGET_VELOCITY) * VELOCITY_UNIT) > limit
        return mode == _CSP and self.asks_more

    def limits(self) -> RampLimits:
        shape = RampShape(self.get(p.MOTION_PROFILE_TYPE))
        return RampLimits(
            v_max=self._clamped(self._requested_sps()),
            accel=float(self.get(p.PROFILE_ACCELERATION)),
            decel=float(self.get(p.PROFILE_DECELERATION)),
            jerk=float(self.get(p.PROFILE_JERK, 1)) if shape is RampShape.S_CURVE else None,
            shape=shape,
        )

    def _jerk(self) -> float | None:
        if self.get(p.MOTION_PROFILE_TYPE) == RampShape.S_CURVE:
            return float(self.get(p.PROFILE_JERK, 1))
        return None

    # --- controlword ----------------------------------------------------------
    def on_controlword(self, cw: int) -> None:
        previous = self.drive.controlword
        self._react(self.apply_controlword(cw))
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
            self._ramp_stop(float(self.get(p.PROFILE_DECELERATION)))
        elif reaction is Reaction.QUICK_STOP_RAMP:
            self._ramp_stop(float(self.get(p.QUICK_STOP_DECELERATION)))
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
            self._react(self.force_quick_stop())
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
            option = self.get(p.HALT_OPTION)
            decel = (
                self.get(p.QUICK_STOP_DECELERATION)
                if option == 2
                else self.get(p.PROFILE_DECELERATION)
            )
            self.profile.stop(float(decel), self._jerk())
        elif self.mode() == Mode.PROFILE_POSITION and self.move_target is not None:
            self.profile.move_to(self.move_target, self.limits())  # resume positioning
        elif self.mode() == Mode.PROFILE_VELOCITY:
            self._run_velocity()

    # --- profile position -------------------------------------------------------
    def _new_set_point(self, cw: int) -> None:
        target = self.get(p.TARGET_POSITION)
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
        low = self.get(p.SOFTWARE_POSITION_LIMIT, 1)
        high = self.get(p.SOFTWARE_POSITION_LIMIT, 2)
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
        self.wake()
        if self.pending_move is not None and self.drive.enabled:
            (move, immediate), self.pending_move = self.pending_move, None
            self._take_set_point(move, immediate)  # bit 5 still decides: replace or buffer
        if self.card.stop_on_sync_pending & (1 << self.n) and self.drive.enabled:
            self._forget_moves()
            self.profile.stop(float(self.get(p.PROFILE_DECELERATION)), self._jerk())

    # --- other modes ------------------------------------------------------------------
    def _run_velocity(self) -> None:
        if self.drive.enabled and not self.halted:
            # pv: 0x60FF is bounded by max profile velocity 0x607F only; profile
            # velocity 0x6081 is a profile position parameter (CiA 402-2, pv mode)
            v_max = self._clamped(self.get(p.MAX_PROFILE_VELOCITY) * VELOCITY_UNIT)
            limits = dataclasses.replace(self.limits(), v_max=v_max)
            target = self.get(p.TARGET_VELOCITY) * VELOCITY_UNIT
            self.internal_limit = abs(target) > v_max  # statusword bit 11
            self.profile.run_at(max(-v_max, min(v_max, target)), limits)

    def on_target_velocity(self, value: int) -> None:
        if self.mode() == Mode.PROFILE_VELOCITY:
            self._run_velocity()

    def on_mode(self, mode: int) -> None:
        self.set(p.MODES_DISPLAY, 0, mode)
        self._forget_moves()
        if not self.profile.at_rest:
            self.profile.stop(float(self.get(p.QUICK_STOP_DECELERATION)), self._jerk())
        self.csp_target = self.profile.position
        if mode == Mode.PROFILE_VELOCITY:
            self._run_velocity()

    def _home(self) -> None:
        self.homing_attained = False
        if not self.profile.at_rest:
            return
        offset = self.get(p.HOME_OFFSET)
        shift = offset - self.profile.position
        self.profile.set_position(float(offset))
        self.motor_shift -= shift  # homing renumbers the pulses; the shaft does not move
        self.last_target = offset
        self.homing_attained = True

    def reset_motor(self) -> None:
        """New motor model (reset, new steps per revolution): the shaft keeps its real angle."""
        self.wake()
        steps_per_rev = self._steps_per_rev()
        real_steps = self.motor.real_angle_rad / (2 * math.pi) * steps_per_rev
        self.motor = StepperShaft(
            steps_per_rev=steps_per_rev,
            pull_out_torque_nm=self.pull_out_torque_nm,
            initial_steps=real_steps,
        )
        self.motor_shift = real_steps - self.profile.position

    def on_csp_target(self) -> None:
        self.csp_target = float(self._clamp(self.get(p.TARGET_POSITION)))

    # --- time -------------------------------------------------------------------
    def at_standstill(self) -> bool:
        """No motion planned or running, no load torque and the motor already where a step
        of any length leaves it (issued pulses reached, no load angle): ``advance`` and
        ``sample`` change nothing, however long the step."""
        if (self.store.values[self.keys.mode] == _CSP and self.drive.enabled) or (
            not self.profile.at_rest
            or self.buffered_move is not None
            or self.ramping_to_stop
            or self.load_torque_nm != 0.0
        ):
            return False
        motor = self.motor
        issued = self.profile.position + self.motor_shift
        real = issued - motor.lost_steps + motor._load_angle_steps * math.asin(0.0)
        return (
            motor.commanded_steps == issued
            and motor.real_steps == real
            and math.copysign(1.0, motor.real_steps) == math.copysign(1.0, real)
        )

    def wake(self) -> None:
        """The next step runs in full (after a change that ``sample`` does not follow)."""
        self.resting = False

    def step(self, dt_s: float) -> None:
        """One firmware step: advance, sample, and note whether the axis has come to rest."""
        self.advance(dt_s)
        self.sample()
        self.settle()

    def settle(self) -> None:
        """After a step: is the axis at rest (no motion planned or running, no set-point
        buffered, no stop ramp to report, not following csp targets)? Then a further step
        leaves the profile where it is, gives the motor the same issued position (a zero
        pulse rate) and writes the values ``sample`` wrote: the card only holds the motor
        under its new load (``StepperShaft.hold``, the same bits as ``update``) until
        something changes. Whatever changes the axis's state otherwise calls ``sample``
        (every dictionary hook, the safety function, faults, resets), which clears the
        mark, or clears it itself (``wake``: the SYNC release, 0x607F writes, a new motor
        model)."""
        self.resting = (
            self.profile._idle
            and self.buffered_move is None
            and not self.ramping_to_stop
            and not (self.store.values[self.keys.mode] == _CSP and self.drive.state is _ENABLED)
        )

    def advance(self, dt_s: float) -> None:
        profile = self.profile
        if self.store.values[self.keys.mode] == _CSP and self.drive.state is _ENABLED:
            self._advance_csp(dt_s)
        else:
            profile.advance(dt_s)
        if self.buffered_move is not None and profile.target_reached:
            move, self.buffered_move = self.buffered_move, None
            self._start_move(move)
            if not self.drive.controlword & _NEW_SET_POINT:
                self.set_point_ack = False  # buffer free again (CiA 402-2 set-point handling)
        if self.ramping_to_stop and profile._idle:
            self.ramping_to_stop = False
            self.drive.motion_stopped()
        self.motor.update(profile.position + self.motor_shift, self.load_torque_nm, dt_s)

    def _advance_csp(self, dt_s: float) -> None:
        """Cyclic synchronous position: reach each SYNC's target within one cycle."""
        v_max = self.get(p.MAX_PROFILE_VELOCITY) * VELOCITY_UNIT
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
        self.resting = False  # called after any change of state: the next step runs in full
        values, keys, profile = self.store.values, self.keys, self.profile
        position = round(profile.position)
        values[keys.position_actual] = position
        values[keys.position_demand] = position
        csp = values[keys.mode] == _CSP and self.drive.state is _ENABLED
        velocity = self.csp_velocity if csp else profile.velocity
        values[keys.velocity_actual] = round(velocity * 10)  # 0.1 step/s units
        values[keys.statusword] = self.statusword()
        alarm = self.card.alarm_axes >> self.n & 1
        values[keys.digital_inputs] = _DRIVER_ALARM if alarm else _READY_RELAY

    def _base_bits(self, state: State) -> int:
        """``base_statusword`` for the state, the power alarm and the safety stop now; kept
        while the three are the same objects (the per-cycle path: the enum-keyed table
        lookup hashes in Python)."""
        alarm = self.card.alarm_axes >> self.n & 1
        stop = self.card.safety.stop
        if (
            state is not self._base_state
            or alarm != self._base_alarm
            or stop is not self._base_stop
        ):
            self._base_state, self._base_alarm, self._base_stop = state, alarm, stop
            self._base = self.base_statusword(
                power_alarm=bool(alarm), safety_stop=stop != Stop.NONE
            )
        return self._base

    def statusword(self) -> int:
        state = self.drive.state
        sw = self._base_bits(state)
        profile = self.profile
        if state is _ENABLED:
            mode = self.store.values[self.keys.mode]
            if mode == _PP:
                if (
                    profile.target_reached
                    and self.pending_move is None
                    and (self.buffered_move is None)
                ):
                    sw |= _TARGET_REACHED
                if self.set_point_ack:
                    sw |= _SET_POINT_ACK
            elif mode == _PV:
                v_max = self.get(p.MAX_PROFILE_VELOCITY) * VELOCITY_UNIT
                target = max(-v_max, min(v_max, self.get(p.TARGET_VELOCITY) * VELOCITY_UNIT))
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
            sw |= card_od.WAITING_FOR_SYNC
        if self.asks_more:
            sw |= _INTERNAL_LIMIT
        return sw

    def on_fault_reset(self) -> None:
        self.card.fault_cleared()

    def fault(self, code: int) -> None:
        self._react(self.enter_fault(code))
        self.ramping_to_stop = self.drive.state is State.FAULT_REACTION_ACTIVE
