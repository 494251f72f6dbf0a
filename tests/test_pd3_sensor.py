"""Tests of the PD3 3-axis force sensor channel model (devices/plants/pd3_sensor.py)."""

import math

import numpy as np
import pytest

from devices.plants.pd3_sensor import FAULT_PARAMS, Pd3Array, Pd3Channel, Pd3Spec

FS_N = 15.0
IDEAL = Pd3Spec(linearity_fs=0.0, hysteresis_fs=0.0, noise_n=0.0)


def channel(spec=IDEAL, seed=0, **kwargs) -> Pd3Channel:
    return Pd3Channel(spec, rng=np.random.default_rng(seed), **kwargs)


def run(ch: Pd3Channel, forces_n, dt_s=1e-3, t0_s=0.0) -> np.ndarray:
    return np.array([ch.step(f, dt_s, t0_s + (k + 1) * dt_s) for k, f in enumerate(forces_n)])


# --- bandwidth, linearity, hysteresis, rail ------------------------------------


@pytest.mark.parametrize("dt_s", [1e-4, 1e-3, 2.5e-3])
def test_step_response_is_the_exact_first_order_100_hz_response(dt_s):
    ch = channel(sensitivity_mv_per_fs=700.0)
    tau_s = 1.0 / (2.0 * math.pi * 100.0)
    force_n = 10.0
    out_mv = run(ch, [force_n] * round(0.02 / dt_s), dt_s)
    t_s = dt_s * np.arange(1, len(out_mv) + 1)
    expected_mv = 700.0 * force_n / FS_N * (1.0 - np.exp(-t_s / tau_s))
    np.testing.assert_allclose(out_mv, expected_mv, rtol=1e-9, atol=0)


def test_a_zero_step_reads_without_advancing_and_a_negative_one_is_refused():
    ch = channel(sensitivity_mv_per_fs=750.0)
    first_mv = ch.step(6.0, 1e-3, 1e-3)
    assert ch.step(12.0, 0.0, 1e-3) == first_mv  # no time passed: the filter did not move
    with pytest.raises(ValueError, match="dt_s"):
        ch.step(6.0, -1e-3, 0.0)


def test_a_100_hz_sine_comes_out_3_db_down():
    ch = channel(sensitivity_mv_per_fs=600.0)
    dt_s = 1e-5
    t_s = dt_s * np.arange(1, 6001)  # 6 periods
    out_n = np.array(
        [ch.to_newtons(mv) for mv in run(ch, 5.0 * np.sin(2 * np.pi * 100.0 * t_s), dt_s)]
    )
    assert np.abs(out_n[3000:]).max() == pytest.approx(5.0 / math.sqrt(2.0), rel=5e-3)


def quasi_static_loop(ch: Pd3Channel, step_n=0.01):
    """Readings [N] on the rising (-FS -> FS) and falling (FS -> -FS) branch of a triangle
    sweep slow against the 1.6 ms time constant (50 ms per point: the filter has settled)."""
    up_grid = np.arange(-FS_N, FS_N + step_n / 2, step_n)
    sweep = np.concatenate([np.arange(0.0, FS_N, step_n), up_grid[::-1], up_grid])
    readings = np.array([ch.to_newtons(mv) for mv in run(ch, sweep, dt_s=0.05)])
    n = len(up_grid)
    rising = readings[-n:]
    falling = readings[-2 * n : -n][::-1]  # back on the rising grid
    return up_grid, rising, falling


def test_worst_case_channel_meets_the_2_percent_linearity_and_hysteresis_bounds_exactly():
    spec = Pd3Spec(noise_n=0.0)
    ch = channel(spec, nonlinearity=0.02, hysteresis_width_fs=0.02)
    force_n, rising, falling = quasi_static_loop(ch)
    linearity_n = np.abs((rising + falling) / 2 - force_n).max()
    hysteresis_n = (falling - rising).max()
    assert linearity_n <= 0.02 * FS_N + 1e-9
    assert linearity_n == pytest.approx(0.02 * FS_N, rel=1e-3)  # the bound is reached
    assert hysteresis_n == pytest.approx(0.02 * FS_N, rel=1e-9)
    # the deviation peaks at +-FS/sqrt(3); the terminal points are exact
    assert abs(force_n[np.argmax(np.abs((rising + falling) / 2 - force_n))]) == pytest.approx(
        FS_N / math.sqrt(3.0), abs=0.02
    )


