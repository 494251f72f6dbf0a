"""The BLDC drive's control loops and PWM stepping (device time, integer µs).

- the PWM period (50 µs, 20 kHz) is the sub-step: at each period boundary
  the drive decides the duty (from the D/A value in voltage mode, from its
  current PI otherwise) and the plant is integrated exactly over the period
  with the period's mean voltage;
- the velocity and position loops run every 1000 µs of device time; ramps
  (quick stop, fault reaction, safety halt) run on the velocity loop down to
  standstill.

:class:`DriveLoops` is a mixin of ``devices.bldc.drive.BldcDrive``: the loops
read the drive's dictionary (``store``), motor, power stage and safety state,
and call back ``_trip`` (over-current) and ``_ramp_ended`` (standstill). The
fast path ``_integrate_to`` and the method-per-step reference
``_integrate_per_call`` must give the same floats in the same order
(tests/test_bldc_fast_vs_reference.py); the per-period code reads
``store.values`` with its keys directly (the per-cycle form of ``store.get``).
"""

from __future__ import annotations

import math

import numpy as np

from devices.bldc.electronics import (
    CODE_MAX,
    CODE_MIN,
    DUTY_STEPS,
    LSB_V,
    code_volts,
    converter_code,
)
from hil.protocols import bldc_drive_od as od
from hil.protocols import cia402 as p
from hil.protocols.cia301 import EmcyCode
from hil.protocols.cia402 import Mode

PWM_US = 1_000_000 // od.PWM_FREQUENCY_HZ


def sum_fixed(terms) -> float:
    """Left-to-right sum (start-up products of the held-step maps)."""
    total = 0.0
    for term in terms:
        total += term
    return total


VELOCITY_LOOP_US = 1000
STANDSTILL_COUNTS_PER_MS = 1  # a ramp has ended when the mover moves less than this

_VOLTAGE, _CSP, _CSV, _CST = (
    od.VOLTAGE_MODE,
    int(Mode.CYCLIC_SYNC_POSITION),
    int(Mode.CYCLIC_SYNC_VELOCITY),
    int(Mode.CYCLIC_SYNC_TORQUE),
)
SLS_RELEASE = 0.9  # torque/voltage modes: the speed-limit override ends below 90 % of the limit
SLS_MARGIN = 0.97  # velocity references are clamped to 97 % of the limit: loop overshoot room


def pi_step(
    error: float, integral: float, kp: float, ki: float, limit: float, dt_s: float
) -> tuple[float, float]:
    """One step of the drive's PI loops: (clamped command, new integral). The integral is
    frozen while the command sits at the limit and the error pushes further out."""
    command = kp * error + integral
    if -limit < command < limit or command * error < 0:
        integral += ki * error * dt_s
    return max(-limit, min(limit, command)), integral


