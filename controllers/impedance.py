"""Active impedance of a linear-motor lever, and metrics of the motion it produces.

Follows the 2-DOF current-control / active-impedance paper: the motor force
(= K_F i, so force control is current control) is commanded so that the lever
feels heavier, more damped and stiffer than it is by (delta_m, delta_c, delta_k):

    F_motor = -(delta_m a + delta_c v + delta_k (x - x_rest)),   i_ref = F_motor / K_F

The position x comes from the encoder in counts (0.5 um per count,
counts_per_m = 2e6).  As in the paper, the velocity is counts per sampling
period (v = delta counts / T) and the acceleration is the difference of
successive velocities (a = delta v / T).  With 0.5 um counts at T = 400 us one
count is 1.25 mm/s and one count of double difference is 3.1 m/s^2, so the
delta_m a term is very noisy; ``accel_cutoff_hz`` adds an optional first-order
low-pass on a (None = raw, as the paper).  The trade-off: a filter with time
constant tau = 1 / (2 pi f_c) lags the acceleration, and for an oscillation at
omega a lagged mass term acts as an extra damping of about
delta_m omega^2 tau (plus the phase error of the mass itself): dissipative for
delta_m > 0, destabilising when delta_m < 0 is used to hide inertia.  Keep f_c
well above the oscillation frequencies of interest.

Also here: the analytic second-order response of a mass-damper-spring
(`second_order_response`), its estimate from a sampled decaying oscillation
(`measured_oscillation`), and the principal axes of a closed 2-D trace
(`ellipse_axis_ratio`, `ellipse_axes`, `ellipse_principal_axes`), used by the
scenario metrics.

Units: kilograms, N s/m, N/m, metres, seconds, newtons, amperes, hertz.
Only numpy and scipy are used.
"""

from __future__ import annotations

import math

import numpy as np

# scipy.signal and scipy.optimize are imported where the analysis uses them: importing
# scipy.signal pulls scipy.stats, whose distributions build their docstrings at import
# (about 1.8 s of CPU), and the host program imports this module at set-up for the
# control law alone.


