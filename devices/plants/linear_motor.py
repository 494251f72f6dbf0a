"""Linear motor axis of the two-axis arm motion generator, as a plant.

Source: the motion generator is two identical 3-phase linear motors mounted
perpendicularly (the upper (y) motor's stator rides on the lower (x) motor's
mover), each with a 0.5 um optical encoder, driven by voltage-mode BLDC
drives.  Per axis, in the drive's DC-equivalent (commutated) frame:

    electrical:  u - K_E v = L di/dt + R i        (L = 10 mH, R = 8 ohm, K_E = 19 V/(m/s))
    force:       F_motor = K_F i                  (K_F = K_E in SI for an ideal motor)
    mechanics:   m dv/dt = K_F i - c v - k x + F_ext,   dx/dt = v
                 (m = 5.8 kg for y, 19.7 kg for x, which carries the whole
                 y motor; c ~ 20 N*s/m; k ~ 0)

`LinearMotorAxis.advance` steps the linear 3-state system [i, x, v] exactly
for a zero-order hold (voltage and external force constant over the step):
the matrix exponential of the augmented system [[A, B], [0, 0]] is computed
once per distinct dt (scipy.linalg.expm) and cached; a call is then 15 plain
float multiply-adds (faster than a numpy matvec at this size).  External
forces that depend on the state (`HandHold`, `FlexibleRod`) are sampled at
the start of the step and held, i.e. the coupling to them is explicit (fine
while their stiffness k satisfies sqrt(k/m)*dt << 1).

End stops (hard mechanical limits `travel_m`): if x leaves the travel after a
step, x is clamped to the stop and v set to 0 (a perfectly inelastic impact).
The electrical state of that step was integrated with the free motion, an
O(dt) error only in the step of the impact.  While the mover rests at a stop
(v = 0) and the net force at the start of the step (K_F i - k x + F_ext)
pushes into it, the step is the exact blocked-mover one instead: x, v stay,
i' = e^(-R dt/L) i + (1 - e^(-R dt/L)) u/R (so a drive pushing against a
stop sees its current settle at exactly U/R, with no phantom back-EMF).

Short-circuit damping: with u = 0 the motor is not force-free; the shorted
winding adds back-EMF damping K_E K_F / R = 19*19/8 = 45 N*s/m to the 20
N*s/m of the guides.  `advance_mechanics` idealises a drive with a fast inner
current loop instead: the motor force is an input and only [x, v] are stepped
(exact ZOH too); force 0 there means a truly force-free mover.

Units: SI throughout -- V, A, ohm, H, m, m/s, N, kg, s; position positive
along the axis.  Only numpy/scipy/stdlib are imported.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

X_AXIS_MASS_KG = 19.7
"""Moving mass of the lower (x) axis: its mover plus the whole y motor."""
Y_AXIS_MASS_KG = 5.8
"""Moving mass of the upper (y) axis: its mover only."""


@dataclass(frozen=True)
class LinearMotorParameters:
    """One axis: winding L [H], R [ohm], back-EMF constant K_E [V*s/m], force
    constant K_F [N/A] (None: = K_E, the ideal motor), moving mass [kg],
    viscous damping [N*s/m], spring stiffness [N/m], end stops [m]."""

    inductance_h: float = 0.010
    resistance_ohm: float = 8.0
    back_emf_v_s_m: float = 19.0
    force_constant_n_a: float | None = None
    moving_mass_kg: float = Y_AXIS_MASS_KG
    damping_ns_m: float = 20.0
    stiffness_n_m: float = 0.0
    travel_m: tuple[float, float] = (-0.15, 0.15)

    def __post_init__(self) -> None:
        if self.inductance_h <= 0.0 or self.resistance_ohm <= 0.0 or self.moving_mass_kg <= 0.0:
            raise ValueError("inductance, resistance and moving mass must be > 0")
        if self.back_emf_v_s_m < 0.0 or self.damping_ns_m < 0.0 or self.stiffness_n_m < 0.0:
            raise ValueError("back-EMF constant, damping and stiffness must be >= 0")
        if self.force_constant_n_a is not None and self.force_constant_n_a <= 0.0:
            raise ValueError("force constant must be > 0 (or None for K_F = K_E)")
        low_m, high_m = self.travel_m
        if not low_m < high_m:
            raise ValueError("travel_m must be (lower stop, upper stop) with lower < upper")

    @property
    def force_constant(self) -> float:
        """Effective K_F [N/A]: the configured one, or K_E for an ideal motor."""
        if self.force_constant_n_a is None:
            return self.back_emf_v_s_m
        return self.force_constant_n_a


def _zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[float, ...]:
    """Exact ZOH discretisation: row-major [Phi | Gamma] of expm([[A, B], [0, 0]] dt) as floats.

    Shared by every axis in the process, keyed on the exact inputs (A's and B's bits, dt): an
    idle drive stepped at irregular times (the real-time daemon) needs one per partial PWM
    period length, up to 50 per parameter set, each an expm of 0.3 ms or more."""
    a, b = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
    return _zoh_of_bits(a.tobytes(), b.tobytes(), *b.shape, dt_s)


@functools.lru_cache(maxsize=4096)  # about 50 step lengths per parameter set and model
def _zoh_of_bits(a_bits: bytes, b_bits: bytes, n: int, m: int, dt_s: float) -> tuple[float, ...]:
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n] = np.frombuffer(a_bits).reshape(n, n)
    augmented[:n, n:] = np.frombuffer(b_bits).reshape(n, m)
    return tuple(float(value) for value in expm(augmented * dt_s)[:n, :].ravel())


class LinearMotorAxis:
    """One linear motor axis (see module docstring).

    State, plain floats after each step: current_a, position_m, velocity_m_s,
    force_n (motor force K_F * current_a at the end of the step) and
    applied_voltage_v (the voltage held over the last step)."""

    __slots__ = (
        "params",
        "current_a",
        "position_m",
        "velocity_m_s",
        "force_n",
        "applied_voltage_v",
        "_force_constant",
        "_low_m",
        "_high_m",
        "_a",
        "_b",
        "_a_mech",
        "_b_mech",
        "_zoh_by_dt",
        "_mech_by_dt",
        "_dt_s",
        "_coeffs",
        "_blocked_by_dt",
        "_blocked",
        "_mech_dt_s",
        "_mech_coeffs",
    )

    def __init__(
        self, params: LinearMotorParameters = LinearMotorParameters(), position_m: float = 0.0
    ) -> None:
        self.params = params
        p = params
        l_h, m_kg = p.inductance_h, p.moving_mass_kg
        k_f = self._force_constant = p.force_constant
        self._low_m, self._high_m = (float(v) for v in p.travel_m)
        # state [i, x, v], inputs [u, F_ext]
        self._a = np.array(
            [
                [-p.resistance_ohm / l_h, 0.0, -p.back_emf_v_s_m / l_h],
                [0.0, 0.0, 1.0],
                [k_f / m_kg, -p.stiffness_n_m / m_kg, -p.damping_ns_m / m_kg],
            ]
        )
        self._b = np.array([[1.0 / l_h, 0.0], [0.0, 0.0], [0.0, 1.0 / m_kg]])
        # mechanics only: state [x, v], input F_motor + F_ext
        self._a_mech = np.array([[0.0, 1.0], [-p.stiffness_n_m / m_kg, -p.damping_ns_m / m_kg]])
        self._b_mech = np.array([[0.0], [1.0 / m_kg]])
        self._zoh_by_dt: dict[float, tuple[float, ...]] = {}
        self._mech_by_dt: dict[float, tuple[float, ...]] = {}
        self._dt_s = self._mech_dt_s = math.nan
        self._coeffs: tuple[float, ...] = ()
        self._blocked_by_dt: dict[float, tuple[float, float]] = {}
        self._blocked = (math.nan, math.nan)
        self._mech_coeffs: tuple[float, ...] = ()
        self.reset(position_m)

    def reset(self, position_m: float = 0.0) -> None:
        """At rest at position_m [m] (inside the travel), no current, no voltage."""
        if not self._low_m <= position_m <= self._high_m:
            raise ValueError(f"position {position_m} m outside the travel {self.params.travel_m} m")
        self.position_m = float(position_m)
        self.velocity_m_s = 0.0
        self.current_a = 0.0
        self.force_n = 0.0
        self.applied_voltage_v = 0.0

    @property
    def electrical_time_constant_s(self) -> float:
        """L/R of the winding [s] (1.25 ms for the defaults)."""
        return self.params.inductance_h / self.params.resistance_ohm

    def _select_dt(self, dt_s: float) -> None:
        """Make dt_s's cached ZOH coefficients (free and blocked mover) current."""
        coeffs = self._zoh_by_dt.get(dt_s)
        if coeffs is None:
            if not dt_s > 0.0:
                raise ValueError(f"dt_s must be > 0, got {dt_s}")
            coeffs = self._zoh_by_dt[dt_s] = _zoh(self._a, self._b, dt_s)
            decay = math.exp(-dt_s * self.params.resistance_ohm / self.params.inductance_h)
            self._blocked_by_dt[dt_s] = (decay, (1.0 - decay) / self.params.resistance_ohm)
        self._dt_s, self._coeffs, self._blocked = dt_s, coeffs, self._blocked_by_dt[dt_s]

    def advance(self, voltage_v: float, external_force_n: float, dt_s: float) -> None:
        """One exact ZOH step of [i, x, v] with voltage and external force held over dt_s."""
        if dt_s != self._dt_s:
            self._select_dt(dt_s)
        i, x, v = self.current_a, self.position_m, self.velocity_m_s
        u, f = voltage_v, external_force_n
        if v == 0.0 and (x == self._low_m or x == self._high_m):
            push_n = self._force_constant * i - self.params.stiffness_n_m * x + f
            if (push_n <= 0.0) if x == self._low_m else (push_n >= 0.0):
                decay, gain = self._blocked  # resting against the stop
                self.current_a = i = decay * i + gain * u
                self.force_n = self._force_constant * i
                self.applied_voltage_v = u
                return
        p00, p01, p02, g00, g01, p10, p11, p12, g10, g11, p20, p21, p22, g20, g21 = self._coeffs
        i_next = p00 * i + p01 * x + p02 * v + g00 * u + g01 * f
        x_next = p10 * i + p11 * x + p12 * v + g10 * u + g11 * f
        v_next = p20 * i + p21 * x + p22 * v + g20 * u + g21 * f
        if x_next < self._low_m:
            x_next, v_next = self._low_m, 0.0
        elif x_next > self._high_m:
            x_next, v_next = self._high_m, 0.0
        self.current_a, self.position_m, self.velocity_m_s = i_next, x_next, v_next
        self.force_n = self._force_constant * i_next
        self.applied_voltage_v = u

    def advance_mechanics(self, force_n: float, external_force_n: float, dt_s: float) -> None:
        """One exact ZOH step of [x, v] with the motor force as the input (an idealised
        inner current loop: no winding dynamics, no back-EMF damping).

        Afterwards current_a = force_n / K_F, and applied_voltage_v = R i + K_E v, the
        quasi-static voltage such a loop would apply (L di/dt neglected)."""
        if dt_s == self._mech_dt_s:
            coeffs = self._mech_coeffs
        else:
            coeffs = self._mech_by_dt.get(dt_s)
            if coeffs is None:
                if not dt_s > 0.0:
                    raise ValueError(f"dt_s must be > 0, got {dt_s}")
                coeffs = self._mech_by_dt[dt_s] = _zoh(self._a_mech, self._b_mech, dt_s)
            self._mech_dt_s, self._mech_coeffs = dt_s, coeffs
        p00, p01, g0, p10, p11, g1 = coeffs
        x, v = self.position_m, self.velocity_m_s
        f = force_n + external_force_n
        x_next = p00 * x + p01 * v + g0 * f
        v_next = p10 * x + p11 * v + g1 * f
        if x_next < self._low_m:
            x_next, v_next = self._low_m, 0.0
        elif x_next > self._high_m:
            x_next, v_next = self._high_m, 0.0
        self.position_m, self.velocity_m_s = x_next, v_next
        self.force_n = force_n
        self.current_a = i = force_n / self._force_constant
        self.applied_voltage_v = (
            self.params.resistance_ohm * i + self.params.back_emf_v_s_m * v_next
        )

    def coast(self, load, start_us: int, steps: int, step_us: int) -> None:
        """``steps`` steps of ``advance_mechanics(0.0, load(t_s, x, v), step_us * 1e-6)``
        from ``start_us`` (µs), the external force sampled at each step's start (``load``
        None: no force): the same floats as those calls one by one, on local variables
        (a drive with its power stage off and a world pushing the mover)."""
        dt_s = step_us * 1e-6
        self.advance_mechanics(
            0.0, load(start_us * 1e-6, self.position_m, self.velocity_m_s) if load else 0.0, dt_s
        )
        p00, p01, g0, p10, p11, g1 = self._mech_coeffs
        low_m, high_m = self._low_m, self._high_m
        x, v = self.position_m, self.velocity_m_s
        t = start_us
        for _ in range(steps - 1):
            t += step_us
            f = 0.0 + (load(t * 1e-6, x, v) if load else 0.0)
            x, v = p00 * x + p01 * v + g0 * f, p10 * x + p11 * v + g1 * f
            if x < low_m:
                x, v = low_m, 0.0
            elif x > high_m:
                x, v = high_m, 0.0
        self.position_m, self.velocity_m_s = x, v
        i = self.current_a  # 0.0 / K_F, as the first step left it
        self.applied_voltage_v = self.params.resistance_ohm * i + self.params.back_emf_v_s_m * v

    def encoder_counts(self, counts_per_m: float = 2e6) -> int:
        """Quadrature count of the real position, floor(x * counts_per_m) (0.5 um/count by default).

        Rounded towards -inf, like a counter that steps at each grating edge:
        every count is one full 0.5 um wide on both sides of 0 (truncation would
        make count 0 twice as wide).  x is a float, so a position exactly on an
        edge may land on either side by one rounding error."""
        return math.floor(self.position_m * counts_per_m)