class DriveLoops:
    """Current PI, velocity and position loops, ramps and the PWM stepping of the plant."""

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

    def _at_rest_over(self, dt_s: float) -> bool:
        """Power stage off, no load: does one coasting step of ``dt_s`` leave the motor's
        state exactly as it is (position, velocity, current, force, voltage, bit for bit)?
        It is the step ``_integrate_to`` would take; if it changed anything it is undone
        and False is returned."""
        motor = self.motor
        before = (
            motor.current_a,
            motor.position_m,
            motor.velocity_m_s,
            motor.force_n,
            motor.applied_voltage_v,
        )
        motor.advance_mechanics(0.0, 0.0, dt_s)
        after = (
            motor.current_a,
            motor.position_m,
            motor.velocity_m_s,
            motor.force_n,
            motor.applied_voltage_v,
        )
        if all(
            a == b and math.copysign(1.0, a) == math.copysign(1.0, b) for a, b in zip(before, after)
        ):
            return True
        (
            motor.current_a,
            motor.position_m,
            motor.velocity_m_s,
            motor.force_n,
            motor.applied_voltage_v,
        ) = before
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
            torque_limit = min(
                values[(p.MAX_CURRENT, 0)] * 1e-3 * rated, values[(p.MAX_TORQUE, 0)] * 1e-3 * rated
            )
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
                            command = (
                                -limit
                                if command < -limit
                                else (limit if command > limit else command)
                            )
                            stage._commanded_v = (
                                round(command / limit * DUTY_STEPS) * limit / DUTY_STEPS
                            )
            end = (t // PWM_US + 1) * PWM_US
            if end > t_us:
                end = t_us
            dt_s = (end - t) * 1e-6
            force = load(t * 1e-6, motor.position_m, motor.velocity_m_s) if load else 0.0
            if not self.power_on:
                motor.advance_mechanics(0.0, force, dt_s)
            elif (
                end - t != PWM_US
                or stage.bandwidth_hz <= 0
                or dt_s != motor._dt_s
                or (motor.velocity_m_s == 0.0 and motor.position_m in (low_m, high_m))
            ):
                motor.advance(stage.mean_over(dt_s), force, dt_s)
            else:  # a full period of the free mover: PowerStage.mean_over, LinearMotorAxis.advance
                decay, mean_factor = stage._decay[dt_s]
                target = stage._commanded_v
                gap = stage.applied_v - target
                stage.applied_v = target + gap * decay
                u = target + gap * mean_factor
                i, x, v = motor.current_a, motor.position_m, motor.velocity_m_s
                (p00, p01, p02, g00, g01, p10, p11, p12, g10, g11, p20, p21, p22, g20, g21) = (
                    motor._coeffs
                )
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
                            periods, mode == _VOLTAGE, end, kp, ki, trip_a, sensor
                        ):
                            end += periods * PWM_US
            t = end
        self._plant_us = t

    #: step the periods after a segment's first one (to the next velocity-loop boundary)
    #: exactly by precomputed matrices instead of one at a time (ReferenceBldcDrive: False)
    exact_held_steps = True

    def _held_steps(
        self,
        periods: int,
        voltage: bool,
        t_us: int,
        kp: float,
        ki: float,
        trip_a: float,
        sensor: float,
    ) -> bool:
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
            w = (
                i0,
                x0,
                v0,
                a0,
                self._current_integral_v,
                self._current_sample_a,
                self.current_reference_a,
                force,
            )
        columns, n_checks = maps
        rows = columns[0] * w[0]  # every row at once: elementwise numpy, fixed order
        for column, value in zip(columns[1:], w[1:]):
            rows = rows + column * value
        trip = trip_a * 0.999 - LSB_V / sensor
        if abs(rows[:n_checks]).max() >= trip:
            return False
        if not voltage and abs(rows[n_checks : 2 * n_checks]).max() >= stage.dc_link_v:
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
        (p00, p01, p02, g00, g01, p10, p11, p12, g10, g11, p20, p21, p22, g20, g21) = motor._coeffs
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
        for row, (a, b, c, g) in enumerate(
            ((p00, p01, p02, g01), (p10, p11, p12, g11), (p20, p21, p22, g21))
        ):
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
            return [
                [sum_fixed(a[r][k] * b[k][col] for k in range(n)) for col in range(n)]
                for r in range(n)
            ]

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
            self._sensor_v_per_a()
        )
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
            error,
            self._current_integral_v,
            self.store.get(od.CURRENT_LOOP, 1),
            self.store.get(od.CURRENT_LOOP, 2),
            self.stage.dc_link_v,
            PWM_US * 1e-6,
        )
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
            reference = (
                0.0 if abs(reference) <= step else reference - math.copysign(step, reference)
            )
            self._ramp = (reference, decel)
            if reference == 0.0 and abs(moved) <= STANDSTILL_COUNTS_PER_MS and not self._holding:
                self._ramp_ended()
                if not self.power_on:
                    return
        elif self.mode == _CSP:
            target = self.store.values[(p.POSITION_DEMAND, 0)]
            reference = (
                self.store.get(od.POSITION_LOOP, 1) * (target - counts) / od.COUNTS_PER_M
                + self._csp_feedforward_m_s
            )
            if limit is not None or self.safety.clamping:
                self.safety.clamp(self._csp_feedforward_m_s * 1e3)  # does the host ask more?
                reference = self._limited(reference, limit)
        else:
            reference = self.store.values[(p.TARGET_VELOCITY, 0)] / od.COUNTS_PER_M
            if limit is not None or self.safety.clamping:
                self.safety.clamp(reference * 1e3)  # does the host ask more?
                reference = self._limited(reference, limit)
        if (
            limit is not None
            and abs(velocity) * 1e3 > SLS_MARGIN * limit
            and (self._velocity_integral_a * velocity > 0)
        ):
            self._velocity_integral_a = 0.0  # at the safety clamp: brake, do not push on
        error = reference - velocity
        current_limit = self._per_mille_a(p.MAX_CURRENT)
        command, self._velocity_integral_a = pi_step(
            error,
            self._velocity_integral_a,
            self.store.get(od.VELOCITY_LOOP, 1),
            self.store.get(od.VELOCITY_LOOP, 2),
            current_limit,
            dt_s,
        )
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

    def _start_ramp(self, deceleration_index: int) -> None:
        decel = self.store.get(deceleration_index, 0) / od.COUNTS_PER_M
        self._ramp = (self.loop_velocity_m_s, decel)
        self._holding = False
        self._velocity_integral_a = 0.0
