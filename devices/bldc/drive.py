"""Virtual PWM BLDC linear-motor drive: CiA 402 servo drive with A/D current feedback.

One node per axis of the two-axis arm motion generator (node 2 = X, 3 = Y).
Objects, units and modes: ``hil.protocols.bldc_drive_od`` (the EDS says the
same). The motor and its mechanics are ``devices.plants.linear_motor``.

Time inside the drive, on the device clock (integer µs):

- the PWM period (50 µs, 20 kHz) is the sub-step: at each period boundary
  the drive decides the duty (from the D/A value in voltage mode, from its
  current PI otherwise) and the plant is integrated exactly over the period
  with the period's mean voltage;
- the velocity and position loops run every 1000 µs of device time;
- at each SYNC the drive latches the encoder (0x6064, and 0x606C from the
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
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from devices.bldc.electronics import (CODE_MAX, CODE_MIN, DUTY_STEPS, LSB_V, PowerStage,
                                      code_volts, converter_code)
from devices.canopen.node import CanopenDevice
from devices.canopen.objects import one_of
from devices.cia402 import FAULT_REACTION_OPTIONS, QUICK_STOP_OPTIONS
from devices.cia402 import DriveStateMachine, Reaction
from devices.plants.linear_motor import Y_AXIS_MASS_KG, LinearMotorAxis, LinearMotorParameters
from devices.safe_motion import (SAFETY_PLC_NODE_PARAM, NotCommissioned, SafeMotion,
                                 SafeMotionDrive)
from hil.clock import DeviceClock
from hil.params import Param, check_params
from hil.protocols import bldc_drive_od as od
from hil.protocols import cia402 as p
from hil.protocols.cia301 import EmcyCode, ErrorRegisterBit, SdoAbort, SdoAbortError
from hil.protocols.cia402 import Mode, State
from hil.protocols.cia402 import Statusword as SW
from hil.protocols.safe_motion import Stop

PWM_US = 1_000_000 // od.PWM_FREQUENCY_HZ


def sum_fixed(terms) -> float:
    """Left-to-right sum (start-up products of the held-step maps)."""
    total = 0.0
    for term in terms:
        total += term
    return total
VELOCITY_LOOP_US = 1000
LIMIT_SWITCH_M = 0.001  # limit switches close this far from the end stops
STANDSTILL_COUNTS_PER_MS = 1  # a ramp has ended when the mover moves less than this

_VOLTAGE, _CSP, _CSV, _CST = od.VOLTAGE_MODE, int(Mode.CYCLIC_SYNC_POSITION), int(
    Mode.CYCLIC_SYNC_VELOCITY), int(Mode.CYCLIC_SYNC_TORQUE)
_REMOTE, _VOLTAGE_ENABLED = int(SW.REMOTE), int(SW.VOLTAGE_ENABLED)
_FOLLOWS, _LIMIT, _FOLLOWING_ERROR = (int(SW.SET_POINT_ACKNOWLEDGE), int(
    SW.INTERNAL_LIMIT_ACTIVE), int(SW.FOLLOWING_ERROR))
_RAMP_STATES = (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE)
SAFETY_STOP_BIT = 1 << 15  # statusword bit 15 (manufacturer-specific): a safety stop is active
SLS_RELEASE = 0.9  # torque/voltage modes: the speed-limit override ends below 90 % of the limit
SLS_MARGIN = 0.97  # velocity references are clamped to 97 % of the limit: loop overshoot room

#: external force on the mover, N: f(t_s, position_m, velocity_m_s)
LoadForce = Callable[[float, float, float], float]
_TRAVEL_M = LinearMotorParameters().travel_m


def pi_step(error: float, integral: float, kp: float, ki: float, limit: float,
            dt_s: float) -> tuple[float, float]:
    """One step of the drive's PI loops: (clamped command, new integral). The integral is
    frozen while the command sits at the limit and the error pushes further out."""
    command = kp * error + integral
    if -limit < command < limit or command * error < 0:
        integral += ki * error * dt_s
    return max(-limit, min(limit, command)), integral


class BldcDrive(SafeMotionDrive, CanopenDevice):
    kind = "bldc_drive"
    protocol = "CANopen CiA 402 (BLDC servo drive)"
    DEFAULT_NODE_IDS = (2, 3)  # X and Y

    #: the cell parameters (``[[device]]`` keys) and what each accepts; also the
    #: constructor's keyword arguments
    PARAMS = {
        "drive_gain": Param(float, od.DEFAULT_DRIVE_GAIN, 0.0, low_open=True, unit="V/V",
                            doc="motor V per D/A V (P-gain limit 9.5, see the EDS)"),
        "moving_mass_kg": Param(float, Y_AXIS_MASS_KG, 0.0, low_open=True, unit="kg",
                                doc="19.7 for the x axis, which carries the y motor"),
        "damping_ns_m": Param(float, 20.0, 0.0, unit="N*s/m"),
        "stiffness_n_m": Param(float, 0.0, 0.0, unit="N/m"),
        "inductance_h": Param(float, 0.010, 0.0, low_open=True, unit="H"),
        "resistance_ohm": Param(float, 8.0, 0.0, low_open=True, unit="ohm"),
        "back_emf_v_s_m": Param(float, 19.0, 0.0, unit="V*s/m"),
        "force_constant_n_a": Param(float, 0.0, 0.0, unit="N/A",
                                    doc="0: equal to the back-EMF constant (ideal motor)"),
        "start_position_m": Param(float, 0.0, *_TRAVEL_M, unit="m", doc="inside the travel"),
        "bandwidth_hz": Param(float, 2500.0, 0.0, low_open=True, unit="Hz",
                              doc="first-order lag of the power stage's applied voltage"),
        "safety_plc_node": SAFETY_PLC_NODE_PARAM,
    }

    def __init__(self, node_id: int, clock: DeviceClock, *, serial_number: int | None = None,
                 **params):
        """``params``: :attr:`PARAMS` (a bad one raises a ValueError naming it)."""
        params = check_params(self.PARAMS, params)
        super().__init__(node_id, clock, serial_number)
        self.params = LinearMotorParameters(
            inductance_h=params["inductance_h"], resistance_ohm=params["resistance_ohm"],
            back_emf_v_s_m=params["back_emf_v_s_m"],
            force_constant_n_a=params["force_constant_n_a"] or None,
            moving_mass_kg=params["moving_mass_kg"], damping_ns_m=params["damping_ns_m"],
            stiffness_n_m=params["stiffness_n_m"])
        self.drive_gain = params["drive_gain"]
        self.bandwidth_hz = params["bandwidth_hz"]
        self.motor = LinearMotorAxis(self.params, params["start_position_m"])
        self.load: LoadForce | None = None  # the world's force on the mover
        self._held_maps: dict = {}
        self._plant_us = clock.now_us
        self.safety = NotCommissioned()  # until the SRDO engine and the loops exist
        self.firmware_reset()
        self._install_profile_rules()
        self.safety = SafeMotion(self, params["safety_plc_node"])

    # --- firmware state -----------------------------------------------------------
    def firmware_reset(self) -> None:
        """Power-on state of the firmware; the mover stays where it is."""
        self.store.set(od.POWER_STAGE, 1, self.drive_gain)
        self.stage = PowerStage(od.DC_LINK_MV / 1000, self.bandwidth_hz)
        self.drive = DriveStateMachine()
        self.power_on = False
        self.motor.current_a = 0.0
        self.dac_code = 0
        self.adc_pending_code = converter_code(0.0)
        self.fault_code = 0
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

    def _reset_loops(self) -> None:
        self.current_reference_a = 0.0
        self._current_integral_v = 0.0
        self._current_sample_a = 0.0  # the A/D sample of the previous PWM period
        self._velocity_integral_a = 0.0
        self._loop_counts = self.motor.encoder_counts(od.COUNTS_PER_M)
        self._ramp: tuple[float, float] | None = None  # (velocity reference, deceleration)
        self._holding = False  # a ramp ended in quick stop active (option 5/6)
        self._csp_previous_target: int | None = None
        self._csp_feedforward_m_s = 0.0

    @property
    def mode(self) -> int:
        return self.store.values[(p.MODES_OF_OPERATION, 0)]

    @property
    def rated_current_a(self) -> float:
        return self.store.values[(p.MOTOR_RATED_CURRENT, 0)] * 1e-3

    def _per_mille_a(self, index: int, sub: int = 0) -> float:
        return self.store.values[(index, sub)] * 1e-3 * self.rated_current_a

    # --- device hooks ---------------------------------------------------------------
    def firmware_due_us(self, now_us: int) -> int | None:
        """Real time: every tick while the power stage is on (the PWM loop runs) or the
        mover is not at rest; with the stage off, no load force from a world and the
        mover standing where one coasting step leaves it bit for bit, nothing is due
        (``_integrate_to`` then jumps the gap: see ``_at_rest_over``)."""
        if self.power_on or self.load is not None or self.motor.velocity_m_s != 0.0:
            return now_us
        return None if self._at_rest_over(PWM_US * 1e-6) else now_us

    def _at_rest_over(self, dt_s: float) -> bool:
        """Power stage off, no load: does one coasting step of ``dt_s`` leave the motor's
        state exactly as it is (position, velocity, current, force, voltage, bit for bit)?
        It is the step ``_integrate_to`` would take; if it changed anything it is undone
        and False is returned."""
        motor = self.motor
        before = (motor.current_a, motor.position_m, motor.velocity_m_s, motor.force_n,
                  motor.applied_voltage_v)
        motor.advance_mechanics(0.0, 0.0, dt_s)
        after = (motor.current_a, motor.position_m, motor.velocity_m_s, motor.force_n,
                 motor.applied_voltage_v)
        if all(a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
               for a, b in zip(before, after)):
            return True
        (motor.current_a, motor.position_m, motor.velocity_m_s, motor.force_n,
         motor.applied_voltage_v) = before
        return False

    def _coast_at_rest(self, t: int, t_us: int) -> bool:
        """Power off, no load, mover at rest: if every coasting step from ``t`` to ``t_us``
        (a first partial period, whole periods, a last partial one: at most three step
        lengths) leaves the state bit for bit, jump the plant's time to ``t_us``."""
        if self.power_on or self.load is not None or self.motor.velocity_m_s != 0.0:
            return False
        first_end = min((t // PWM_US + 1) * PWM_US, t_us)
        lengths = {first_end - t}
        if t_us - first_end >= PWM_US:
            lengths.add(PWM_US)
        if (t_us - first_end) % PWM_US:
            lengths.add((t_us - first_end) % PWM_US)
        if all(self._at_rest_over(n * 1e-6) for n in lengths):
            self._plant_us = t_us
            return True
        return False

    def step(self, now_us: int) -> None:
        self._integrate_to(now_us)
        self._refresh_status()

    def on_sync_latched(self) -> None:
        now = self.clock.now_us
        self._integrate_to(now)
        counts = self.motor.encoder_counts(od.COUNTS_PER_M)
        if self._last_sync_us is None or now <= self._last_sync_us:
            velocity = 0
        else:
            velocity = round((counts - self._last_sync_counts) * 1e6 / (now - self._last_sync_us))
        self._last_sync_us, self._last_sync_counts = now, counts
        self._sample_encoder(counts, velocity)
        self.safety.report(velocity / od.COUNTS_PER_M * 1000)
        self._publish_current(self.adc_pending_code)
        self.adc_pending_code = converter_code(self.motor.current_a * self._sensor_v_per_a())
        if self.power_on and self.mode == _CSP:
            self._check_following_error(now)

    def world_state(self) -> dict[str, float]:
        m = self.motor
        return {"position_m": m.position_m, "velocity_m_s": m.velocity_m_s,
                "current_a": m.current_a, "force_n": m.force_n,
                "voltage_v": self.stage.applied_v}

    def inject(self, fault: str, **params) -> None:
        if fault == "over_current":
            self._trip(EmcyCode.CONTINUOUS_OVER_CURRENT)
        else:
            super().inject(fault, **params)

    # --- plant and PWM ------------------------------------------------------------
    def _integrate_to(self, t_us: int) -> None:
        """Run PWM periods (and the loops due in them) from the plant's time up to ``t_us``.

        The same float operations in the same order as :meth:`_integrate_per_call`
        (the method-per-step reference kept in :class:`ReferenceBldcDrive`), with the
        dictionary read once per call (nothing writes it inside) and the A/D sample,
        current PI, PWM duty, power-stage lag and motor step of a full period inlined."""
        t = self._plant_us
        if t >= t_us or self._coast_at_rest(t, t_us):
            return
        motor, stage = self.motor, self.stage
        values = self.store.values
        sensor = values[(od.CURRENT_SENSE, 1)]
        rated = values[(p.MOTOR_RATED_CURRENT, 0)] * 1e-3
        trip_a = values[(od.CURRENT_SENSE, 5)] * 1e-3 * rated
        mode = values[(p.MODES_OF_OPERATION, 0)]
        kp, ki = values[(od.CURRENT_LOOP, 1)], values[(od.CURRENT_LOOP, 2)]
        limit = stage.dc_link_v
        if mode == _CST:
            torque_limit = min(values[(p.MAX_CURRENT, 0)] * 1e-3 * rated,
                               values[(p.MAX_TORQUE, 0)] * 1e-3 * rated)
            torque = values[(p.TARGET_TORQUE, 0)] * 1e-3 * rated
            torque_limited = abs(torque) > torque_limit
            torque = max(-torque_limit, min(torque_limit, torque))
        dac_volts = code_volts(self.dac_code)
        dac_limited = self.dac_code in (-2048, 2047)
        pwm_s = PWM_US * 1e-6
        if stage.bandwidth_hz > 0:
            stage.factors(pwm_s)  # cached for the inlined full periods
        load = self.load
        low_m, high_m = motor._low_m, motor._high_m
        k_f = motor._force_constant
        while t < t_us:
            if t % PWM_US == 0 and self.power_on:
                i = motor.current_a
                code = round(i * sensor / LSB_V)
                code = CODE_MIN if code < CODE_MIN else CODE_MAX if code > CODE_MAX else code
                sample_a = code * LSB_V / sensor
                if abs(sample_a) > trip_a:
                    self._trip(EmcyCode.CONTINUOUS_OVER_CURRENT)
                else:
                    if t % VELOCITY_LOOP_US == 0:
                        self._velocity_loop(control=self._ramp is not None or mode in (_CSV, _CSP))
                    if self.power_on:
                        ramping = self._ramp is not None or self._sls_override
                        if mode == _VOLTAGE and not ramping:
                            self.limit_active = dac_limited
                            stage.command(self.drive_gain * dac_volts)
                        else:
                            if mode == _CST and not ramping:
                                self.limit_active = torque_limited
                                self.current_reference_a = torque
                            elif mode not in (_CSV, _CSP) and not ramping:
                                self.current_reference_a = 0.0  # no mode: hold zero current
                            error = self.current_reference_a - self._current_sample_a
                            self._current_sample_a = sample_a
                            integral = self._current_integral_v
                            command = kp * error + integral
                            if -limit < command < limit or command * error < 0:
                                self._current_integral_v = integral + ki * error * pwm_s
                            command = -limit if command < -limit else (
                                limit if command > limit else command)
                            stage._commanded_v = round(
                                command / limit * DUTY_STEPS) * limit / DUTY_STEPS
            end = (t // PWM_US + 1) * PWM_US
            if end > t_us:
                end = t_us
            dt_s = (end - t) * 1e-6
            force = load(t * 1e-6, motor.position_m, motor.velocity_m_s) if load else 0.0
            if not self.power_on:
                motor.advance_mechanics(0.0, force, dt_s)
            elif end - t != PWM_US or stage.bandwidth_hz <= 0 or dt_s != motor._dt_s or (
                    motor.velocity_m_s == 0.0 and motor.position_m in (low_m, high_m)):
                motor.advance(stage.mean_over(dt_s), force, dt_s)
            else:  # a full period of the free mover: PowerStage.mean_over, LinearMotorAxis.advance
                decay, mean_factor = stage._decay[dt_s]
                target = stage._commanded_v
                gap = stage.applied_v - target
                stage.applied_v = target + gap * decay
                u = target + gap * mean_factor
                i, x, v = motor.current_a, motor.position_m, motor.velocity_m_s
                (p00, p01, p02, g00, g01, p10, p11, p12, g10, g11, p20, p21, p22, g20,
                 g21) = motor._coeffs
                i_next = p00 * i + p01 * x + p02 * v + g00 * u + g01 * force
                x_next = p10 * i + p11 * x + p12 * v + g10 * u + g11 * force
                v_next = p20 * i + p21 * x + p22 * v + g20 * u + g21 * force
                if x_next < low_m:
                    x_next, v_next = low_m, 0.0
                elif x_next > high_m:
                    x_next, v_next = high_m, 0.0
                motor.current_a, motor.position_m, motor.velocity_m_s = i_next, x_next, v_next
                motor.force_n = k_f * i_next
                motor.applied_voltage_v = u
                if self.exact_held_steps and t % VELOCITY_LOOP_US < PWM_US:
                    ramping = self._ramp is not None or self._sls_override
                    if self.power_on and not ramping:
                        segment_end = min(t_us, (t // VELOCITY_LOOP_US + 1) * VELOCITY_LOOP_US)
                        periods = (segment_end - end) // PWM_US
                        if periods >= 1 and self._held_steps(
                                periods, mode == _VOLTAGE, end, kp, ki, trip_a, sensor):
                            end += periods * PWM_US
            t = end
        self._plant_us = t

    #: step the periods after a segment's first one (to the next velocity-loop boundary)
    #: exactly by precomputed matrices instead of one at a time (ReferenceBldcDrive: False)
    exact_held_steps = True

    def _held_steps(self, periods: int, voltage: bool, t_us: int, kp: float, ki: float,
                    trip_a: float, sensor: float) -> bool:
        """Advance ``periods`` whole PWM periods from ``t_us`` at once, if no clamp can act.

        Voltage mode: the duty is held, the state [i, x, v, stage] goes by the period map's
        power. Current-loop modes: the reference is held (the velocity loop and the torque
        target change only at velocity-loop boundaries and writes), the closed loop
        [i, x, v, stage, PI integral, previous A/D sample] goes by the power of its period
        map, without the A/D and duty quantisation. The load force is sampled at ``t_us``
        and held. Checked at every boundary from precomputed rows: the PI command inside
        the DC link (no anti-windup, no duty clamp) and the current below the trip level;
        end stops: the mover must start 1 mm off them at under 0.5 m/s (it cannot cover
        1 mm in 1 ms then) and end inside. Returns False (nothing changed) otherwise."""
        motor, stage = self.motor, self.stage
        x0, v0 = motor.position_m, motor.velocity_m_s
        if not (motor._low_m + 1e-3 < x0 < motor._high_m - 1e-3 and -0.5 < v0 < 0.5):
            return False
        key = (voltage, periods, kp, ki, motor._dt_s)
        maps = self._held_maps.get(key)
        if maps is None:
            maps = self._held_maps[key] = self._build_held_maps(voltage, periods, kp, ki)
        load = self.load
        force = load(t_us * 1e-6, x0, v0) if load else 0.0
        i0, a0 = motor.current_a, stage.applied_v
        if voltage:
            w = (i0, x0, v0, a0, stage._commanded_v, force)
        else:
            w = (i0, x0, v0, a0, self._current_integral_v, self._current_sample_a,
                 self.current_reference_a, force)
        columns, n_checks = maps
        rows = columns[0] * w[0]  # every row at once: elementwise numpy, fixed order
        for column, value in zip(columns[1:], w[1:]):
            rows = rows + column * value
        trip = trip_a * 0.999 - LSB_V / sensor
        if abs(rows[:n_checks]).max() >= trip:
            return False
        if not voltage and abs(rows[n_checks:2 * n_checks]).max() >= stage.dc_link_v:
            return False
        state = rows[-7:].tolist()
        if not motor._low_m < state[1] < motor._high_m:
            return False
        motor.current_a, motor.position_m, motor.velocity_m_s = state[0], state[1], state[2]
        motor.force_n = motor._force_constant * state[0]
        stage.applied_v = motor.applied_voltage_v = state[3]
        if not voltage:
            self._current_integral_v, self._current_sample_a = state[4], state[5]
            stage._commanded_v = state[6]
        return True

    def _build_held_maps(self, voltage: bool, periods: int, kp: float, ki: float):
        """The rows of the period map's powers (pure Python products, fixed order).

        Vector voltage: [i, x, v, stage, duty, F]; current loop: [i, x, v, stage,
        integral, sample, reference, F] (plus, in the result, the last PI command)."""
        motor, stage = self.motor, self.stage
        (p00, p01, p02, g00, g01, p10, p11, p12, g10, g11, p20, p21, p22, g20,
         g21) = motor._coeffs
        decay, mean_factor = stage.factors(PWM_US * 1e-6)
        n = 6 if voltage else 8
        # the stage's target c as a row over the vector: the duty, or the PI command
        if voltage:
            c_row = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        else:
            c_row = [0.0, 0.0, 0.0, 0.0, 1.0, -kp, kp, 0.0]
        u_row = [(1 - mean_factor) * c for c in c_row]
        u_row[3] += mean_factor
        step = [[0.0] * n for _ in range(n)]
        for j in range(n):
            step[0][j] = g00 * u_row[j]
            step[1][j] = g10 * u_row[j]
            step[2][j] = g20 * u_row[j]
            step[3][j] = (1 - decay) * c_row[j]
        for row, (a, b, c, g) in enumerate(((p00, p01, p02, g01), (p10, p11, p12, g11),
                                            (p20, p21, p22, g21))):
            step[row][0] += a
            step[row][1] += b
            step[row][2] += c
            step[row][n - 1] += g
        step[3][3] += decay
        if voltage:
            step[4][4] = step[5][5] = 1.0
        else:
            dt = PWM_US * 1e-6
            step[4][4] = 1.0  # integral += ki dt (reference - sample)
            step[4][5] = -ki * dt
            step[4][6] = ki * dt
            step[5][0] = 1.0  # the sample: the current at the boundary
            step[6][6] = step[7][7] = 1.0

        def times(a, b):
            return [[sum_fixed(a[r][k] * b[k][col] for k in range(n)) for col in range(n)]
                    for r in range(n)]

        power = [[float(r == col) for col in range(n)] for r in range(n)]
        checks = []
        for _ in range(periods):
            c_at = [sum_fixed(c_row[k] * power[k][col] for k in range(n)) for col in range(n)]
            checks.append((tuple(power[0]), None if voltage else tuple(c_at)))
            last_c = c_at
            power = times(step, power)
        final = [power[r] for r in range(4 if voltage else 6)]
        final.append(last_c)
        final.extend([0.0] * n for _ in range(7 - len(final)))
        rows = [i_row for i_row, _ in checks]
        if not voltage:
            rows += [c_row for _, c_row in checks]
        rows += final  # the last 7: i, x, v, stage, integral, sample, command
        columns = tuple(np.array([row[col] for row in rows]) for col in range(n))
        return columns, len(checks)

    def _integrate_per_call(self, t_us: int) -> None:
        """The reference: one method call per PWM boundary, stage and motor step."""
        t = self._plant_us
        motor, stage = self.motor, self.stage
        while t < t_us:
            if t % PWM_US == 0:
                self._pwm_boundary(t)
            end = min((t // PWM_US + 1) * PWM_US, t_us)
            dt_s = (end - t) * 1e-6
            load = self.load
            force = load(t * 1e-6, motor.position_m, motor.velocity_m_s) if load else 0.0
            if self.power_on:
                motor.advance(stage.mean_over(dt_s), force, dt_s)
            else:
                motor.advance_mechanics(0.0, force, dt_s)
            t = end
        self._plant_us = t

    def _pwm_boundary(self, t_us: int) -> None:
        """Start of a PWM period: protection sample, loops, new duty."""
        if not self.power_on:
            return
        sample_a = code_volts(converter_code(self.motor.current_a * self._sensor_v_per_a())) / (
            self._sensor_v_per_a())
        trip_a = self._per_mille_a(od.CURRENT_SENSE, 5)
        if abs(sample_a) > trip_a:
            self._trip(EmcyCode.CONTINUOUS_OVER_CURRENT)
            return
        mode = self.mode
        if t_us % VELOCITY_LOOP_US == 0:
            self._velocity_loop(control=self._ramp is not None or mode in (_CSV, _CSP))
            if not self.power_on:
                return
        ramping = self._ramp is not None or self._sls_override
        if mode == _VOLTAGE and not ramping:
            volts = code_volts(self.dac_code)
            self.limit_active = self.dac_code in (-2048, 2047)
            self.stage.command(self.drive_gain * volts)
        else:
            if mode == _CST and not ramping:
                self.current_reference_a = self._torque_reference_a()
            elif mode not in (_CSV, _CSP) and not ramping:
                self.current_reference_a = 0.0  # no mode: hold zero current
            self.stage.command(self._current_loop(sample_a))

    def _current_loop(self, sample_a: float) -> float:
        """The in-drive current PI on the previous period's A/D sample (one period of delay)."""
        error = self.current_reference_a - self._current_sample_a
        self._current_sample_a = sample_a
        command, self._current_integral_v = pi_step(
            error, self._current_integral_v, self.store.get(od.CURRENT_LOOP, 1),
            self.store.get(od.CURRENT_LOOP, 2), self.stage.dc_link_v, PWM_US * 1e-6)
        return command

    def _torque_reference_a(self) -> float:
        limit = min(self._per_mille_a(p.MAX_CURRENT), self._per_mille_a(p.MAX_TORQUE))
        reference = self._per_mille_a(p.TARGET_TORQUE)
        self.limit_active = abs(reference) > limit
        return max(-limit, min(limit, reference))

    def _velocity_loop(self, control: bool) -> None:
        """1 kHz: velocity from the count difference; if ``control``: position loop (csp),
        ramp (quick stop, fault reaction) and velocity PI."""
        counts = self.motor.encoder_counts(od.COUNTS_PER_M)
        moved = counts - self._loop_counts
        self._loop_counts = counts
        dt_s = VELOCITY_LOOP_US * 1e-6
        velocity = moved / od.COUNTS_PER_M / dt_s
        self.loop_velocity_m_s = velocity
        limit = self.safety.limit_mm_s
        if self.mode in (_CST, _VOLTAGE) and self._ramp is None:
            self._speed_limit_override(velocity, limit)
        if not control and not self._sls_override:
            return
        if self._sls_override:
            reference = math.copysign(SLS_MARGIN * limit * 1e-3, velocity)
        elif self._ramp is not None:
            reference, decel = self._ramp
            step = decel * dt_s
            reference = 0.0 if abs(reference) <= step else reference - math.copysign(
                step, reference)
            self._ramp = (reference, decel)
            if (reference == 0.0 and abs(moved) <= STANDSTILL_COUNTS_PER_MS
                    and not self._holding):
                self._ramp_ended()
                if not self.power_on:
                    return
        elif self.mode == _CSP:
            target = self.store.values[(p.POSITION_DEMAND, 0)]
            reference = (self.store.get(od.POSITION_LOOP, 1) * (target - counts)
                         / od.COUNTS_PER_M + self._csp_feedforward_m_s)
            if limit is not None or self.safety.clamping:
                self.safety.clamp(self._csp_feedforward_m_s * 1e3)  # does the host ask more?
                reference = self._limited(reference, limit)
        else:
            reference = self.store.values[(p.TARGET_VELOCITY, 0)] / od.COUNTS_PER_M
            if limit is not None or self.safety.clamping:
                self.safety.clamp(reference * 1e3)  # does the host ask more?
                reference = self._limited(reference, limit)
        if limit is not None and abs(velocity) * 1e3 > SLS_MARGIN * limit and (
                self._velocity_integral_a * velocity > 0):
            self._velocity_integral_a = 0.0  # at the safety clamp: brake, do not push on
        error = reference - velocity
        current_limit = self._per_mille_a(p.MAX_CURRENT)
        command, self._velocity_integral_a = pi_step(
            error, self._velocity_integral_a, self.store.get(od.VELOCITY_LOOP, 1),
            self.store.get(od.VELOCITY_LOOP, 2), current_limit, dt_s)
        self.limit_active = abs(command) >= current_limit
        self.current_reference_a = command

    @staticmethod
    def _limited(reference_m_s: float, limit_mm_s: float | None) -> float:
        if limit_mm_s is None:
            return reference_m_s
        bound = SLS_MARGIN * limit_mm_s * 1e-3
        return max(-bound, min(bound, reference_m_s))

    def _speed_limit_override(self, velocity_m_s: float, limit_mm_s: float | None) -> None:
        """Torque and voltage modes cannot clamp a commanded speed: above the limit the
        drive's velocity loop takes over at the limit, and hands back below 90 % of it."""
        speed_mm_s = abs(velocity_m_s) * 1e3
        override = self._sls_override
        if limit_mm_s is None:
            override = False
        elif speed_mm_s > limit_mm_s:
            override = True
        elif speed_mm_s < SLS_RELEASE * limit_mm_s:
            override = False
        if override != self._sls_override:
            self._sls_override = override
            self._velocity_integral_a = 0.0
            self.safety.set_clamping(override)

    def _sensor_v_per_a(self) -> float:
        return self.store.values[(od.CURRENT_SENSE, 1)]

    # --- measurements -----------------------------------------------------------------
    def _sample_encoder(self, counts: int, velocity: int) -> None:
        values = self.store.values
        values[(p.POSITION_ACTUAL, 0)] = counts
        values[(p.VELOCITY_ACTUAL, 0)] = velocity
        if self.mode != _CSP or not self.power_on:
            values[(p.POSITION_DEMAND, 0)] = counts
        values[(p.FOLLOWING_ERROR_ACTUAL, 0)] = values[(p.POSITION_DEMAND, 0)] - counts
        low, high = self.params.travel_m
        x = self.motor.position_m
        values[(p.DIGITAL_INPUTS, 0)] = (int(x <= low + LIMIT_SWITCH_M)
                                         | int(x >= high - LIMIT_SWITCH_M) << 1)

    def _publish_current(self, code: int) -> None:
        values = self.store.values
        values[(od.CURRENT_SENSE, 2)] = code
        current_a = code * LSB_V / self._sensor_v_per_a()
        per_mille = round(current_a / self.rated_current_a * 1000)
        values[(p.CURRENT_ACTUAL, 0)] = per_mille
        values[(p.TORQUE_ACTUAL, 0)] = per_mille  # force = K_F i: the same fraction of rated
        values[(od.VOLTAGE_ACTUAL, 0)] = round(
            self.stage.applied_v / self.drive_gain * 1000) if self.power_on else 0

    def _refresh_status(self) -> None:
        state = self.drive.state
        sw = state.value[1] | _REMOTE
        if state not in (State.SWITCH_ON_DISABLED, State.NOT_READY_TO_SWITCH_ON):
            sw |= _VOLTAGE_ENABLED
        if state is State.OPERATION_ENABLED:
            mode = self.mode
            if mode in (_CSP, _CSV, _CST):
                sw |= _FOLLOWS
            if mode == _CSP and self.following_error:
                sw |= _FOLLOWING_ERROR
            if self.limit_active or self.safety.clamping:
                sw |= _LIMIT
        if self.safety.stop != Stop.NONE:
            sw |= SAFETY_STOP_BIT
        self.store.values[(p.STATUSWORD, 0)] = sw

    # --- state machine and faults -------------------------------------------------------
    def _on_controlword(self, cw: int) -> None:
        self._integrate_to(self.clock.now_us)
        drive = self.drive
        drive.quick_stop_option = self.store.get(p.QUICK_STOP_OPTION, 0)
        drive.fault_reaction_option = self.store.get(p.FAULT_REACTION_OPTION, 0)
        was_fault = drive.state is State.FAULT
        self._react(drive.on_controlword(cw))
        if was_fault and drive.state is not State.FAULT:
            self.fault_code = 0
            self.store.set(p.ERROR_CODE, 0, 0)
            self.emcy_reset()
        self._refresh_status()

    # --- safety (devices.safe_motion) ---------------------------------------------------
    def apply_safety(self, stop: Stop, limit_mm_s: float | None) -> None:
        """The safety function's demand: ES quick stop, OS halt and hold, or a speed limit."""
        self._integrate_to(self.clock.now_us)
        self.drive.enable_inhibited = stop == Stop.ES
        halt = stop == Stop.OS
        if stop == Stop.ES:
            self._safety_halt = False
            self.drive.quick_stop_option = self.store.get(p.QUICK_STOP_OPTION, 0)
            self._react(self.drive.force_quick_stop())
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

    def _start_ramp(self, deceleration_index: int) -> None:
        decel = self.store.get(deceleration_index, 0) / od.COUNTS_PER_M
        self._ramp = (self.loop_velocity_m_s, decel)
        self._holding = False
        self._velocity_integral_a = 0.0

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
            self._start_ramp(p.PROFILE_DECELERATION if reaction is Reaction.SLOW_DOWN_RAMP
                             else p.QUICK_STOP_DECELERATION)

    def _ramp_ended(self) -> None:
        """Standstill: the state machine completes the stop; quick stop option 5/6
        stays in quick stop active, holding standstill with the velocity loop."""
        self.drive.motion_stopped()
        if self.drive.state in _RAMP_STATES or (
                self._safety_halt and self.drive.state is State.OPERATION_ENABLED):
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
        if self.drive.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        self.fault_code = code
        self.store.set(p.ERROR_CODE, 0, code)
        self._react(self.drive.fault())
        self.drive.clear_fault_cause()  # the cause is gone once the reaction ran
        self.emcy(code, register)
        if self.drive.state is State.FAULT:
            self._power(False)
        self._refresh_status()

    def _check_following_error(self, now_us: int) -> None:
        error = abs(self.store.values[(p.FOLLOWING_ERROR_ACTUAL, 0)])
        window = self.store.get(p.FOLLOWING_ERROR_WINDOW, 0)
        self.following_error = error > window
        if not self.following_error:
            self._following_since_us = None
            return
        if self._following_since_us is None:
            self._following_since_us = now_us
        timeout_us = self.store.get(p.FOLLOWING_ERROR_TIMEOUT, 0) * 1000
        if now_us - self._following_since_us >= timeout_us:
            self.drive.fault_reaction_option = self.store.get(p.FAULT_REACTION_OPTION, 0)
            self._fault(EmcyCode.FOLLOWING_ERROR, ErrorRegisterBit.DEVICE_PROFILE)

    # --- dictionary rules ------------------------------------------------------------------
    def _on_target_voltage(self, millivolts: int) -> None:
        self._integrate_to(self.clock.now_us)
        self.dac_code = converter_code(millivolts * 1e-3)

    def _on_target_position(self, counts: int) -> None:
        low = self.store.get(p.SOFTWARE_POSITION_LIMIT, 1)
        high = self.store.get(p.SOFTWARE_POSITION_LIMIT, 2)
        demand = min(max(counts, low), high)
        previous = self._csp_previous_target
        period_us = self.store.get(0x1006, 0)
        if previous is not None and period_us:
            self._csp_feedforward_m_s = (demand - previous) / od.COUNTS_PER_M / (period_us * 1e-6)
        self._csp_previous_target = demand
        if self.mode == _CSP and self.power_on:
            self.store.values[(p.POSITION_DEMAND, 0)] = demand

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
        store.validate(p.QUICK_STOP_OPTION, 0, one_of(QUICK_STOP_OPTIONS,
                                                     "quick stop option code"))
        store.validate(p.FAULT_REACTION_OPTION, 0, one_of(FAULT_REACTION_OPTIONS,
                                                         "fault reaction option code"))

        def only_when_disabled(value) -> None:
            if self.power_on:
                raise SdoAbortError(SdoAbort.CANNOT_STORE_DEVICE_STATE,
                                    "motor rated current changes only with the power stage off")

        store.validate(p.MOTOR_RATED_CURRENT, 0, only_when_disabled)
        store.on_write(p.MOTOR_RATED_CURRENT, 0, lambda ma: store.set(
            p.MOTOR_RATED_TORQUE, 0, round(self.params.force_constant * ma)))

        def gain(value: float) -> None:
            if not math.isfinite(value):
                raise SdoAbortError(SdoAbort.INVALID_VALUE, f"gain {value} is not finite")
            if value < 0:
                raise SdoAbortError(SdoAbort.VALUE_TOO_LOW, f"gain {value} < 0")

        for index, sub in ((od.CURRENT_LOOP, 1), (od.CURRENT_LOOP, 2), (od.VELOCITY_LOOP, 1),
                           (od.VELOCITY_LOOP, 2), (od.POSITION_LOOP, 1)):
            store.validate(index, sub, gain)


class ReferenceBldcDrive(BldcDrive):
    """The drive integrated sample by sample through the per-step methods (the model the
    fast paths of :class:`BldcDrive` are checked against; see tests and bench)."""

    exact_held_steps = False

    def _integrate_to(self, t_us: int) -> None:
        self._integrate_per_call(t_us)
