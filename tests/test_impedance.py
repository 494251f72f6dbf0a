"""Tests of controllers.impedance (active impedance law and oscillation / trace metrics)."""

import math

import numpy as np
import pytest

from controllers.impedance import (
    ActiveImpedance,
    ellipse_axes,
    ellipse_axis_ratio,
    ellipse_principal_axes,
    measured_oscillation,
    second_order_response,
)

TS = 400e-6
COUNTS_PER_M = 2e6


def test_static_stiffness_force_is_minus_delta_k_times_displacement():
    law = ActiveImpedance(delta_stiffness_n_m=500.0, force_constant_n_a=19.0, rest_position_m=0.001)
    for _ in range(3):
        current = law.step(6000)  # 3 mm, at rest
    assert law.position_m == pytest.approx(0.003)
    assert law.velocity_m_s == 0.0 and law.acceleration_m_s2 == 0.0
    assert law.force_n == pytest.approx(-500.0 * 0.002)
    assert current == pytest.approx(-1.0 / 19.0)


def test_velocity_is_counts_per_period_quantised_in_one_count_steps():
    law = ActiveImpedance(sample_s=TS, counts_per_m=COUNTS_PER_M)
    counts = [0, 3, 7, 7, 6]
    velocities = []
    for c in counts:
        law.step(c)
        velocities.append(law.velocity_m_s)
    one_count_m_s = 1.0 / (COUNTS_PER_M * TS)
    assert one_count_m_s == pytest.approx(1.25e-3)
    np.testing.assert_allclose(np.array(velocities) / one_count_m_s, [0, 3, 4, 0, -1], atol=1e-12)


def test_acceleration_is_the_difference_of_successive_velocities():
    law = ActiveImpedance(delta_mass_kg=2.0)
    for c in [0, 0, 1, 3]:
        law.step(c)
    one_count_m_s2 = 1.0 / (COUNTS_PER_M * TS * TS)
    assert one_count_m_s2 == pytest.approx(3.125)
    assert law.acceleration_m_s2 == pytest.approx(
        one_count_m_s2
    )  # velocities 1 then 2 counts/period
    assert law.force_n == pytest.approx(-2.0 * one_count_m_s2)


def test_first_samples_have_no_velocity_or_acceleration_history():
    law = ActiveImpedance(delta_damping_ns_m=10.0, delta_mass_kg=1.0)
    law.step(1000)  # the lever starts away from 0: no velocity spike
    assert law.velocity_m_s == 0.0 and law.acceleration_m_s2 == 0.0
    law.step(1001)
    assert law.acceleration_m_s2 == 0.0  # one velocity only
    law.reset()
    law.step(5000)
    assert law.velocity_m_s == 0.0


def test_acceleration_low_pass_cuts_count_noise():
    rng = np.random.default_rng(3)
    counts = np.round(rng.normal(0.0, 0.7, 5000)).astype(int)  # lever at rest, +-1 count jitter
    raw = ActiveImpedance()
    filtered = ActiveImpedance(accel_cutoff_hz=20.0)
    raw_a, filtered_a = [], []
    for c in counts:
        raw.step(c)
        filtered.step(c)
        raw_a.append(raw.acceleration_m_s2)
        filtered_a.append(filtered.acceleration_m_s2)
    assert np.std(filtered_a[100:]) < 0.1 * np.std(raw_a[100:])


def test_acceleration_low_pass_passes_a_steady_acceleration():
    law = ActiveImpedance(accel_cutoff_hz=50.0)
    n = np.arange(400)
    counts = np.round(0.5 * 8.0 * (n * TS) ** 2 * COUNTS_PER_M).astype(int)  # 8 m/s^2 from rest
    for c in counts:
        law.step(int(c))
    assert law.acceleration_m_s2 == pytest.approx(8.0, rel=0.05)


def test_set_impedance_takes_effect_at_the_next_step():
    law = ActiveImpedance(delta_stiffness_n_m=100.0)
    law.step(2000)
    assert law.force_n == pytest.approx(-0.1)
    law.set_impedance(delta_stiffness_n_m=300.0, rest_position_m=0.0005)
    assert law.force_n == pytest.approx(-0.1)  # nothing changes until the next sample
    law.step(2000)
    assert law.force_n == pytest.approx(-300.0 * 0.0005)
    law.set_impedance(delta_damping_ns_m=50.0)  # None keeps the others
    law.step(2001)
    assert law.force_n == pytest.approx(-(50.0 * 1.25e-3 + 300.0 * (0.0010005 - 0.0005)))