@pytest.mark.parametrize("seed", range(8))
def test_drawn_channels_stay_within_the_datasheet_linearity_and_hysteresis(seed):
    ch = channel(Pd3Spec(noise_n=0.0), seed=seed)
    force_n, rising, falling = quasi_static_loop(ch, step_n=0.05)
    mid_line_n = (rising + falling) / 2
    assert np.abs(mid_line_n - force_n).max() <= 0.02 * FS_N
    assert (falling - rising).max() <= 0.02 * FS_N
    assert (falling - rising).max() == pytest.approx(ch.hysteresis_width_fs * FS_N, rel=1e-9)
    # away from the turning points (where the play has not yet taken up its dead band),
    # the mid-line is the terminal-based cubic of the drawn coefficient
    x = force_n / FS_N
    away = np.abs(x) < 1.0 - 1.25 * ch.hysteresis_width_fs  # dg/dx >= 0.9 there
    cubic_n = FS_N * ch.nonlinearity * 1.5 * math.sqrt(3.0) * (x - x**3)
    np.testing.assert_allclose(mid_line_n[away] - force_n[away], cubic_n[away], atol=1e-9)


def test_output_clips_at_the_rail_beyond_rated_force_and_reports_over_range():
    ch = channel(Pd3Spec(), sensitivity_mv_per_fs=800.0)  # noise and nonlinearity on
    assert ch.rail_mv == pytest.approx(1.2 * 800.0)
    assert run(ch, [30.0] * 50)[-1] == ch.rail_mv and ch.over_range
    assert run(ch, [-100.0] * 50)[-1] == -ch.rail_mv and ch.over_range
    reading_mv = run(ch, [16.0] * 50)[-1]  # above rated, below the 18 N rail
    assert abs(reading_mv) < ch.rail_mv and not ch.over_range
    assert ch.to_newtons(reading_mv) == pytest.approx(16.0, abs=0.5)


def test_sensitivities_are_drawn_in_the_datasheet_range_unless_given():
    drawn = [channel(seed=s).sensitivity_mv_per_fs for s in range(200)]
    assert 500.0 <= min(drawn) and max(drawn) <= 900.0
    assert max(drawn) - min(drawn) > 300.0  # drawn over the range, not one value
    assert channel(sensitivity_mv_per_fs=555.0).sensitivity_mv_per_fs == 555.0
    array = Pd3Array(rng=np.random.default_rng(1), sensitivities=[600.0 + i for i in range(9)])
    np.testing.assert_array_equal(array.sensitivities_mv_per_fs, 600.0 + np.arange(9))


def test_overriding_a_parameter_does_not_shift_the_other_draws():
    plain, given = channel(Pd3Spec(), seed=5), channel(Pd3Spec(), seed=5, sensitivity_mv_per_fs=650)
    assert given.nonlinearity == plain.nonlinearity
    assert given.hysteresis_width_fs == plain.hysteresis_width_fs


def test_default_noise_is_10_mn_rms():
    ch = channel(Pd3Spec(linearity_fs=0.0, hysteresis_fs=0.0))
    readings_n = np.array([ch.to_newtons(mv) for mv in run(ch, [3.0] * 20000)])[100:]
    assert readings_n.mean() == pytest.approx(3.0, abs=1e-3)
    assert readings_n.std() == pytest.approx(0.01, rel=0.03)


# --- faults ---------------------------------------------------------------------


def twins(spec=Pd3Spec(), seed=3):
    """Two identical channels (same draws, same noise): one to fault, one reference."""
    return channel(spec, seed=seed), channel(spec, seed=seed)


FORCES_N = 5.0 * np.sin(np.linspace(0.0, 6.0, 400))


