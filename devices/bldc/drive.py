"""Virtual PWM BLDC linear-motor drive: CiA 402 servo drive with A/D current feedback.

One node per axis of the two-axis arm motion generator (node 2 = X, 3 = Y).
Objects, units and modes: ``hil.protocols.bldc_drive_od`` (the EDS says the
same). The motor and its mechanics are ``devices.plants.linear_motor``.

The loops (current PI every 50 µs PWM period, velocity and position every
1000 µs) and the PWM stepping of the plant are ``devices.bldc.loops``; this
module is the device: its dictionary rules, state machine, faults, safety and
measurements. At each SYNC the drive latches the encoder (0x6064, and 0x606C from the
  count difference since the previous SYNC), publishes the A/D conversion
  triggered at the previous SYNC (0x6078, 0x6077, 0x2001:2) and triggers the
  next one.

A new target voltage or controlword first brings the plant up to the
present (so in real time the old duty held until the frame arrived), then
acts from the next PWM boundary; in stepped time SYNC instants are PWM
boundaries when the cycle is a multiple of 50 µs.

The power stage is on in operation enabled and while a quick-stop or fault
ramp runs; off, the motor terminals are open (no current, no back-EMF
braking) and the mover coasts. Ramps (quick stop, fault reaction) use the
drive's own velocity loop down to standstill, in every mode, with 0x6084 or
0x6085 as the deceleration. In cyclic synchronous modes statusword bit 12
says the drive follows the target; bit 11 (internal limit) is set while the
D/A or the current reference is clamped; bit 13 is the csp following error.

The cycle is the drive's own 0x1006 (written by the master at configuration,
the EDS default until then; a multiple of the PWM period, else 0x06090030):
the csp velocity feed-forward is the target's change per cycle over 0x1006.
0x1006 = 0 (not configured, CiA 301): no feed-forward, the position loop
alone follows the target.
"""

from __future__ import annotations

import math
from typing import Callable

from devices.bldc.electronics import LSB_V, PowerStage, converter_code
from devices.bldc.loops import (
    _CSP,
    _CST,
    _CSV,
    _MODE,
    _POSITION_DEMAND,
    _RATED_CURRENT,
    _SENSOR_SCALE,
    PWM_US,
    DriveLoops,
)
from devices.canopen.node import CanopenDevice
from devices.canopen.objects import one_of
from devices.cia402 import Cia402Axis, Reaction
from devices.plants.linear_motor import Y_AXIS_MASS_KG, LinearMotorAxis, LinearMotorParameters
from devices.safe_motion import SAFETY_PLC_NODE_PARAM, NotCommissioned, SafeMotion, SafeMotionDrive
from hil.clock import DeviceClock
from hil.params import Param, check_params
from hil.protocols import bldc_drive_od as od
from hil.protocols import cia402 as p
from hil.protocols.cia301 import (
    COMMUNICATION_CYCLE_PERIOD,
    EmcyCode,
    ErrorRegisterBit,
    SdoAbort,
    SdoAbortError,
)
from hil.protocols.cia402 import State
from hil.protocols.cia402 import Statusword as SW
from hil.protocols.safe_motion import Stop

LIMIT_SWITCH_M = 0.001  # limit switches close this far from the end stops
_FOLLOWS, _LIMIT, _FOLLOWING_ERROR = (
    int(SW.SET_POINT_ACKNOWLEDGE),
    int(SW.INTERNAL_LIMIT_ACTIVE),
    int(SW.FOLLOWING_ERROR),
)
_RAMP_STATES = (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE)
_CYCLIC_MODES = (_CSP, _CSV, _CST)
# the per-SYNC dictionary keys (built once: a values lookup per SYNC, no tuple each time)
_STATUSWORD = (p.STATUSWORD, 0)
_POSITION_ACTUAL, _VELOCITY_ACTUAL = (p.POSITION_ACTUAL, 0), (p.VELOCITY_ACTUAL, 0)
_FOLLOWING_ERROR_ACTUAL = (p.FOLLOWING_ERROR_ACTUAL, 0)
_DIGITAL_INPUTS = (p.DIGITAL_INPUTS, 0)
_AD_CODE = (od.CURRENT_SENSE, 2)
_CURRENT_ACTUAL, _TORQUE_ACTUAL = (p.CURRENT_ACTUAL, 0), (p.TORQUE_ACTUAL, 0)
_VOLTAGE_ACTUAL = (od.VOLTAGE_ACTUAL, 0)
_FOLLOWING_ERROR_WINDOW = (p.FOLLOWING_ERROR_WINDOW, 0)
_FOLLOWING_ERROR_TIMEOUT = (p.FOLLOWING_ERROR_TIMEOUT, 0)
_POSITION_LIMIT_LOW = (p.SOFTWARE_POSITION_LIMIT, 1)
_POSITION_LIMIT_HIGH = (p.SOFTWARE_POSITION_LIMIT, 2)
_CYCLE_PERIOD = (COMMUNICATION_CYCLE_PERIOD, 0)