def test_current_reference_is_clamped_to_the_limit():
    law = ActiveImpedance(delta_stiffness_n_m=1e5, current_limit_a=5.0)
    current = law.step(200000)  # 0.1 m -> 10 kN asked
    assert current == -5.0
    assert law.saturated
    assert law.force_n == pytest.approx(-1e4)


def test_second_order_response_matches_the_analytic_formulas():
    m, c, k = 2.0, 8.0, 800.0
    result = second_order_response(m, c, k)
    wn = math.sqrt(k / m)
    zeta = c / (2.0 * math.sqrt(k * m))
    assert result["natural_frequency_hz"] == pytest.approx(wn / (2 * math.pi))
    assert result["damping_ratio"] == pytest.approx(0.1)
    assert result["damped_frequency_hz"] == pytest.approx(
        wn * math.sqrt(1 - zeta**2) / (2 * math.pi)
    )
    assert result["decay_ratio"] == pytest.approx(
        math.exp(-2 * math.pi * zeta / math.sqrt(1 - zeta**2))
    )
    assert result["log_decrement"] == pytest.approx(-math.log(result["decay_ratio"]))
    # Same-sign peaks of the exact free response are one damped period apart and in that ratio.
    t = np.linspace(0.0, 1.0, 200001)
    sigma, wd = zeta * wn, wn * math.sqrt(1 - zeta**2)
    x = np.exp(-sigma * t) * np.cos(wd * t)
    peaks = [i for i in range(1, len(x) - 1) if x[i - 1] < x[i] >= x[i + 1]]
    assert x[peaks[1]] / x[peaks[0]] == pytest.approx(result["decay_ratio"], rel=1e-6)
    assert t[peaks[1]] - t[peaks[0]] == pytest.approx(result["damped_period_s"], abs=2e-5)


def test_second_order_response_of_an_overdamped_system_does_not_oscillate():
    result = second_order_response(1.0, 100.0, 100.0)
    assert result["damping_ratio"] == pytest.approx(5.0)
    assert result["damped_frequency_hz"] == 0.0 and result["decay_ratio"] == 0.0


def damped_sinusoid(
    frequency_hz, zeta, *, offset=0.0, amplitude=0.01, noise=0.0, seed=0, duration_s=4.0
):
    t = np.arange(0.0, duration_s, TS)
    wd = 2 * math.pi * frequency_hz
    sigma = zeta * wd / math.sqrt(1 - zeta**2)
    rng = np.random.default_rng(seed)
    x = (
        offset
        + amplitude * np.exp(-sigma * t) * np.cos(wd * t + 0.4)
        + noise * rng.standard_normal(len(t))
    )
    return t, x, math.exp(-2 * math.pi * zeta / math.sqrt(1 - zeta**2))


@pytest.mark.parametrize(
    "frequency_hz, zeta, offset, noise, seed",
    [
        (2.0, 0.1, 0.0, 0.0, 0),
        (2.0, 0.05, 0.003, 5e-5, 1),
        (5.0, 0.03, -0.01, 5e-5, 2),
        (1.5, 0.02, 0.0, 1e-4, 3),
    ],
)
def test_measured_oscillation_recovers_frequency_and_decay_within_one_percent(
    frequency_hz, zeta, offset, noise, seed
):
    t, x, decay = damped_sinusoid(frequency_hz, zeta, offset=offset, noise=noise, seed=seed)
    result = measured_oscillation(t, x)
    assert result["frequency_hz"] == result["damped_frequency_hz"]
    assert result["damped_frequency_hz"] == pytest.approx(frequency_hz, rel=0.01)
    assert result["decay_ratio"] == pytest.approx(decay, rel=0.01)
    assert result["damping_ratio"] == pytest.approx(zeta, rel=0.05)
    assert result["equilibrium"] == pytest.approx(offset, abs=1e-4)
    assert result["n_peaks"] >= 3


def test_measured_oscillation_on_encoder_quantised_samples():
    t, x, decay = damped_sinusoid(3.0, 0.05, amplitude=0.005)
    quantised = np.round(x * COUNTS_PER_M) / COUNTS_PER_M
    result = measured_oscillation(t, quantised, equilibrium=0.0)
    assert result["damped_frequency_hz"] == pytest.approx(3.0, rel=0.01)
    assert result["decay_ratio"] == pytest.approx(decay, rel=0.01)