def test_disconnected_reads_zero_and_the_daq_sees_the_open_circuit():
    faulty, healthy = twins()
    run(faulty, FORCES_N[:100])
    run(healthy, FORCES_N[:100])
    faulty.inject("disconnected", 0.1)
    out_mv = run(faulty, FORCES_N[100:200], t0_s=0.1)
    run(healthy, FORCES_N[100:200], t0_s=0.1)
    assert np.all(out_mv == 0.0) and faulty.open_circuit and not faulty.over_range
    faulty.clear_fault()  # the element kept sensing: the reading resumes at once
    assert not faulty.open_circuit and faulty.fault is None
    np.testing.assert_array_equal(
        run(faulty, FORCES_N[200:], t0_s=0.2), run(healthy, FORCES_N[200:], t0_s=0.2)
    )


@pytest.mark.parametrize("polarity", [1, -1])
def test_disconnected_may_read_the_rail_which_is_also_over_range(polarity):
    ch = channel(Pd3Spec())
    ch.inject("disconnected", 0.0, reads="rail", polarity=polarity)
    assert np.all(run(ch, FORCES_N[:20]) == polarity * ch.rail_mv)
    assert ch.open_circuit and ch.over_range


def test_peeling_loses_gain_and_drifts_and_the_daq_sees_nothing():
    faulty, healthy = twins(Pd3Spec(noise_n=0.0, hysteresis_fs=0.0))
    faulty.inject("peeling", 0.0, gain=0.6, drift_mv_per_s=5.0)
    out_mv, ref_mv = run(faulty, FORCES_N), run(healthy, FORCES_N)
    t_s = 1e-3 * np.arange(1, len(FORCES_N) + 1)
    np.testing.assert_allclose(out_mv, 0.6 * ref_mv + 5.0 * t_s, rtol=1e-12, atol=1e-9)
    assert not faulty.open_circuit and not faulty.over_range


def test_peeling_drift_starts_at_the_injection_time():
    faulty, healthy = twins(Pd3Spec(noise_n=0.0))
    faulty.inject("peeling", 0.25, gain=1.0, drift_mv_per_s=-8.0)
    out_mv, ref_mv = run(faulty, FORCES_N), run(healthy, FORCES_N)
    t_s = 1e-3 * np.arange(1, len(FORCES_N) + 1)
    np.testing.assert_allclose(out_mv - ref_mv, -8.0 * np.maximum(0.0, t_s - 0.25), atol=1e-9)


def test_stuck_holds_the_last_reading_while_the_force_changes():
    ch = channel(Pd3Spec())
    held_mv = run(ch, FORCES_N[:150])[-1]
    ch.inject("stuck", 0.15)
    assert np.all(run(ch, FORCES_N[150:], t0_s=0.15) == held_mv)
    assert not ch.open_circuit and not ch.over_range


@pytest.mark.parametrize(
    "params, shift_mv", [({"offset_n": 1.5}, 1.5 / 15.0 * 700.0), ({"offset_mv": -40.0}, -40.0)]
)
def test_offset_adds_a_constant_step(params, shift_mv):
    spec = Pd3Spec()
    faulty = channel(spec, seed=9, sensitivity_mv_per_fs=700.0)
    healthy = channel(spec, seed=9, sensitivity_mv_per_fs=700.0)
    faulty.inject("offset", 0.0, **params)
    np.testing.assert_allclose(
        run(faulty, FORCES_N) - run(healthy, FORCES_N), shift_mv, rtol=1e-12, atol=1e-9
    )
    assert not faulty.open_circuit and not faulty.over_range


def test_noise_burst_adds_noise_in_quadrature_and_keeps_the_mean():
    faulty, healthy = twins(Pd3Spec(linearity_fs=0.0, hysteresis_fs=0.0), seed=4)
    faulty.inject("noise_burst", 0.0, rms_n=0.3)
    out_n = np.array([faulty.to_newtons(mv) for mv in run(faulty, [2.0] * 20000)])[100:]
    assert out_n.std() == pytest.approx(math.hypot(0.01, 0.3), rel=0.03)
    assert out_n.mean() == pytest.approx(2.0, abs=0.01)
    assert not faulty.open_circuit and not faulty.over_range


@pytest.mark.parametrize("polarity", [1, -1])
def test_saturated_sits_at_the_rail_which_the_daq_sees_as_over_range(polarity):
    ch = channel(Pd3Spec())
    ch.inject("saturated", 0.0, polarity=polarity)
    assert np.all(run(ch, FORCES_N[:50]) == polarity * ch.rail_mv)
    assert ch.over_range and not ch.open_circuit