class HandHold:
    """An operator's hand holds the lever at hold_position_m until release_s, then lets go.

    Modelled as a stiff spring-damper to the hold point, F = -k (x - x_hold) - c v,
    and F = 0 from release_s on (used for "lever released at about 8 cm")."""

    __slots__ = ("hold_position_m", "release_s", "stiffness_n_m", "damping_ns_m")

    def __init__(
        self,
        hold_position_m: float,
        release_s: float,
        stiffness_n_m: float = 2000.0,
        damping_ns_m: float = 100.0,
    ) -> None:
        self.hold_position_m = float(hold_position_m)
        self.release_s = float(release_s)
        self.stiffness_n_m = float(stiffness_n_m)
        self.damping_ns_m = float(damping_ns_m)

    def force_n(self, t_s: float, position_m: float, velocity_m_s: float) -> float:
        """Force of the hand on the lever [N]."""
        if t_s >= self.release_s:
            return 0.0
        return (
            -self.stiffness_n_m * (position_m - self.hold_position_m)
            - self.damping_ns_m * velocity_m_s
        )


class HandForce:
    """A scheduled force (an operator pushing the lever): (t_s, force_n) breakpoints,
    linear interpolation between them, 0 before the first and after the last."""

    __slots__ = ("_times_s", "_forces_n")

    def __init__(self, profile: list[tuple[float, float]]) -> None:
        if not profile:
            raise ValueError("profile needs at least one (t_s, force_n) breakpoint")
        self._times_s = [float(t) for t, _ in profile]
        self._forces_n = [float(f) for _, f in profile]
        if any(later < earlier for earlier, later in zip(self._times_s, self._times_s[1:])):
            raise ValueError("profile times must be non-decreasing")

    def force_n(self, t_s: float, position_m: float = 0.0, velocity_m_s: float = 0.0) -> float:
        """Scheduled force at t_s [N]; position and velocity are ignored."""
        times = self._times_s
        if t_s < times[0] or t_s > times[-1]:
            return 0.0
        j = bisect.bisect_right(times, t_s)
        if j == len(times):
            return self._forces_n[-1]
        t0, t1 = times[j - 1], times[j]
        f0, f1 = self._forces_n[j - 1], self._forces_n[j]
        return f0 + (f1 - f0) * (t_s - t0) / (t1 - t0)