class ActiveImpedance:
    """Per-cycle active-impedance law: encoder counts in, current reference (A) out.

    After each `step`: ``position_m``, ``velocity_m_s``, ``acceleration_m_s2``
    (filtered when ``accel_cutoff_hz`` is set), ``force_n`` (the force the
    law asks for) and ``current_reference_a`` (force_n / K_F clamped to
    +-current_limit_a; ``saturated`` tells when it was).  The first step has no
    history: velocity and acceleration are 0 until two (three) samples exist.
    """

    def __init__(
        self,
        *,
        delta_mass_kg: float = 0.0,
        delta_damping_ns_m: float = 0.0,
        delta_stiffness_n_m: float = 0.0,
        force_constant_n_a: float = 19.0,
        sample_s: float = 400e-6,
        counts_per_m: float = 2e6,
        rest_position_m: float = 0.0,
        accel_cutoff_hz: float | None = None,
        current_limit_a: float = 10.0,
    ) -> None:
        if (
            force_constant_n_a <= 0.0
            or sample_s <= 0.0
            or counts_per_m <= 0.0
            or current_limit_a <= 0.0
        ):
            raise ValueError(
                "force_constant_n_a, sample_s, counts_per_m and current_limit_a must be > 0"
            )
        if accel_cutoff_hz is not None and accel_cutoff_hz <= 0.0:
            raise ValueError("accel_cutoff_hz must be > 0 or None")
        self.force_constant_n_a = float(force_constant_n_a)
        self.sample_s = float(sample_s)
        self.counts_per_m = float(counts_per_m)
        self.current_limit_a = float(current_limit_a)
        self.accel_cutoff_hz = accel_cutoff_hz
        # First-order low-pass a_f += alpha (a - a_f), the ZOH-exact discretisation of 1 / (tau s +
        # 1).
        self._accel_alpha = (
            1.0
            if accel_cutoff_hz is None
            else 1.0 - math.exp(-2.0 * math.pi * accel_cutoff_hz * sample_s)
        )
        self.delta_mass_kg = float(delta_mass_kg)
        self.delta_damping_ns_m = float(delta_damping_ns_m)
        self.delta_stiffness_n_m = float(delta_stiffness_n_m)
        self.rest_position_m = float(rest_position_m)
        self.reset()

    def set_impedance(
        self,
        *,
        delta_mass_kg: float | None = None,
        delta_damping_ns_m: float | None = None,
        delta_stiffness_n_m: float | None = None,
        rest_position_m: float | None = None,
    ) -> None:
        """Change the impedance set-point while running; None keeps a value.  Applies from the next
        step."""
        if delta_mass_kg is not None:
            self.delta_mass_kg = float(delta_mass_kg)
        if delta_damping_ns_m is not None:
            self.delta_damping_ns_m = float(delta_damping_ns_m)
        if delta_stiffness_n_m is not None:
            self.delta_stiffness_n_m = float(delta_stiffness_n_m)
        if rest_position_m is not None:
            self.rest_position_m = float(rest_position_m)

    def reset(self) -> None:
        """Forget the encoder history (velocity and acceleration restart from 0)."""
        self._previous_counts: int | None = None
        self._previous_velocity_m_s: float | None = None
        self.position_m = 0.0
        self.velocity_m_s = 0.0
        self.acceleration_m_s2 = 0.0
        self.force_n = 0.0
        self.current_reference_a = 0.0
        self.saturated = False

    def step(self, position_counts: int) -> float:
        """One sampling period: current reference in amperes."""
        counts = int(position_counts)
        period = self.sample_s
        position_m = counts / self.counts_per_m
        velocity_m_s, acceleration_m_s2 = 0.0, 0.0
        if self._previous_counts is not None:
            velocity_m_s = (counts - self._previous_counts) / (self.counts_per_m * period)
            if self._previous_velocity_m_s is not None:
                raw_m_s2 = (velocity_m_s - self._previous_velocity_m_s) / period
                acceleration_m_s2 = self.acceleration_m_s2 + self._accel_alpha * (
                    raw_m_s2 - self.acceleration_m_s2
                )
            self._previous_velocity_m_s = velocity_m_s
        self._previous_counts = counts

        force_n = -(
            self.delta_mass_kg * acceleration_m_s2
            + self.delta_damping_ns_m * velocity_m_s
            + self.delta_stiffness_n_m * (position_m - self.rest_position_m)
        )
        current_a = force_n / self.force_constant_n_a
        limit = self.current_limit_a
        self.saturated = abs(current_a) > limit
        current_a = min(limit, max(-limit, current_a))

        self.position_m = position_m
        self.velocity_m_s = velocity_m_s
        self.acceleration_m_s2 = acceleration_m_s2
        self.force_n = force_n
        self.current_reference_a = current_a
        return current_a


def second_order_response(mass_kg: float, damping_ns_m: float, stiffness_n_m: float) -> dict:
    """Free response of m x'' + c x' + k x = 0: frequencies, damping ratio, decay per period.

    decay_ratio is the ratio of successive peaks of the same sign,
    exp(-2 pi zeta / sqrt(1 - zeta^2)); log_decrement is minus its logarithm.
    At zeta >= 1 there is no oscillation: damped frequency 0, decay ratio 0,
    log decrement and damped period infinite.
    """
    if mass_kg <= 0.0 or stiffness_n_m <= 0.0:
        raise ValueError("mass_kg and stiffness_n_m must be > 0")
    omega_n = math.sqrt(stiffness_n_m / mass_kg)
    zeta = damping_ns_m / (2.0 * math.sqrt(stiffness_n_m * mass_kg))
    if zeta < 1.0:
        root = math.sqrt(1.0 - zeta * zeta)
        omega_d = omega_n * root
        log_decrement = 2.0 * math.pi * zeta / root
        decay_ratio = math.exp(-log_decrement)
        period_s = 2.0 * math.pi / omega_d
    else:
        omega_d, log_decrement, decay_ratio, period_s = 0.0, math.inf, 0.0, math.inf
    return {
        "natural_frequency_hz": omega_n / (2.0 * math.pi),
        "damped_frequency_hz": omega_d / (2.0 * math.pi),
        "damping_ratio": zeta,
        "decay_ratio": decay_ratio,
        "log_decrement": log_decrement,
        "damped_period_s": period_s,
    }


