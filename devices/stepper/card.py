"""Virtual 4-axis stepper motion controller card: CiA 402 multi-axis node (pulse/direction).

The card of the tentacle-arm source: four pulse/direction outputs with T- and
S-curve profiles, on-the-fly speed change, non-symmetric acceleration and
deceleration, and simultaneous start/stop of axes on one card or across cards.
Open loop: position actual (0x6064) is the issued pulse count; the motor shaft
(``devices.plants.stepper_motor``) may lose steps under load, which only the
world (telemetry, metrics) sees. Units and manufacturer objects: see
``hil.protocols.stepper_card_od``.

The axes (modes, statusword bits, units) are ``devices.stepper.axis``; the
card holds what they share: the node, start/stop on SYNC (0x2100), the
driver alarms, the safety function and the dictionary rules. Steps per
revolution (0x2000+n sub 1) must be a whole number of steps per rotor tooth
pitch of the 50-tooth motor (a multiple of 50), else 0x06090030.
"""

from __future__ import annotations

import math

from devices.canopen.node import CanopenDevice
from devices.canopen.objects import one_of
from devices.plants.stepper_motor import StepperShaft
from devices.safe_motion import SAFETY_PLC_NODE_PARAM, NotCommissioned, SafeMotion, SafeMotionDrive
from devices.stepper.axis import (
    _CSP,
    _ENABLED,
    _PP,
    _PV,
    SPEED_QUANTUM_MIN,
    VELOCITY_UNIT,
    StepperAxis,
)
from devices.stepper.profile import RampShape
from hil.clock import DeviceClock
from hil.params import Param, check_params
from hil.protocols import cia402 as p
from hil.protocols import stepper_card_od as card_od
from hil.protocols.cia301 import ErrorRegisterBit, SdoAbort, SdoAbortError
from hil.protocols.cia402 import Mode
from hil.protocols.safe_motion import SAFE_MOTION_CONFIG, Stop

POWER_STAGE_ALARM = 0x2310