#: external force on the mover, N: f(t_s, position_m, velocity_m_s)
LoadForce = Callable[[float, float, float], float]
_TRAVEL_M = LinearMotorParameters().travel_m


class BldcDrive(SafeMotionDrive, Cia402Axis, DriveLoops, CanopenDevice):
    kind = "bldc_drive"
    protocol = "CANopen CiA 402 (BLDC servo drive)"
    DEFAULT_NODE_IDS = (2, 3)  # X and Y

    #: the cell parameters (``[[device]]`` keys) and what each accepts; also the
    #: constructor's keyword arguments
    PARAMS = {
        "drive_gain": Param(
            float,
            od.DEFAULT_DRIVE_GAIN,
            0.0,
            low_open=True,
            unit="V/V",
            doc="motor V per D/A V (P-gain limit 9.5, see the EDS)",
        ),
        "moving_mass_kg": Param(
            float,
            Y_AXIS_MASS_KG,
            0.0,
            low_open=True,
            unit="kg",
            doc="19.7 for the x axis, which carries the y motor",
        ),
        "damping_ns_m": Param(float, 20.0, 0.0, unit="N*s/m"),
        "stiffness_n_m": Param(float, 0.0, 0.0, unit="N/m"),
        "inductance_h": Param(float, 0.010, 0.0, low_open=True, unit="H"),
        "resistance_ohm": Param(float, 8.0, 0.0, low_open=True, unit="ohm"),
        "back_emf_v_s_m": Param(float, 19.0, 0.0, unit="V*s/m"),
        "force_constant_n_a": Param(
            float, 0.0, 0.0, unit="N/A", doc="0: equal to the back-EMF constant (ideal motor)"
        ),
        "start_position_m": Param(float, 0.0, *_TRAVEL_M, unit="m", doc="inside the travel"),
        "bandwidth_hz": Param(
            float,
            2500.0,
            0.0,
            low_open=True,
            unit="Hz",
            doc="first-order lag of the power stage's applied voltage",
        ),
        "safety_plc_node": SAFETY_PLC_NODE_PARAM,
    }

    def __init__(
        self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None, **params
    ):
        """``params``: :attr:`PARAMS` (a bad one raises a ValueError naming it)."""
        params = check_params(self.PARAMS, params)
        super().__init__(node_id, clock, serial_number)
        self.params = LinearMotorParameters(
            inductance_h=params["inductance_h"],
            resistance_ohm=params["resistance_ohm"],
            back_emf_v_s_m=params["back_emf_v_s_m"],
            force_constant_n_a=params["force_constant_n_a"] or None,
            moving_mass_kg=params["moving_mass_kg"],
            damping_ns_m=params["damping_ns_m"],
            stiffness_n_m=params["stiffness_n_m"],
        )
        self.drive_gain = params["drive_gain"]
        self.bandwidth_hz = params["bandwidth_hz"]
        self.motor = LinearMotorAxis(self.params, params["start_position_m"])
        low_m, high_m = self.params.travel_m
        #: where the limit switches close (digital inputs 0x60FD bits 0, 1)
        self._limit_switches_m = (low_m + LIMIT_SWITCH_M, high_m - LIMIT_SWITCH_M)
        self.load: LoadForce | None = None  # the world's force on the mover
        #: (load, piece): the affine laws a world vouches for its load (``set_load``)
        self._load_piece: tuple | None = None
        self._load_law: tuple | None = None  # the last law the kernel got, while it lasts
        self._held_maps: dict = {}
        self._plant_us = clock.now_us
        self.safety = NotCommissioned()  # until the SRDO engine and the loops exist
        self.firmware_reset()
        self._install_profile_rules()
        self.safety = SafeMotion(self, params["safety_plc_node"])

    def set_load(self, load: LoadForce | None, piece=None) -> None:
        """The world's force on the mover, and optionally its affine laws: ``piece(t_s)``
        gives ``(lo, hi, kx, x0, kv)`` with ``load(t, x, v) == 0.0 + (kx * (x - x0) - kv *
        v)`` bit for bit for ``lo <= t < hi``, or None (``OperatorHand.piece``). The PWM
        kernel then evaluates the law itself instead of calling ``load`` each period. The
        laws count only while ``load`` is this one (assigning ``drive.load`` drops them)."""
        self.load = load
        self._load_piece = None if piece is None or load is None else (load, piece)
        self._load_law = None

    # --- firmware state -----------------------------------------------------------
    def firmware_reset(self) -> None:
        """Power-on state of the firmware; the mover stays where it is."""
        self.store.set(od.POWER_STAGE, 1, self.drive_gain)
        self.stage = PowerStage(od.DC_LINK_MV / 1000, self.bandwidth_hz)
        self.reset_axis()
        self.power_on = False
        self.motor.current_a = 0.0
        self.dac_code = 0
        self.adc_pending_code = converter_code(0.0)
        self.limit_active = False
        self.following_error = False
        self.loop_velocity_m_s = 0.0
        self._safety_halt = False  # OS: halt with the profile deceleration, then hold
        self._sls_override = False  # torque/voltage modes: velocity loop holds the limit
        self._following_since_us: int | None = None
        self._last_sync_us: int | None = None
        self._last_sync_counts = self.motor.encoder_counts(od.COUNTS_PER_M)
        self._reset_loops()
        self._sample_encoder(self._last_sync_counts, 0)
        self._publish_current(self.adc_pending_code)
        self._refresh_status()
        if isinstance(self.safety, SafeMotion):  # the new state machine must know the stop
            self.apply_safety(self.safety.stop, self.safety.limit_mm_s)

    # --- device hooks ---------------------------------------------------------------
    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: every tick while the power stage is on (the PWM loop runs) or the
        mover is not at rest; with the stage off, no load force from a world and the
        mover standing where one coasting step leaves it bit for bit, nothing is due
        (``_integrate_to`` then jumps the gap: see ``_at_rest_over``)."""
        if self.power_on or self.load is not None or self.motor.velocity_m_s != 0.0:
            return now_us
        return None if self._at_rest_over(PWM_US * 1e-6) else now_us

    def step(self, now_us: int) -> None:
        self._integrate_to(now_us)
        self._refresh_status()

    def on_sync_latched(self) -> None:
        now = self.clock.now_us
        self._integrate_to(now)
        counts = self.motor.encoder_counts(od.COUNTS_PER_M)
        last_us = self._last_sync_us
        if last_us is None or now <= last_us:
            velocity = 0
        else:
            velocity = round((counts - self._last_sync_counts) * 1e6 / (now - last_us))
        self._last_sync_us, self._last_sync_counts = now, counts
        self._sample_encoder(counts, velocity)
        self.safety.report(velocity / od.COUNTS_PER_M * 1000)
        self._publish_current(self.adc_pending_code)
        self.adc_pending_code = converter_code(
            self.motor.current_a * self.store.values[_SENSOR_SCALE]
        )
        if self.power_on and self.store.values[_MODE] == _CSP:
            self._check_following_error(now)

    def world_state(self) -> dict[str, float]:
        m = self.motor
        return {
            "position_m": m.position_m,
            "velocity_m_s": m.velocity_m_s,
            "current_a": m.current_a,
            "force_n": m.force_n,
            "voltage_v": self.stage.applied_v,
        }

    def inject(self, fault: str, **params) -> None:
        if fault == "over_current":
            self._trip(EmcyCode.CONTINUOUS_OVER_CURRENT)
        else:
            super().inject(fault, **params)

    # --- measurements -----------------------------------------------------------------
    def _sample_encoder(self, counts: int, velocity: int) -> None:
        values = self.store.values  # per SYNC: the per-cycle form of store.set
        values[_POSITION_ACTUAL] = counts
        values[_VELOCITY_ACTUAL] = velocity
        if values[_MODE] != _CSP or not self.power_on:
            values[_POSITION_DEMAND] = counts
        values[_FOLLOWING_ERROR_ACTUAL] = values[_POSITION_DEMAND] - counts
        low, high = self._limit_switches_m
        x = self.motor.position_m
        values[_DIGITAL_INPUTS] = int(x <= low) | int(x >= high) << 1

    def _publish_current(self, code: int) -> None:
        values = self.store.values  # per SYNC: the per-cycle form of store.set
        values[_AD_CODE] = code
        current_a = code * LSB_V / values[_SENSOR_SCALE]
        per_mille = round(current_a / (values[_RATED_CURRENT] * 1e-3) * 1000)
        values[_CURRENT_ACTUAL] = per_mille
        values[_TORQUE_ACTUAL] = per_mille  # force = K_F i: the same fraction of rated
        values[_VOLTAGE_ACTUAL] = (
            round(self.stage.applied_v / self.drive_gain * 1000) if self.power_on else 0
        )

    def _refresh_status(self) -> None:
        values = self.store.values
        sw = self.base_statusword(power_alarm=False, safety_stop=self.safety.stop != Stop.NONE)
        if self.drive.state is State.OPERATION_ENABLED:
            mode = values[_MODE]
            if mode in _CYCLIC_MODES:
                sw |= _FOLLOWS
                if mode == _CSP and self.following_error:
                    sw |= _FOLLOWING_ERROR
            if self.limit_active or self.safety.clamping:
                sw |= _LIMIT
        values[_STATUSWORD] = sw

    # --- state machine and faults -------------------------------------------------------
    def _on_controlword(self, cw: int) -> None:
        self._integrate_to(self.clock.now_us)
        self._react(self.apply_controlword(cw))
        self._refresh_status()

    def on_fault_reset(self) -> None:
        self.emcy_reset()

    # --- safety (devices.safe_motion) ---------------------------------------------------
    def apply_safety(self, stop: Stop, limit_mm_s: float | None) -> None:
        """The safety function's demand: ES quick stop, OS halt and hold, or a speed limit."""
        self._integrate_to(self.clock.now_us)
        self.drive.enable_inhibited = stop == Stop.ES
        halt = stop == Stop.OS
        if stop == Stop.ES:
            self._safety_halt = False
            self._react(self.force_quick_stop())
        elif halt and not self._safety_halt:
            self._safety_halt = True
            if self.power_on and self.drive.state is State.OPERATION_ENABLED:
                self._start_ramp(p.PROFILE_DECELERATION)
        elif not halt and self._safety_halt:
            self._safety_halt = False
            if self.drive.state is State.OPERATION_ENABLED:
                self._reset_loops()  # released: the mode's own control again
        if limit_mm_s is None:
            self._sls_override = False
        self._refresh_status()

    def _react(self, reaction: Reaction) -> None:
        if reaction is Reaction.ENABLED:
            if self._ramp is not None:  # transition 16: quick stop active -> enabled
                self._reset_loops()
            self._power(True)
            if self._safety_halt:  # enabled during an OS: hold standstill
                self._start_ramp(p.PROFILE_DECELERATION)
        elif reaction is Reaction.DISABLE:
            self._power(False)
        elif reaction in (Reaction.SLOW_DOWN_RAMP, Reaction.QUICK_STOP_RAMP):
            self._start_ramp(
                p.PROFILE_DECELERATION
                if reaction is Reaction.SLOW_DOWN_RAMP
                else p.QUICK_STOP_DECELERATION
            )

    def _ramp_ended(self) -> None:
        """Standstill: the state machine completes the stop; quick stop option 5/6
        stays in quick stop active, holding standstill with the velocity loop."""
        self.drive.motion_stopped()
        if self.drive.state in _RAMP_STATES or (
            self._safety_halt and self.drive.state is State.OPERATION_ENABLED
        ):
            self._holding = True
        else:
            self._power(False)

    def _power(self, on: bool) -> None:
        if on and not self.power_on:
            self._reset_loops()
        self.power_on = on
        if not on:
            self.stage.off()
            self.motor.current_a = 0.0  # open terminals: the winding current collapses
            self._ramp = None
            self.limit_active = False

    def _trip(self, code: int) -> None:
        """Over-current: power stage off at once, then the fault (no ramp is possible)."""
        self._power(False)
        self.drive.fault_reaction_option = 0
        self._fault(code, ErrorRegisterBit.CURRENT)

    def _fault(self, code: int, register: int) -> None:
        if self.drive.state.is_fault:
            return
        self._react(self.enter_fault(code))
        self.drive.clear_fault_cause()  # the cause is gone once the reaction ran
        self.emcy(code, register)
        if self.drive.state is State.FAULT:
            self._power(False)
        self._refresh_status()

    def _check_following_error(self, now_us: int) -> None:
        values = self.store.values  # per SYNC in csp
        error = abs(values[_FOLLOWING_ERROR_ACTUAL])
        self.following_error = error > values[_FOLLOWING_ERROR_WINDOW]
        if not self.following_error:
            self._following_since_us = None
            return
        if self._following_since_us is None:
            self._following_since_us = now_us
        timeout_us = values[_FOLLOWING_ERROR_TIMEOUT] * 1000
        if now_us - self._following_since_us >= timeout_us:
            self.drive.fault_reaction_option = self.store.get(p.FAULT_REACTION_OPTION, 0)
            self._fault(EmcyCode.FOLLOWING_ERROR, ErrorRegisterBit.DEVICE_PROFILE)

    # --- dictionary rules ------------------------------------------------------------------
    def _on_target_voltage(self, millivolts: int) -> None:
        self._integrate_to(self.clock.now_us)
        self.dac_code = converter_code(millivolts * 1e-3)

    def _on_target_position(self, counts: int) -> None:
        values = self.store.values  # per SYNC in csp (the RPDO)
        demand = min(max(counts, values[_POSITION_LIMIT_LOW]), values[_POSITION_LIMIT_HIGH])
        previous = self._csp_previous_target
        period_us = values[_CYCLE_PERIOD]
        if previous is not None and period_us:
            self._csp_feedforward_m_s = (demand - previous) / od.COUNTS_PER_M / (period_us * 1e-6)
        else:  # the first target, or no cycle configured: the position loop alone
            self._csp_feedforward_m_s = 0.0
        self._csp_previous_target = demand
        if self.power_on and values[_MODE] == _CSP:
            values[_POSITION_DEMAND] = demand

    def _on_mode(self, mode: int) -> None:
        self._integrate_to(self.clock.now_us)
        self.store.set(p.MODES_DISPLAY, 0, mode)
        if self.power_on:
            ramp, holding = self._ramp, self._holding
            self._reset_loops()  # integrators restart from zero
            self._ramp, self._holding = ramp, holding
        self._refresh_status()

    def _install_profile_rules(self) -> None:
        store = self.store
        store.on_write(p.CONTROLWORD, 0, self._on_controlword)
        store.validate(p.MODES_OF_OPERATION, 0, one_of((0, *od.MODES), "modes of operation"))
        store.on_write(p.MODES_OF_OPERATION, 0, self._on_mode)
        store.on_write(od.TARGET_VOLTAGE, 0, self._on_target_voltage)
        store.on_write(p.TARGET_POSITION, 0, self._on_target_position)
        self.install_option_rules()
        store.validate(COMMUNICATION_CYCLE_PERIOD, 0, self._check_cycle_period)

        def only_when_disabled(value) -> None:
            if self.power_on:
                raise SdoAbortError(
                    SdoAbort.CANNOT_STORE_DEVICE_STATE,
                    "motor rated current changes only with the power stage off",
                )

        store.validate(p.MOTOR_RATED_CURRENT, 0, only_when_disabled)
        store.on_write(
            p.MOTOR_RATED_CURRENT,
            0,
            lambda ma: store.set(p.MOTOR_RATED_TORQUE, 0, round(self.params.force_constant * ma)),
        )

        def gain(value: float) -> None:
            if not math.isfinite(value):
                raise SdoAbortError(SdoAbort.INVALID_VALUE, f"gain {value} is not finite")
            if value < 0:
                raise SdoAbortError(SdoAbort.VALUE_TOO_LOW, f"gain {value} < 0")

        for index, sub in (
            (od.CURRENT_LOOP, 1),
            (od.CURRENT_LOOP, 2),
            (od.VELOCITY_LOOP, 1),
            (od.VELOCITY_LOOP, 2),
            (od.POSITION_LOOP, 1),
        ):
            store.validate(index, sub, gain)

    @staticmethod
    def _check_cycle_period(period_us: int) -> None:
        """SYNC instants must be PWM boundaries: the A/D trigger and encoder latch are."""
        if period_us % PWM_US:
            raise SdoAbortError(
                SdoAbort.INVALID_VALUE,
                f"communication cycle period "
                f"{period_us} us is not a multiple of the {PWM_US} us PWM period",
            )


class ReferenceBldcDrive(BldcDrive):
    """The drive integrated sample by sample through the per-step methods (the model the
    held steps of :class:`BldcDrive` are checked against within bounds; see tests and
    bench)."""

    exact_held_steps = False

    def _integrate_to(self, t_us: int) -> None:
        self._integrate_per_call(t_us)


class HeldReferenceBldcDrive(BldcDrive):
    """:class:`BldcDrive`'s model by the per-step methods, its held steps with every check
    row evaluated: the form the fast paths (``_run_periods``, the held steps' bound) must
    match bit for bit (tests/test_bldc_fast_vs_reference.py, bench/bench_bldc.py)."""

    def _integrate_to(self, t_us: int) -> None:
        self._integrate_per_call(t_us)

    def _held_steps(self, periods: int, t_us: int) -> bool:
        return self._held_steps_exact(periods, t_us)
