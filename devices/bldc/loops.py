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
fast path ``_integrate_to`` (plain periods in ``_run_periods``, held stretches checked
by a bound) and the method-per-step reference ``_integrate_per_call`` must give the
same floats in the same order (tests/test_bldc_fast_vs_reference.py; the goldens of
the BLDC scenarios depend on it); the per-period and per-SYNC code reads
``store.values`` with keys built once (the per-cycle form of ``store.get``).
docs/bldc_drive_cost.md says what each form costs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from devices.bldc.electronics import (
    CODE_MAX,
    CODE_MIN,
    LSB_V,
    code_volts,
    converter_code,
)
from devices.bldc.pwm import KERNEL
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
# the dictionary keys the loops read (built once: a values lookup, no tuple each time)
_MODE = (p.MODES_OF_OPERATION, 0)
_RATED_CURRENT, _MAX_CURRENT = (p.MOTOR_RATED_CURRENT, 0), (p.MAX_CURRENT, 0)
_SENSOR_SCALE, _TRIP_LEVEL = (od.CURRENT_SENSE, 1), (od.CURRENT_SENSE, 5)
_CURRENT_KP, _CURRENT_KI = (od.CURRENT_LOOP, 1), (od.CURRENT_LOOP, 2)
_MAX_TORQUE, _TARGET_TORQUE = (p.MAX_TORQUE, 0), (p.TARGET_TORQUE, 0)
_POSITION_DEMAND, _TARGET_VELOCITY = (p.POSITION_DEMAND, 0), (p.TARGET_VELOCITY, 0)
_POSITION_GAIN = (od.POSITION_LOOP, 1)
_VELOCITY_KP, _VELOCITY_KI = (od.VELOCITY_LOOP, 1), (od.VELOCITY_LOOP, 2)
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