class FlexibleRod:
    """A flexible rod whose far end a slow rotary motor drives around a circle; the
    near end is attached to the XY lever tip.

    End:   p_end(t) = center + r (cos wt, sin wt),  w = 2 pi f (counter-clockwise)
    Force on the tip: F = k_rod (p_end - p_tip) - c_rod (v_tip - v_end), per axis.

    Why the defaults (k_rod = 20 N/m, f = 0.5 Hz, c_rod = 0, r = 5 cm): with the
    motor force-free (`advance_mechanics`, force 0) each axis is m x'' + c x' +
    k x = k p(t), so the tip amplitude per end amplitude is

        |X/P| = k / sqrt((k - m w^2)^2 + (c w)^2)

    (rod damping c_rod would add j w c_rod to the numerator and to c).  With
    c = 20 N*s/m on both axes and w = pi rad/s the drive is above both
    resonances (sqrt(k/m) = 1.0 and 1.9 rad/s), so the mass dominates:
    |X/P| = 0.108 for x (19.7 kg), 0.274 for y (5.8 kg), a y-major ellipse with
    extent ratio 2.5 (principal-axis ratio about 3.5; the axes' different phase
    lags, -160 deg and -121 deg, tilt the major axis about 15 deg off y).
    Adding 13.9 kg to y makes both masses 19.7 kg: both axes then have the same
    transfer function and the trace is a circle (ratio 1).  A stiffer rod moves
    towards resonance and tilts the ellipse more; a much stiffer one (k >> m w^2)
    makes the tip follow the circle and the ratio tends to 1."""

    __slots__ = (
        "center_xy_m",
        "radius_m",
        "frequency_hz",
        "stiffness_n_m",
        "damping_ns_m",
        "_omega_rad_s",
        "_end_speed_m_s",
    )

    def __init__(
        self,
        center_xy_m: tuple[float, float] = (0.0, 0.0),
        radius_m: float = 0.05,
        frequency_hz: float = 0.5,
        stiffness_n_m: float = 20.0,
        damping_ns_m: float = 0.0,
    ) -> None:
        self.center_xy_m = (float(center_xy_m[0]), float(center_xy_m[1]))
        self.radius_m = float(radius_m)
        self.frequency_hz = float(frequency_hz)
        self.stiffness_n_m = float(stiffness_n_m)
        self.damping_ns_m = float(damping_ns_m)
        self._omega_rad_s = 2.0 * math.pi * self.frequency_hz
        self._end_speed_m_s = self.radius_m * self._omega_rad_s  # r w

    def end_xy_m(self, t_s: float) -> tuple[float, float]:
        """Position of the driven far end [m]."""
        angle = self._omega_rad_s * t_s
        return (
            self.center_xy_m[0] + self.radius_m * math.cos(angle),
            self.center_xy_m[1] + self.radius_m * math.sin(angle),
        )

    def force_x_n(self, t_s: float, x_m: float, vx_m_s: float) -> float:
        """x component of the rod's force on the lever tip [N]: a drive's load at its PWM
        rate takes only its own axis (the force is separable per axis)."""
        angle = self._omega_rad_s * t_s
        end_x = self.center_xy_m[0] + self.radius_m * math.cos(angle)
        end_vx = -self._end_speed_m_s * math.sin(angle)
        return self.stiffness_n_m * (end_x - x_m) - self.damping_ns_m * (vx_m_s - end_vx)

    def force_y_n(self, t_s: float, y_m: float, vy_m_s: float) -> float:
        """y component of the rod's force on the lever tip [N] (see :meth:`force_x_n`)."""
        angle = self._omega_rad_s * t_s
        end_y = self.center_xy_m[1] + self.radius_m * math.sin(angle)
        end_vy = self._end_speed_m_s * math.cos(angle)
        return self.stiffness_n_m * (end_y - y_m) - self.damping_ns_m * (vy_m_s - end_vy)

    def force_xy_n(
        self, t_s: float, x_m: float, y_m: float, vx_m_s: float, vy_m_s: float
    ) -> tuple[float, float]:
        """Force of the rod on the lever tip [N], (fx, fy)."""
        return self.force_x_n(t_s, x_m, vx_m_s), self.force_y_n(t_s, y_m, vy_m_s)