def test_a_new_fault_replaces_the_previous_one():
    ch = channel(Pd3Spec())
    ch.inject("disconnected", 0.0)
    ch.inject("offset", 0.0, offset_mv=10.0)
    assert ch.fault == "offset" and not ch.open_circuit


def test_several_channels_faulted_at_once_leave_the_others_untouched():
    faulty, healthy = Pd3Array(rng=np.random.default_rng(7)), Pd3Array(rng=np.random.default_rng(7))
    faulty.channels[1].inject("disconnected", 0.0)
    faulty.channels[4].inject("peeling", 0.0)
    faulty.channel(2, 2).inject("saturated", 0.0, polarity=-1)
    forces = np.outer(FORCES_N[:100], np.linspace(0.5, 1.5, 9))
    out = np.array([faulty.step(f, 1e-3, (k + 1) * 1e-3) for k, f in enumerate(forces)])
    ref = np.array([healthy.step(f, 1e-3, (k + 1) * 1e-3) for k, f in enumerate(forces)])
    untouched = [0, 2, 3, 5, 6, 7]
    np.testing.assert_array_equal(out[:, untouched], ref[:, untouched])
    assert np.all(out[:, 1] == 0.0)
    assert np.all(out[:, 8] == -faulty.channels[8].rail_mv)
    assert np.all(np.abs(out[:, 4] - ref[:, 4]) > 0.0)
    assert faulty.open_circuit.tolist() == [i == 1 for i in range(9)]
    assert faulty.over_range.tolist() == [i == 8 for i in range(9)]
    assert [ch.fault for ch in faulty.channels] == [
        None,
        "disconnected",
        None,
        None,
        "peeling",
        None,
        None,
        None,
        "saturated",
    ]


def test_bad_fault_names_and_parameters_raise_naming_the_accepted_ones():
    ch = channel()
    with pytest.raises(ValueError, match="accepted faults: " + ", ".join(FAULT_PARAMS)):
        ch.inject("broken", 0.0)
    with pytest.raises(ValueError, match="accepted: gain, drift_mv_per_s"):
        ch.inject("peeling", 0.0, drift=1.0)
    with pytest.raises(ValueError, match="no parameters"):
        ch.inject("stuck", 0.0, value_mv=1.0)
    with pytest.raises(ValueError, match="'zero' or 'rail'"):
        ch.inject("disconnected", 0.0, reads="floating")
    with pytest.raises(ValueError, match="exactly one of offset_n, offset_mv"):
        ch.inject("offset", 0.0)
    with pytest.raises(ValueError, match="exactly one of offset_n, offset_mv"):
        ch.inject("offset", 0.0, offset_n=1.0, offset_mv=2.0)
    with pytest.raises(ValueError, match="polarity"):
        ch.inject("saturated", 0.0, polarity=0)
    assert ch.fault is None  # nothing half-injected


# --- the array ------------------------------------------------------------------


def test_array_is_deterministic_for_a_seed_and_differs_between_seeds():
    forces = np.outer(FORCES_N[:50], np.arange(1, 10) / 9.0)

    def outputs(seed):
        array = Pd3Array(rng=np.random.default_rng(seed))
        return np.array([array.step(f, 1e-3, (k + 1) * 1e-3) for k, f in enumerate(forces)])

    np.testing.assert_array_equal(outputs(11), outputs(11))
    assert not np.allclose(outputs(11), outputs(12))


def test_array_orders_channels_sensor_major_and_checks_the_input_length():
    array = Pd3Array(spec=IDEAL, rng=np.random.default_rng(0))
    forces = np.zeros(9)
    forces[3 * 1 + 2] = 9.0  # sensor 1, z
    for k in range(50):
        out_mv = array.step(forces, 1e-3, (k + 1) * 1e-3)
    assert np.flatnonzero(out_mv).tolist() == [5]
    assert array.channel(1, 2).to_newtons(out_mv[5]) == pytest.approx(9.0, rel=1e-12)
    with pytest.raises(ValueError, match="9 entries"):
        array.step(np.zeros(6), 1e-3, 0.0)