def identify_second_order(t_s, x, *, resample_s: float = 0.01) -> dict:
    """Natural frequency and damping ratio of a free response, oscillating or not.

    A sampled free response of m x'' + c x' + k x = 0 obeys
    x_k = c1 x_(k-1) + c2 x_(k-2) exactly, with the discrete poles
    z² − c1 z − c2 = 0 and s = ln(z)/T. A least-squares fit of c1, c2 on the
    trace resampled at ``resample_s`` (poles near 1 at the loop rate make the
    fit ill-conditioned) gives ω_n = |s| and ζ = −Re(s)/|s| for an
    underdamped pair, and for two real poles ω_n = √(s1 s2), ζ = −(s1 + s2)/(2 ω_n):
    so a near-critically damped release, which has no second peak to measure,
    still yields its damping. Assumes the equilibrium is at x = 0.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    grid = np.arange(t[0], t[-1], resample_s)
    if len(grid) < 6:
        raise ValueError("trace too short to identify a second-order response")
    xs = np.interp(grid, t, x)
    regressors = np.column_stack([xs[1:-1], xs[:-2]])
    (c1, c2), *_ = np.linalg.lstsq(regressors, xs[2:], rcond=None)
    z = np.roots([1.0, -c1, -c2]).astype(complex)
    s = np.log(z) / resample_s
    if abs(s[0].imag) > 1e-9:
        omega_n = float(abs(s[0]))
        zeta = float(-s[0].real / omega_n)
    else:
        s1, s2 = float(s[0].real), float(s[1].real)
        omega_n = math.sqrt(max(s1 * s2, 0.0))
        zeta = -(s1 + s2) / (2 * omega_n) if omega_n else math.inf
    return {"natural_frequency_hz": omega_n / (2 * math.pi), "damping_ratio": zeta}


def _noise_sigma(x: np.ndarray) -> float:
    """Robust white-noise level from second differences (a smooth signal barely contributes)."""
    if len(x) < 3:
        return 0.0
    return float(np.median(np.abs(np.diff(x, 2))) / 0.6745 / math.sqrt(6.0))


def _refined_extrema(t: np.ndarray, x: np.ndarray, index: np.ndarray, half_width: int):
    """Sub-sample time and value of each maximum: least-squares parabola over +-half_width samples.

    The window is re-centred on the vertex a few times, so a noisy arg-max
    does not bias it.  Successive peaks of a damped sinusoid are scaled copies
    of each other, so whatever bias a wide window has is the same for every
    peak and cancels in spacings and (about the equilibrium) in ratios.
    """
    times, values = [], []
    for k in index:
        centre = int(k)
        fit = None
        for _ in range(4):
            lo, hi = max(0, centre - half_width), min(len(x), centre + half_width + 1)
            if hi - lo < 3:
                break
            tt = t[lo:hi] - t[centre]
            c2, c1, c0 = np.polyfit(tt, x[lo:hi], 2)
            if not c2 < 0.0:
                break
            vertex = -c1 / (2.0 * c2)
            fit = (t[centre] + vertex, c0 - c1 * c1 / (4.0 * c2))
            shift = int(round(vertex / (t[1] - t[0]))) if len(t) > 1 else 0
            if shift == 0 or abs(vertex) > t[hi - 1] - t[lo]:
                break
            centre = min(len(x) - 1, max(0, centre + shift))
        if fit is None:
            fit = (t[k], x[k])
        times.append(fit[0])
        values.append(fit[1])
    return np.array(times), np.array(values)


def measured_oscillation(
    t_s,
    x,
    *,
    equilibrium: float | None = None,
    min_relative_amplitude: float = 0.02,
    noise_factor: float = 6.0,
) -> dict:
    """Damped frequency and decay ratio of a sampled decaying oscillation, from its successive
    maxima.

    Maxima (and minima, for the equilibrium) are found with a prominence
    threshold of ``noise_factor`` times the estimated noise level and at most
    one per half period, refined to sub-sample precision with a local
    parabola.  The period is the slope of maximum time against maximum index;
    the decay ratio is exp(slope) of log(max - equilibrium) against index
    (amplitude-weighted).  The equilibrium, unless given, is the offset that
    makes maxima and minima decay at one common exponential rate.  Peaks
    smaller than ``min_relative_amplitude`` of the first are ignored.
    Returns frequency_hz (= damped_frequency_hz), damped_period_s,
    decay_ratio, log_decrement, damping_ratio, equilibrium, peak_times_s,
    peak_values, n_peaks, oscillating.  A trace without two successive
    usable maxima (over-damped, or decayed into the noise) gives
    oscillating=False, frequency 0 and decay ratio 0 (the convention of
    `second_order_response` for zeta >= 1) and damping_ratio nan.  For heavily damped, noisy traces
    pass the
    equilibrium when it is known (e.g. the rest position): its estimate
    dominates the decay-ratio error there.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(x, dtype=float)
    if t.shape != y.shape or t.ndim != 1 or len(t) < 5:
        raise ValueError("t_s and x must be 1-D arrays of the same length >= 5")
    dt = float(np.median(np.diff(t)))
    span = float(np.ptp(y))
    if span == 0.0:
        return _no_oscillation(dt, equilibrium, y[-1])
    threshold = max(noise_factor * _noise_sigma(y), 1e-9 * span)

    from scipy.signal import find_peaks

    coarse, _ = find_peaks(y, prominence=threshold)
    if len(coarse) < 2:
        return _no_oscillation(dt, equilibrium, y[-1])
    period_samples = float(np.median(np.diff(coarse)))
    distance = max(1, int(0.6 * period_samples))
    maxima, _ = find_peaks(y, prominence=threshold, distance=distance)
    minima, _ = find_peaks(-y, prominence=threshold, distance=distance)
    half_width = max(1, int(round(0.15 * period_samples)))
    t_max, v_max = _refined_extrema(t, y, maxima, half_width)
    t_min, v_min = _refined_extrema(t, -y, minima, half_width)
    v_min = -v_min

    if equilibrium is None:
        if len(v_min) < 2:
            return _no_oscillation(dt, equilibrium, y[-1])
        equilibrium = _common_decay_equilibrium(t_max, v_max, t_min, v_min)
    amplitude = v_max - equilibrium
    keep = amplitude > max(
        min_relative_amplitude * amplitude[0] if amplitude[0] > 0 else 0.0, threshold
    )
    # Use the leading run of usable maxima only (successive peaks).
    usable = np.cumprod(keep).astype(bool)
    t_max, v_max, amplitude = t_max[usable], v_max[usable], amplitude[usable]
    if len(t_max) < 2:
        return _no_oscillation(dt, equilibrium, y[-1], t_max, v_max)
    # Peak numbers from the spacing, so that a maximum lost in noise does not shift the count.
    index = np.round((t_max - t_max[0]) / float(np.median(np.diff(t_max))))
    period_s = float(np.polyfit(index, t_max, 1)[0])
    log_ratio = float(np.polyfit(index, np.log(amplitude), 1, w=amplitude)[0])
    decay_ratio = math.exp(log_ratio)
    log_decrement = -log_ratio
    damping_ratio = log_decrement / math.sqrt(4.0 * math.pi**2 + log_decrement**2)
    return {
        "frequency_hz": 1.0 / period_s,  # the damped (observed) frequency
        "damped_frequency_hz": 1.0 / period_s,
        "damped_period_s": period_s,
        "decay_ratio": decay_ratio,
        "log_decrement": log_decrement,
        "damping_ratio": damping_ratio,
        "equilibrium": float(equilibrium),
        "peak_times_s": t_max,
        "peak_values": v_max,
        "n_peaks": int(len(t_max)),
        "sample_s": dt,
        "oscillating": True,
    }