class HeldMaps(NamedTuple):
    """A held stretch's precomputed rows (``DriveLoops._build_held_maps``): for the checks
    at every boundary, the current rows (group 0) and the PI command rows (group 1).

    The deviation basis of ``bounds``: i, x, v, then the stage and the duty (voltage
    mode) or the PI integral less R i + K_E v, the sample and the reference less i
    (current loop), then the force: near a steady state these are small, so the bound
    is close to the rows' real largest magnitude."""

    bounds: tuple  # per group, per column of the deviation basis: the largest magnitude
    slack: tuple  # per group: the rounding slack per unit of the state's magnitude
    columns: tuple  # per group, per column of the state vector: numpy, one row a boundary
    final: list  # the rows of i, x, v, stage[, integral, sample, command] at the end
    resistance_ohm: float  # R and K_E of the deviation basis
    back_emf_v_s_m: float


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
        self._stop_args = (None, ())  # (motor._blocked, the kernel's blocked argument)

    @property
    def mode(self) -> int:
        return self.store.values[_MODE]

    @property
    def rated_current_a(self) -> float:
        return self.store.values[_RATED_CURRENT] * 1e-3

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
    #: step the periods after a velocity-loop interval's first one exactly by precomputed
    #: matrices instead of one at a time (``_held_steps``; ReferenceBldcDrive: False)
    exact_held_steps = True
    #: the PWM kernel (``devices.bldc.pwm``): whole periods and held-stretch bounds, compiled
    #: or its pure-Python twin (the same bits)
    pwm_kernel = KERNEL

    def _integrate_to(self, t_us: int) -> None:
        """Run PWM periods (and the loops due in them) from the plant's time up to ``t_us``.

        The same float operations in the same order as :meth:`_integrate_per_call` (kept in
        :class:`HeldReferenceBldcDrive`): whole periods with the power stage on run in
        ``_run_periods`` on local variables (end stops included); a partial period and a
        period that may trip go through the per-step methods (``_period``); with the power stage
        off the mover coasts under the load (``LinearMotorAxis.coast``)."""
        t = self._plant_us
        if t >= t_us or (not self.power_on and self._coast_at_rest(t, t_us)):
            return
        motor, stage = self.motor, self.stage
        pwm_s = PWM_US * 1e-6
        while t < t_us:
            if (
                t % PWM_US == 0
                and t_us - t >= PWM_US
                and self.power_on
                and motor._dt_s == pwm_s
                and stage.bandwidth_hz > 0
            ):
                reached = self._run_periods(t, t_us)
                if reached != t:
                    t = reached
                    continue
            elif not self.power_on and t % PWM_US == 0 and t_us - t >= PWM_US:
                periods = (t_us - t) // PWM_US  # stage off: the mover coasts under the load
                motor.coast(self.load, t, periods, PWM_US)
                t += periods * PWM_US
                continue
            t = self._period(t, t_us)
        self._plant_us = t

    def _integrate_per_call(self, t_us: int) -> None:
        """The reference: one method call per PWM boundary, stage and motor step (and,
        unless ``exact_held_steps`` is off, the held steps where ``_period`` takes them)."""
        t = self._plant_us
        while t < t_us:
            t = self._period(t, t_us)
        self._plant_us = t

    def _period(self, t: int, t_us: int) -> int:
        """From ``t`` to the next PWM boundary (or ``t_us``) by the per-step methods; after
        the first period of a velocity-loop interval, the rest of the interval (up to
        ``t_us``) by ``_held_steps`` if they apply. Returns the plant's new time."""
        motor, stage = self.motor, self.stage
        if t % PWM_US == 0:
            self._pwm_boundary(t)
        end = min((t // PWM_US + 1) * PWM_US, t_us)
        dt_s = (end - t) * 1e-6
        load = self.load
        force = load(t * 1e-6, motor.position_m, motor.velocity_m_s) if load else 0.0
        if not self.power_on:
            motor.advance_mechanics(0.0, force, dt_s)
            return end
        held = (
            self.exact_held_steps
            and t % VELOCITY_LOOP_US == 0
            and end - t == PWM_US
            and stage.bandwidth_hz > 0
            and dt_s == motor._dt_s
            and not (
                motor.velocity_m_s == 0.0 and motor.position_m in (motor._low_m, motor._high_m)
            )
            and self._ramp is None
            and not self._sls_override
        )
        motor.advance(stage.mean_over(dt_s), force, dt_s)
        if held:
            periods = (min(t_us, t + VELOCITY_LOOP_US) - end) // PWM_US
            if periods >= 1 and self._held_steps(periods, end):
                end += periods * PWM_US
        return end

    def _run_periods(self, t: int, t_us: int) -> int:
        """Whole PWM periods from ``t`` (a PWM boundary, power stage on, the motor's step
        map the period's) to the end of the velocity-loop interval or ``t_us``: what
        ``_period`` does, with the A/D sample, current PI or held duty, stage lag and motor
        step of ``_pwm_boundary``, ``PowerStage.mean_over`` and ``LinearMotorAxis.advance``
        written out on local variables. At a velocity-loop boundary it runs the velocity
        loop and, after the first period, tries the held steps. It stops before a period
        whose sample may trip (``_period`` takes that one); the end stops are the motor's
        (a crossing clamps, at rest on a stop the blocked step). Returns where it stopped
        (``t`` if it did nothing)."""
        motor, stage = self.motor, self.stage
        values = self.store.values
        sensor = values[_SENSOR_SCALE]
        rated = values[_RATED_CURRENT] * 1e-3
        trip_a = values[_TRIP_LEVEL] * 1e-3 * rated
        mode = values[_MODE]
        boundary = t % VELOCITY_LOOP_US == 0
        if boundary:  # from here on the interval's first period is done in this call
            code = round(motor.current_a * sensor / LSB_V)
            code = CODE_MIN if code < CODE_MIN else CODE_MAX if code > CODE_MAX else code
            if abs(code * LSB_V / sensor) > trip_a:
                return t
            self._velocity_loop(control=self._ramp is not None or mode in (_CSV, _CSP))
            if not self.power_on:  # a ramp ended at standstill: the period coasts
                load = self.load
                force = load(t * 1e-6, motor.position_m, motor.velocity_m_s) if load else 0.0
                motor.advance_mechanics(0.0, force, PWM_US * 1e-6)
                return t + PWM_US
        stop = min(t_us, (t // VELOCITY_LOOP_US + 1) * VELOCITY_LOOP_US)
        stop -= (stop - t) % PWM_US
        ramping = self._ramp is not None or self._sls_override
        decay, mean_factor = stage.factors(PWM_US * 1e-6)
        low_m, high_m = motor._low_m, motor._high_m
        blocked = self._stop_args
        if blocked[0] is not motor._blocked:  # the blocked step of the motor's step length
            blocked = self._stop_args = (
                motor._blocked,
                (motor._force_constant, motor.params.stiffness_n_m) + motor._blocked,
            )
        blocked = blocked[1]
        load = self.load if self._load_piece is None else self._kernel_load(t)
        i, x, v = motor.current_a, motor.position_m, motor.velocity_m_s
        # _period's held stretch: not from at rest on a stop
        held = (
            boundary
            and self.exact_held_steps
            and not ramping
            and not (v == 0.0 and (x == low_m or x == high_m))
        )
        a, u = stage.applied_v, motor.applied_voltage_v
        start = t
        kernel = self.pwm_kernel
        if mode == _VOLTAGE and not ramping:
            # the duty is held; only the trip needs the sample, and it cannot trip while
            # |i| is two A/D steps under the trip level (a boundary's was checked above)
            c = stage.duty_volts(self.drive_gain * code_volts(self.dac_code))
            safe_a = trip_a - 2 * LSB_V / sensor
            if held:  # the interval's first period, then the held steps
                t, i, x, v, a, u, broke = kernel.voltage_periods(
                    t, stop, True, 1, i, x, v, a, u, c, safe_a, decay, mean_factor,
                    motor._coeffs, low_m, high_m, blocked, load,
                )  # fmt: skip
                if t != start and not broke:
                    self.limit_active = self.dac_code in (-2048, 2047)
                    self._keep_run(i, x, v, u, a, c)
                    periods = (stop - t) // PWM_US
                    if periods >= 1 and self._held_steps(periods, t):
                        return t + periods * PWM_US
                    t, i, x, v, a, u, broke = kernel.voltage_periods(
                        t, stop, False, -1, i, x, v, a, u, c, safe_a, decay, mean_factor,
                        motor._coeffs, low_m, high_m, blocked, load,
                    )  # fmt: skip
            else:
                t, i, x, v, a, u, broke = kernel.voltage_periods(
                    t, stop, boundary, -1, i, x, v, a, u, c, safe_a, decay, mean_factor,
                    motor._coeffs, low_m, high_m, blocked, load,
                )  # fmt: skip
            if t != start:
                self.limit_active = self.dac_code in (-2048, 2047)
                self._keep_run(i, x, v, u, a, c)
            return t
        if mode == _CST and not ramping:
            torque_limit = min(
                values[_MAX_CURRENT] * 1e-3 * rated,
                values[_MAX_TORQUE] * 1e-3 * rated,
            )
            reference = values[_TARGET_TORQUE] * 1e-3 * rated
            torque_limited = abs(reference) > torque_limit
            reference = max(-torque_limit, min(torque_limit, reference))
        elif mode not in (_CSV, _CSP) and not ramping:
            reference = 0.0  # no mode: hold zero current
        else:
            reference = self.current_reference_a
        own_reference = not ramping and mode not in (_CSV, _CSP)
        kp, ki = values[_CURRENT_KP], values[_CURRENT_KI]
        limit = stage.dc_link_v
        pwm_s = PWM_US * 1e-6
        integral, sample = self._current_integral_v, self._current_sample_a
        c = stage._commanded_v
        t, i, x, v, a, u, c, integral, sample, broke = kernel.current_periods(
            t, stop, 1 if held else -1, i, x, v, a, u, c, integral, sample, reference, sensor,
            trip_a, kp, ki, limit, pwm_s, decay, mean_factor, motor._coeffs, low_m, high_m,
            blocked, load,
        )  # fmt: skip
        if held and t != start and not broke:  # the first period, then the held steps
            self._current_integral_v, self._current_sample_a = integral, sample
            if own_reference:
                self.current_reference_a = reference
                if mode == _CST:
                    self.limit_active = torque_limited
            self._keep_run(i, x, v, u, a, c)
            periods = (stop - t) // PWM_US
            if periods >= 1 and self._held_steps(periods, t):
                return t + periods * PWM_US
            t, i, x, v, a, u, c, integral, sample, broke = kernel.current_periods(
                t, stop, -1, i, x, v, a, u, c, integral, sample, reference, sensor, trip_a,
                kp, ki, limit, pwm_s, decay, mean_factor, motor._coeffs, low_m, high_m, blocked,
                load,
            )  # fmt: skip
        if t != start:
            self._current_integral_v, self._current_sample_a = integral, sample
            if own_reference:
                self.current_reference_a = reference
                if mode == _CST:
                    self.limit_active = torque_limited
            self._keep_run(i, x, v, u, a, c)
        return t

    def _kernel_load(self, t: int):
        """The kernel's ``load`` argument from ``t`` (``pwm.load_force``): the world's
        callable, or with the affine law around ``t`` that ``set_load`` was given (kept
        while its interval lasts; the kernel calls the callable outside it)."""
        load, pieces = self.load, self._load_piece
        if pieces is None or pieces[0] is not load:
            return load
        law, t_s = self._load_law, t * 1e-6
        if law is None or law[0] is not load or not law[1] <= t_s < law[2]:
            piece = pieces[1](t_s)
            if piece is None:
                return load
            law = self._load_law = (load, *piece)
        return law

    def _keep_run(self, i: float, x: float, v: float, u: float, a: float, c: float) -> None:
        """A run's state into the motor and the stage (what ``advance`` leaves: an end stop
        crossed puts the mover on the stop at rest)."""
        motor = self.motor
        if x < motor._low_m:
            x, v = motor._low_m, 0.0
        elif x > motor._high_m:
            x, v = motor._high_m, 0.0
        motor.current_a, motor.position_m, motor.velocity_m_s = i, x, v
        motor.force_n = motor._force_constant * i
        motor.applied_voltage_v = u
        self.stage.applied_v, self.stage._commanded_v = a, c

    def _held_steps(self, periods: int, t_us: int) -> bool:
        """Advance ``periods`` whole PWM periods from ``t_us`` at once, if no clamp can act.

        Voltage mode: the duty is held, the state [i, x, v, stage] goes by the period map's
        power. Current-loop modes: the reference is held (the velocity loop and the torque
        target change only at velocity-loop boundaries and writes), the closed loop
        [i, x, v, stage, PI integral, previous A/D sample] goes by the power of its period
        map, without the A/D and duty quantisation. The load force is sampled at ``t_us``
        and held. Checked at every boundary: the PI command inside the DC link (no
        anti-windup, no duty clamp) and the current below the trip level; end stops: the
        mover must start 1 mm off them at under 0.5 m/s (it cannot cover 1 mm in 1 ms then)
        and end inside. Returns False (nothing changed) otherwise.

        The checks take a bound first: the triangle inequality over the boundaries' rows
        in the deviation basis of ``HeldMaps.bounds`` (stage, duty or integral from
        R i + K_E v, sample and reference from i), plus a slack for the rounding of the
        basis change and of the rows (1e-9 of a bound on the terms, about 1e6 times that
        rounding). Under it every boundary passes; otherwise every boundary's row is
        evaluated as ``_held_steps_exact`` does, so the answer and the state are the same
        bits. The end state is summed left to right, the numpy rows' order."""
        inputs = self._held_inputs(periods, t_us)
        if inputs is None:
            return False
        maps, w, trip, voltage = inputs
        dc_link_v = self.stage.dc_link_v
        state, over_trip, over_dc_link = self.pwm_kernel.held_bound(
            w, maps.bounds, maps.slack, maps.final, maps.resistance_ohm, maps.back_emf_v_s_m,
            trip, dc_link_v,
        )  # fmt: skip
        if over_trip and self._held_rows_exceed(maps, w, 0, trip):
            return False
        if over_dc_link and self._held_rows_exceed(maps, w, 1, dc_link_v):
            return False
        return self._take_held_state(state, voltage)

    @staticmethod
    def _held_rows_exceed(maps, w, group: int, level: float) -> bool:
        """Does any boundary's row of check ``group`` (0 current, 1 PI command) reach
        ``level`` in magnitude? (numpy, elementwise in the fixed order of the terms)"""
        columns = maps.columns[group]
        rows = columns[0] * w[0]
        for column, value in zip(columns[1:], w[1:]):
            rows = rows + column * value
        return bool(abs(rows).max() >= level)

    def _held_steps_exact(self, periods: int, t_us: int) -> bool:
        """``_held_steps`` with every row evaluated (numpy, elementwise, fixed order): the
        form before the bound (HeldReferenceBldcDrive; tests compare the two)."""
        inputs = self._held_inputs(periods, t_us)
        if inputs is None:
            return False
        maps, w, trip, voltage = inputs
        if self._held_rows_exceed(maps, w, 0, trip):
            return False
        if not voltage and self._held_rows_exceed(maps, w, 1, self.stage.dc_link_v):
            return False
        final = maps.final
        columns = [np.array([row[k] for row in final]) for k in range(len(w))]
        rows = columns[0] * w[0]
        for column, value in zip(columns[1:], w[1:]):
            rows = rows + column * value
        return self._take_held_state(rows.tolist(), voltage)

    def _held_inputs(self, periods: int, t_us: int):
        """(maps, state vector, trip level, voltage mode) of a held stretch, or None if the
        mover is near an end stop or fast. Samples the load at ``t_us``."""
        motor, stage = self.motor, self.stage
        x0, v0 = motor.position_m, motor.velocity_m_s
        if not (motor._low_m + 1e-3 < x0 < motor._high_m - 1e-3 and -0.5 < v0 < 0.5):
            return None
        values = self.store.values
        voltage = values[_MODE] == _VOLTAGE
        kp, ki = values[_CURRENT_KP], values[_CURRENT_KI]
        sensor = values[_SENSOR_SCALE]
        trip_a = values[_TRIP_LEVEL] * 1e-3 * (values[_RATED_CURRENT] * 1e-3)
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
        return maps, w, trip_a * 0.999 - LSB_V / sensor, voltage

    def _take_held_state(self, state: list[float], voltage: bool) -> bool:
        """The end of a held stretch (i, x, v, stage[, integral, sample, command]) if it
        ends inside the travel."""
        motor, stage = self.motor, self.stage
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
        integral, sample, reference, F]."""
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
        i_rows, c_rows = [], []
        for _ in range(periods):
            c_at = [sum_fixed(c_row[k] * power[k][col] for k in range(n)) for col in range(n)]
            i_rows.append(tuple(power[0]))
            c_rows.append(tuple(c_at))
            power = times(step, power)
        final = [tuple(power[r]) for r in range(4 if voltage else 6)]
        if not voltage:
            final.append(c_rows[-1])  # the last boundary's command is the held duty

        params = motor.params
        r_ohm, k_e = params.resistance_ohm, params.back_emf_v_s_m

        def deviation_bounds(rows):
            """Per column of the deviation basis (``HeldMaps``), the largest
            magnitude over the boundaries: a, the duty or integral move with R i + K_E v,
            the sample and the reference with i."""
            tied = (3, 4)
            with_i = () if voltage else (5, 6)
            out = []
            for col in range(n):
                values = []
                for row in rows:
                    if col == 0:
                        value = row[0] + sum(r_ohm * row[j] for j in tied)
                        value += sum(row[j] for j in with_i)
                    elif col == 2:
                        value = row[2] + sum(k_e * row[j] for j in tied)
                    else:
                        value = row[col]
                    values.append(abs(value))
                out.append(max(values))
            return tuple(out)

        def slack(rows):
            largest = max(abs(value) for row in rows for value in row)
            return 1e-9 * largest * (1.0 + r_ohm + k_e) ** 2

        return HeldMaps(
            (deviation_bounds(i_rows), deviation_bounds(c_rows)),
            (slack(i_rows), slack(c_rows)),
            tuple(
                tuple(np.array([row[col] for row in rows]) for col in range(n))
                for rows in (i_rows, c_rows)
            ),
            final,
            r_ohm,
            k_e,
        )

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
        safety = self.safety
        limit = safety.limit_mm_s
        values = self.store.values
        mode = values[_MODE]
        if (
            mode in (_CST, _VOLTAGE)
            and self._ramp is None
            and (limit is not None or self._sls_override)
        ):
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
        elif mode == _CSP:
            target = values[_POSITION_DEMAND]
            reference = (
                values[_POSITION_GAIN] * (target - counts) / od.COUNTS_PER_M
                + self._csp_feedforward_m_s
            )
            if limit is not None or safety.clamping:
                safety.clamp(self._csp_feedforward_m_s * 1e3)  # does the host ask more?
                reference = self._limited(reference, limit)
        else:
            reference = values[_TARGET_VELOCITY] / od.COUNTS_PER_M
            if limit is not None or safety.clamping:
                safety.clamp(reference * 1e3)  # does the host ask more?
                reference = self._limited(reference, limit)
        if (
            limit is not None
            and abs(velocity) * 1e3 > SLS_MARGIN * limit
            and (self._velocity_integral_a * velocity > 0)
        ):
            self._velocity_integral_a = 0.0  # at the safety clamp: brake, do not push on
        error = reference - velocity
        current_limit = values[_MAX_CURRENT] * 1e-3 * (values[_RATED_CURRENT] * 1e-3)
        command, self._velocity_integral_a = pi_step(
            error,
            self._velocity_integral_a,
            values[_VELOCITY_KP],
            values[_VELOCITY_KI],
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
        return self.store.values[_SENSOR_SCALE]

    def _start_ramp(self, deceleration_index: int) -> None:
        decel = self.store.get(deceleration_index, 0) / od.COUNTS_PER_M
        self._ramp = (self.loop_velocity_m_s, decel)
        self._holding = False
        self._velocity_integral_a = 0.0