class StepperCard(SafeMotionDrive, CanopenDevice):
    """The 4-axis card as a CANopen node."""

    kind = "stepper_card"
    protocol = "CANopen CiA 402 (4-axis stepper)"
    DEFAULT_NODE_IDS = (4, 5, 6)  # cards 0..2

    #: the cell parameters (``[[device]]`` keys) and what each accepts; also the
    #: constructor's keyword arguments
    PARAMS = {
        "pull_out_torque_nm": Param(
            float,
            2.0,
            0.0,
            low_open=True,
            unit="N*m",
            doc="each axis motor's nominal pull-out torque",
        ),
        "travel_mm_per_rev": Param(
            float,
            40.0,
            0.0,
            low_open=True,
            unit="mm",
            doc="converts step/s to the safety limit's mm/s",
        ),
        "safety_plc_node": SAFETY_PLC_NODE_PARAM,
    }

    def __init__(
        self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None, **params
    ):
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
        self.axes = [
            StepperAxis(self, n, params["pull_out_torque_nm"]) for n in range(card_od.N_AXES)
        ]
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
        stopping = self.stop_on_sync_pending
        for axis in self.axes:
            if stopping or axis.pending_move is not None:  # else nothing to release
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
        self._step_axes(dt_us * 1e-6)
        safety = self.safety
        if safety.commissioned:
            clamping, speed_mm_s = self._safety_demand(safety.limit_mm_s)
            safety.set_clamping(clamping)
            safety.report(speed_mm_s)

    def _safety_demand(self, limit_mm_s: float | None) -> tuple[bool, float]:
        """(does any axis command more than the safety limit, the fastest axis's issued
        speed in mm/s): ``any(axis.requests_more())`` and ``max(axis.speed_mm_s())`` in one
        pass on ``store.values`` with keys built once (per step of a commissioned card: the
        axis methods' calls and dictionary reads were most of its firmware's cost), the same
        float operations in the same order (``ReferenceStepperCard`` keeps the axis methods;
        ``tests/test_stepper_card_fast_vs_reference.py`` holds the two to the same bits)."""
        values = self.store.values
        clamping = False
        fastest = None
        for axis in self.axes:
            keys = axis.keys
            travel_mm = values[keys.travel]
            steps_per_rev = values[keys.steps_per_rev]
            mode = values[keys.mode]
            enabled = axis.drive.state is _ENABLED
            if not clamping and limit_mm_s is not None and enabled and not axis.halted:
                # safe_limit_sps, written out
                sps = limit_mm_s / travel_mm * steps_per_rev if travel_mm > 0 else 0.0
                limit = math.floor(sps / SPEED_QUANTUM_MIN) * SPEED_QUANTUM_MIN
                if mode == _PP:
                    clamping = (
                        axis.move_target is not None
                        and not axis.profile.target_reached
                        and axis._requested_sps() > limit
                    )
                elif mode == _PV:
                    clamping = abs(values[keys.target_velocity] * VELOCITY_UNIT) > limit
                else:
                    clamping = mode == _CSP and axis.asks_more
            velocity = axis.csp_velocity if (mode == _CSP and enabled) else axis.profile.velocity
            speed = abs(velocity) * travel_mm / steps_per_rev
            if fastest is None or speed > fastest:  # max(): the first of equal speeds
                fastest = speed
        return clamping, fastest

    def _step_axes(self, dt_s: float) -> None:
        """Each axis's firmware step; an axis at rest only holds its motor under the new load
        (``StepperAxis.settle``)."""
        for axis in self.axes:
            if not (axis.resting and axis.motor.hold(axis.load_torque_nm)):
                axis.step(dt_s)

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
            offset = axis.axis_offset

            def after(hook):
                def run(value, hook=hook):
                    hook(value)
                    for a in self.axes:
                        a.sample()

                return run

            store.on_write(p.CONTROLWORD + offset, 0, after(axis.on_controlword))
            store.validate(
                p.MODES_OF_OPERATION + offset,
                0,
                one_of((Mode.NO_MODE, *card_od.SUPPORTED_MODES), "modes of operation"),
            )
            store.on_write(p.MODES_OF_OPERATION + offset, 0, after(axis.on_mode))
            store.on_write(p.TARGET_VELOCITY + offset, 0, after(axis.on_target_velocity))
            store.on_write(  # pv's statusword reads it at the next step
                p.MAX_PROFILE_VELOCITY + offset, 0, lambda v, axis=axis: axis.wake()
            )
            store.on_write(
                p.TARGET_POSITION + offset,
                0,
                after(
                    lambda v, axis=axis: (
                        axis.on_csp_target() if axis.mode() == Mode.CYCLIC_SYNC_POSITION else None
                    )
                ),
            )
            axis.install_option_rules(halt=True)
            store.validate(
                p.MOTION_PROFILE_TYPE + offset,
                0,
                one_of((RampShape.TRAPEZOID, RampShape.S_CURVE), "motion profile type"),
            )
            store.validate(
                p.HOMING_METHOD + offset, 0, one_of(tuple(p.HomingMethod), "homing method")
            )
            index = card_od.steps_per_rev_index(axis.n)
            store.validate(index, 1, self._steps_per_rev_rule(axis))
            store.on_write(index, 1, lambda v, axis=axis: axis.reset_motor())
        store.on_write(card_od.SYNC_MOTION, 1, self._set_start_mask)
        store.on_write(card_od.SYNC_MOTION, 2, self._set_stop_mask)

    def _steps_per_rev_rule(self, axis: StepperAxis):
        def check(value: int) -> None:
            if not axis.profile.at_rest:
                raise SdoAbortError(
                    SdoAbort.CANNOT_STORE_DEVICE_STATE, "steps per revolution change while moving"
                )
            try:  # the motor model takes whole steps per rotor tooth pitch only
                StepperShaft(steps_per_rev=value, pull_out_torque_nm=axis.pull_out_torque_nm)
            except ValueError as err:
                raise SdoAbortError(
                    SdoAbort.INVALID_VALUE, f"steps per revolution {value}: {err}"
                ) from None

        return check

    def _set_start_mask(self, value: int) -> None:
        self.start_on_sync_mask = value

    def _set_stop_mask(self, value: int) -> None:
        self.stop_on_sync_pending |= value


class ReferenceStepperCard(StepperCard):
    """The card as it stepped before axes at rest were skipped: every axis advanced and
    sampled in full every step, every axis asked at SYNC. Not a device kind: the reference
    ``tests/test_stepper_card_fast_vs_reference.py`` holds :class:`StepperCard` to (the
    same dictionary, motor and profile bits on the same inputs) and the baseline of
    ``bench/bench_stepped.py``."""

    def _step_axes(self, dt_s: float) -> None:
        for axis in self.axes:
            axis.advance(dt_s)
            axis.sample()

    def _safety_demand(self, limit_mm_s: float | None) -> tuple[bool, float]:
        return (
            any(axis.requests_more() for axis in self.axes),
            max(axis.speed_mm_s() for axis in self.axes),
        )

    def on_sync_latched(self) -> None:
        for axis in self.axes:
            axis.release_on_sync()
        if self.stop_on_sync_pending:
            self.stop_on_sync_pending = 0
            self.store.set(card_od.SYNC_MOTION, 2, 0)