def _no_oscillation(dt, equilibrium, last, t_max=(), v_max=()) -> dict:
    """The result for a trace without two successive maxima (over-damped, or decayed into the
    noise)."""
    return {
        "frequency_hz": 0.0,
        "damped_frequency_hz": 0.0,
        "damped_period_s": math.inf,
        "decay_ratio": 0.0,
        "log_decrement": math.inf,
        "damping_ratio": math.nan,
        "equilibrium": float(last if equilibrium is None else equilibrium),
        "peak_times_s": np.asarray(t_max, dtype=float),
        "peak_values": np.asarray(v_max, dtype=float),
        "n_peaks": len(t_max),
        "sample_s": dt,
        "oscillating": False,
    }


def _common_decay_equilibrium(t_max, v_max, t_min, v_min) -> float:
    """Offset x0 for which log(max - x0) and log(x0 - min) fit lines of one common slope in time."""
    low, high = float(np.max(v_min)), float(np.min(v_max))
    if not low < high:
        return 0.5 * (low + high)
    times = np.concatenate([t_max, t_min])
    side = np.concatenate([np.ones(len(t_max)), np.zeros(len(t_min))])
    design = np.column_stack([times, side, 1.0 - side])  # common slope, one intercept per side

    def residual(x0: float) -> float:
        amplitude = np.concatenate([v_max - x0, x0 - v_min])
        log_amplitude = np.log(amplitude)
        weights = amplitude  # log error ~ noise / amplitude
        coef, *_ = np.linalg.lstsq(design * weights[:, None], log_amplitude * weights, rcond=None)
        return float(np.sum((weights * (design @ coef - log_amplitude)) ** 2))

    from scipy.optimize import minimize_scalar

    margin = 1e-9 * (high - low)
    result = minimize_scalar(
        residual,
        bounds=(low + margin, high - margin),
        method="bounded",
        options={"xatol": 1e-12 * max(1.0, abs(high) + abs(low))},
    )
    return float(result.x)