class XYStage:
    """The two perpendicular axes carrying the lever tip.

    Dynamically decoupled: x moves the whole y assembly (hence its 19.7 kg), y
    moves only its own mover (5.8 kg) along guides that sit on the x mover.
    With ideal (rigid, perpendicular) linear guides a force along one axis
    does no work along the other and the guides take all cross forces, so
    each axis obeys its own 1-D equation; the only interaction is the y
    assembly counted in the x moving mass.  (Real guides add friction cross
    terms and a slight non-orthogonality, not modelled.)  Tip position =
    (x mover, y mover)."""

    __slots__ = ("x_axis", "y_axis")

    def __init__(self, x_axis: LinearMotorAxis, y_axis: LinearMotorAxis) -> None:
        self.x_axis = x_axis
        self.y_axis = y_axis

    @property
    def tip_xy_m(self) -> tuple[float, float]:
        """Lever tip position (x, y) [m]."""
        return (self.x_axis.position_m, self.y_axis.position_m)

    @property
    def tip_velocity_xy_m_s(self) -> tuple[float, float]:
        """Lever tip velocity (vx, vy) [m/s]."""
        return (self.x_axis.velocity_m_s, self.y_axis.velocity_m_s)

    def advance(
        self,
        voltage_xy_v: tuple[float, float],
        external_force_xy_n: tuple[float, float],
        dt_s: float,
    ) -> None:
        """Both axes one `LinearMotorAxis.advance` step."""
        self.x_axis.advance(voltage_xy_v[0], external_force_xy_n[0], dt_s)
        self.y_axis.advance(voltage_xy_v[1], external_force_xy_n[1], dt_s)

    def advance_mechanics(
        self, force_xy_n: tuple[float, float], external_force_xy_n: tuple[float, float], dt_s: float
    ) -> None:
        """Both axes one `LinearMotorAxis.advance_mechanics` step (idealised current loops)."""
        self.x_axis.advance_mechanics(force_xy_n[0], external_force_xy_n[0], dt_s)
        self.y_axis.advance_mechanics(force_xy_n[1], external_force_xy_n[1], dt_s)