def test_measured_oscillation_reports_an_overdamped_decay_as_not_oscillating():
    t = np.arange(0.0, 3.0, TS)
    # zeta = 0.96: the second peak is 6e-10 of the first, far below the encoder count.
    x = np.round(0.08 * (1 + 7.0 * t) * np.exp(-7.0 * t) * COUNTS_PER_M) / COUNTS_PER_M
    for trace in (x, np.zeros_like(t)):
        result = measured_oscillation(t, trace)
        assert result["oscillating"] is False
        assert result["frequency_hz"] == 0.0 and result["decay_ratio"] == 0.0
    assert measured_oscillation(*damped_sinusoid(2.0, 0.1)[:2])["oscillating"] is True


def test_measured_oscillation_rejects_mismatched_arrays():
    with pytest.raises(ValueError):
        measured_oscillation(np.arange(10.0), np.arange(9.0))


def test_ellipse_axis_ratio_of_a_circle_is_one_and_of_a_3_to_1_ellipse_is_three():
    p = np.linspace(0.0, 2 * math.pi, 1000, endpoint=False)
    assert ellipse_axis_ratio(np.cos(p), np.sin(p)) == pytest.approx(1.0, abs=1e-9)
    angle = math.radians(30.0)
    ex, ey = 3.0 * np.cos(p), np.sin(p)
    x = 0.2 + ex * math.cos(angle) - ey * math.sin(angle)
    y = -0.1 + ex * math.sin(angle) + ey * math.cos(angle)
    assert ellipse_axis_ratio(x, y) == pytest.approx(3.0, rel=1e-9)
    axes = ellipse_principal_axes(x, y)
    assert axes["major_angle_rad"] == pytest.approx(angle, abs=1e-9)
    assert axes["semi_major"] == pytest.approx(3.0) and axes["semi_minor"] == pytest.approx(1.0)
    assert axes["centre"] == pytest.approx((0.2, -0.1))
    ratio, major_axis_deg = ellipse_axes(x, y)
    assert ratio == pytest.approx(3.0) and major_axis_deg == pytest.approx(30.0)


def test_ellipse_major_axis_angle_is_folded_into_minus_90_to_90_degrees():
    p = np.linspace(0.0, 2 * math.pi, 1000, endpoint=False)
    for degrees in (-60.0, 120.0, 89.0):
        angle = math.radians(degrees)
        ex, ey = 2.0 * np.cos(p), np.sin(p)
        x = ex * math.cos(angle) - ey * math.sin(angle)
        y = ex * math.sin(angle) + ey * math.cos(angle)
        expected = (degrees + 90.0) % 180.0 - 90.0
        assert ellipse_axes(x, y)[1] == pytest.approx(expected, abs=1e-6)


def test_release_oscillates_only_with_two_peaks_above_the_noise_and_zeta_below_one():
    import numpy as np

    from controllers.impedance import measured_oscillation
    from hil.host.programs.impedance import oscillates

    t = np.arange(0.0, 3.0, 400e-6)
    rng = np.random.default_rng(2)
    quantum = 0.5e-6  # the drive's position count
    wn = 2 * np.pi * 1.14

    def release(zeta):
        if zeta < 1:
            wd = wn * np.sqrt(1 - zeta**2)
            x = 0.08 * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
        else:  # critically damped
            x = 0.08 * (1 + wn * t) * np.exp(-wn * t)
        x = x + rng.normal(0, 2 * quantum, t.size)
        return np.round(x / quantum) * quantum

    light = release(0.24)
    assert oscillates(measured_oscillation(t, light), light[0], 0.24, 0.24)
    heavy = release(0.96)
    assert not oscillates(measured_oscillation(t, heavy), heavy[0], 0.96, 0.96)
    # what the peak finder returned for the settled tail of the zeta 0.96 release over the bus:
    # three "maxima" a few counts above the equilibrium, 1e-4 of the 7.5 cm excursion
    noise_peaks = {
        "oscillating": True,
        "equilibrium": 4.62e-6,
        "peak_values": np.array([5.75e-6, 5.86e-6, 5.95e-6]),
    }
    assert not oscillates(noise_peaks, 0.0747, 0.96, 0.96)
    critical = release(1.0)
    assert not oscillates(measured_oscillation(t, critical), critical[0], 1.0, 1.0)
    # a clearly oscillating trace still reports none when the fit or the theory says zeta >= 1
    assert not oscillates(measured_oscillation(t, light), light[0], 1.2, 0.24)
    assert not oscillates(measured_oscillation(t, light), light[0], 0.24, 1.05)