def ellipse_principal_axes(x, y) -> dict:
    """Principal axes of a closed 2-D trace from the covariance of its samples.

    For a trace sampled uniformly along an ellipse's parameter the semi-axes are
    sqrt(2 lambda) of the (population) covariance eigenvalues.  Returns ratio
    (major/minor), major_angle_rad and major_axis_deg (of the major axis from
    +x, in (-90, 90] degrees), semi_major, semi_minor, centre.
    """
    points = np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])
    if len(points) < 3:
        raise ValueError("need at least 3 points")
    centre = points.mean(axis=0)
    eigenvalues, eigenvectors = np.linalg.eigh(np.cov(points - centre, rowvar=False, bias=True))
    minor, major = np.maximum(eigenvalues, 0.0)
    direction = eigenvectors[:, 1]
    angle = math.atan2(direction[1], direction[0])
    if angle <= -math.pi / 2:
        angle += math.pi
    elif angle > math.pi / 2:
        angle -= math.pi
    return {
        "ratio": math.inf if minor == 0.0 else math.sqrt(major / minor),
        "major_angle_rad": angle,
        "major_axis_deg": math.degrees(angle),
        "semi_major": math.sqrt(2.0 * major),
        "semi_minor": math.sqrt(2.0 * minor),
        "centre": (float(centre[0]), float(centre[1])),
    }


def ellipse_axes(x, y) -> tuple[float, float]:
    """(major/minor axis ratio, major axis angle from +x in degrees) of a closed 2-D trace."""
    axes = ellipse_principal_axes(x, y)
    return axes["ratio"], axes["major_axis_deg"]


def ellipse_axis_ratio(x, y) -> float:
    """Major/minor axis ratio of a closed 2-D trace (PCA of its samples); 1 for a circle."""
    return ellipse_principal_axes(x, y)["ratio"]
