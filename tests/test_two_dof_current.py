"""Tests of controllers.two_dof_current (LQ-servo feedforward + H-infinity feedback current
control)."""

import math

import numpy as np
import pytest

from controllers.current_control import (
    ElectricalModel,
    PiCurrentController,
    p_gain_limit,
    step_response_metrics,
)
from controllers.two_dof_current import (
    TwoDofCurrentController,
    closed_loop_figures,
    closed_loop_hinf_norm,
    complementary_weight,
    delay_multiplicative_error,
    design_two_dof,
    hinf_gamma,
    hinf_synthesis,
    lq_step_response,
    sampled_loop_poles,
    weighted_norms,
)

MODEL = ElectricalModel()


@pytest.fixture(scope="module")
def design():
    return design_two_dof(MODEL, step_a=2.0, command_limit_v=10.0)


def simulate(controller, reference_a, *, plant_gain_scale=1.0, n=300, model=MODEL):
    """Discrete plant i[k+1] = a i[k] + b g' u[k]; the controller sees i[k-1] (A/D delay)."""
    bg = model.b * model.drive_gain * plant_gain_scale
    current, previous, currents, commands = 0.0, 0.0, [], []
    for k in range(n):
        ref = reference_a(k) if callable(reference_a) else reference_a
        currents.append(current)
        command = controller.step(ref, previous)
        commands.append(command)
        previous, current = current, model.a * current + bg * command
    return np.array(currents), np.array(commands)


# ------------------------------------------------------------------ LQ servo


def test_lq_servo_tracks_the_design_step_without_steady_state_error_within_the_d_a_range(design):
    current, command = lq_step_response(
        MODEL, design.lq_current_gain_v_per_a, design.lq_integral_gain_v_per_a_s, design.step_a, 400
    )
    assert current[-1] == pytest.approx(design.step_a, abs=1e-9)
    assert command[-1] == pytest.approx(
        MODEL.resistance_ohm * design.step_a / MODEL.drive_gain, rel=1e-9
    )
    assert np.max(np.abs(command)) <= design.command_limit_v
    # The du weight was picked so that the step just uses the allowed share of the range.
    assert np.max(np.abs(command)) == pytest.approx(0.9 * design.command_limit_v, rel=1e-3)


def test_feedforward_alone_drives_the_nominal_plant_onto_the_model(design):
    controller = TwoDofCurrentController(design, feedback_enabled=False)
    currents, _ = simulate(controller, 2.0)
    model_currents = lq_step_response(
        MODEL, design.lq_current_gain_v_per_a, design.lq_integral_gain_v_per_a_s, 2.0, 300
    )[0][:300]
    np.testing.assert_allclose(currents, model_currents, atol=1e-12)


# ------------------------------------------------------------------ H-infinity


def test_complementary_weight_covers_the_one_sample_delay_up_to_nyquist():
    ts = MODEL.sample_s
    omega = np.linspace(1e-3, math.pi / ts, 20000)
    weight = np.abs(complementary_weight(ts, 2.2)(1j * omega))
    error = delay_multiplicative_error(omega, ts)
    assert np.all(weight >= error)
    # ... and 2.2 is nearly the smallest gain that does (2.0 would not).
    assert not np.all(np.abs(complementary_weight(ts, 2.0)(1j * omega)) >= error)


def test_gamma_is_reported_below_one_and_is_the_smallest_feasible_level(design):
    gamma = hinf_gamma(design)
    assert 0.0 < gamma < 1.0
    assert design.gamma_min <= gamma
    assert design.mixsyn_norm < 1.0
    below = hinf_synthesis(MODEL, design.gamma_min / 1.01, control_weight=design.control_weight)
    assert below is None or below[1] >= 1.0


def test_hinf_design_meets_its_weighted_bound_recomputed_on_a_frequency_grid(design):
    norms = weighted_norms(design)
    assert norms["stacked"] < 1.0  # the paper's || [W_S S / gamma; W_T T] ||_inf < 1
    assert norms["stacked_with_wu"] < 1.0
    assert norms["stacked_with_wu"] == pytest.approx(design.mixsyn_norm, rel=5e-3)
    assert norms["ws_s_over_gamma"] < 1.0 and norms["wt_t"] < 1.0 and norms["wu_ks"] < 1.0


def test_w_b_squared_weight_at_w_b_times_gamma_is_the_same_problem(design):
    """The source prints W_S = w_b/(s(s + w_b)); w_b^2 in the numerator is likely what it
    meant. The gamma-scaled form sees only W_S / gamma, so the same K comes out and gamma
    differs by exactly w_b: the typo changes the reported gamma, not the controller."""
    w_b = 2 * math.pi * design.sensitivity_corner_hz
    kwargs = {"control_weight": design.control_weight}
    printed = hinf_synthesis(MODEL, design.gamma, **kwargs)
    squared = hinf_synthesis(MODEL, design.gamma * w_b, sensitivity_numerator_power=2, **kwargs)
    assert squared[1] == pytest.approx(printed[1], rel=1e-9) and squared[1] < 1.0
    omega = np.geomspace(1.0, math.pi / MODEL.sample_s, 50)
    np.testing.assert_allclose(squared[0](1j * omega), printed[0](1j * omega), rtol=1e-6)
    # ... and below w_b gamma_min the w_b^2 problem is infeasible, as the printed one is
    below = hinf_synthesis(
        MODEL, design.gamma_min * w_b / 1.01, sensitivity_numerator_power=2, **kwargs
    )
    assert below is None or below[1] >= 1.0


def test_stored_w_b_squared_design_has_w_b_times_gamma_and_the_same_closed_loop(design):
    from hil.host import design_store

    squared = design_store.two_dof(MODEL, 2.0, sensitivity_numerator_power=2)
    w_b = 2 * math.pi * design.sensitivity_corner_hz
    assert squared.sensitivity_numerator_power == 2 and design.sensitivity_numerator_power == 1
    assert squared.gamma == pytest.approx(w_b * design.gamma, rel=2e-3)  # bisection tolerance
    assert weighted_norms(squared)["stacked_with_wu"] < 1.0
    ours, theirs = closed_loop_figures(design), closed_loop_figures(squared)
    for key, value in ours.items():
        assert theirs[key] == pytest.approx(value, rel=1e-3), key


def test_closed_loop_figures_of_the_design(design):
    figures = closed_loop_figures(design)
    # fast feedback well above the 50 Hz corner, no sensitivity peak, about 2x gain margin
    assert 100.0 < figures["sensitivity_bandwidth_hz"] < 500.0
    assert figures["peak_sensitivity"] < 1.1 and figures["peak_complementary"] < 1.1
    assert 1.8 < figures["sampled_gain_margin"] < 2.5
    assert np.max(np.abs(sampled_loop_poles(design, figures["sampled_gain_margin"]))) >= 1.0
    assert figures["sampled_spectral_radius"] == pytest.approx(
        np.max(np.abs(sampled_loop_poles(design)))
    )


def test_hinf_design_meets_its_weighted_bound_by_state_space_norm(design):
    assert closed_loop_hinf_norm(design) < 1.0


def test_continuous_loop_with_the_implemented_compensator_is_stable(design):
    a_k, b_k, c_k, d_k = (
        design.hinf_cont_a,
        design.hinf_cont_b,
        design.hinf_cont_c,
        design.hinf_cont_d,
    )
    n = a_k.shape[0]
    # plant di/dt = (-R i + g u) / L,  u = K (0 - i)
    pole = -MODEL.resistance_ohm / MODEL.inductance_h
    gain = MODEL.drive_gain / MODEL.inductance_h
    loop = np.zeros((n + 1, n + 1))
    loop[0, 0] = pole - gain * d_k[0, 0]
    loop[0, 1:] = gain * c_k[0]
    loop[1:, 0] = -b_k[:, 0]
    loop[1:, 1:] = a_k
    assert np.all(np.linalg.eigvals(loop).real < 0.0)


def test_discretised_compensator_matches_the_continuous_one_well_below_nyquist(design):
    omega = np.geomspace(1.0, 0.1 * math.pi / MODEL.sample_s, 50)
    continuous = design.hinf_continuous()(1j * omega)
    discrete = design.hinf_discrete()(np.exp(1j * omega * MODEL.sample_s))
    np.testing.assert_allclose(np.abs(discrete), np.abs(continuous), rtol=0.03)


@pytest.mark.parametrize("plant_gain_scale", [0.8, 1.0, 1.2])
def test_sampled_loop_with_delay_is_stable_for_plant_gain_within_20_percent(
    design, plant_gain_scale
):
    assert np.max(np.abs(sampled_loop_poles(design, plant_gain_scale))) < 0.9


def test_sampled_loop_has_a_gain_margin_of_about_two(design):
    assert np.max(np.abs(sampled_loop_poles(design, 1.8))) < 1.0
    assert np.max(np.abs(sampled_loop_poles(design, 2.5))) > 1.0


# ------------------------------------------------------------------ combined controller


def test_two_dof_tracks_a_2a_step_faster_than_a_well_damped_pi(design, record_property):
    two_dof = step_response_metrics(
        simulate(TwoDofCurrentController(design), 2.0)[0], 2.0, MODEL.sample_s
    )
    # Textbook PI for the delayed loop: gain margin 4, zero on the electrical pole (no overshoot).
    pi = PiCurrentController(
        0.25 * p_gain_limit(MODEL), MODEL.resistance_ohm / MODEL.inductance_h, MODEL.sample_s
    )
    pi_metrics = step_response_metrics(simulate(pi, 2.0)[0], 2.0, MODEL.sample_s)
    record_property("two_dof_step", two_dof)
    record_property("pi_step", pi_metrics)
    assert two_dof["rise_time_s"] < 0.8 * pi_metrics["rise_time_s"]
    assert two_dof["settling_time_s"] < 0.7 * pi_metrics["settling_time_s"]
    assert two_dof["overshoot"] < 0.05
    assert abs(two_dof["final_error_a"]) < 1e-6


def test_two_dof_rise_time_is_near_the_voltage_limited_minimum(design):
    """Holding the feedforward's peak voltage from t = 0 is the fastest any controller could
    rise."""
    currents = simulate(TwoDofCurrentController(design), 2.0)[0]
    peak_v = design.lq_peak_command_v
    bound = [0.0]
    for _ in range(20):
        bound.append(MODEL.next_current_a(bound[-1], peak_v))
    fastest = step_response_metrics(np.array(bound), 2.0, MODEL.sample_s)["rise_time_s"]
    assert step_response_metrics(currents, 2.0, MODEL.sample_s)["rise_time_s"] < 1.2 * fastest


@pytest.mark.parametrize("plant_gain_scale", [0.8, 1.2])
def test_two_dof_stays_stable_and_accurate_with_plant_gain_20_percent_off(
    design, plant_gain_scale, record_property
):
    currents, commands = simulate(
        TwoDofCurrentController(design), 2.0, plant_gain_scale=plant_gain_scale, n=500
    )
    metrics = step_response_metrics(currents, 2.0, MODEL.sample_s)
    record_property("step", metrics)
    assert metrics["overshoot"] < 0.15
    assert metrics["settling_time_s"] < 0.01
    assert abs(currents[-50:] - 2.0).max() < 2e-3
    assert np.max(np.abs(commands)) <= 10.0


def test_hinf_feedback_removes_the_error_the_feedforward_leaves_on_a_wrong_plant(design):
    alone = simulate(
        TwoDofCurrentController(design, feedback_enabled=False), 2.0, plant_gain_scale=0.8, n=500
    )[0]
    combined = simulate(TwoDofCurrentController(design), 2.0, plant_gain_scale=0.8, n=500)[0]
    assert abs(alone[-1] - 2.0) > 0.3  # 20 % low plant gain: feedforward alone ends 0.4 A short
    assert abs(combined[-1] - 2.0) < 2e-3


def test_feedback_compares_the_delayed_measurement_with_the_delayed_model(design):
    controller = TwoDofCurrentController(design)
    bg = MODEL.b * MODEL.drive_gain
    current, previous = 0.0, 0.0
    for _ in range(40):  # through the whole step transient
        command = controller.step(2.0, previous)
        # Nominal plant: the one-sample-old measurement equals the one-sample-old model current.
        assert abs(controller.feedback_error_a) < 1e-12 and abs(controller.feedback_v) < 1e-9
        assert controller.model_current_a == pytest.approx(current, abs=1e-12)
        previous, current = current, MODEL.a * current + bg * command


def test_command_is_clamped_and_recovers_after_an_unreachable_reference(design):
    controller = TwoDofCurrentController(design)
    # 5 A needs 13 V: unreachable.  Then back to 1 A.
    currents, commands = simulate(
        controller, lambda k: 5.0 if k < 200 else 1.0, plant_gain_scale=0.9, n=400
    )
    assert np.max(np.abs(commands)) <= 10.0 + 1e-12
    assert np.all(commands[50:200] == pytest.approx(10.0))
    assert currents[199] > 3.0
    outside = np.nonzero(np.abs(currents[200:] - 1.0) > 0.02)[0]
    settling_s = (outside[-1] + 1) * MODEL.sample_s  # no wound-up integral to unwind
    assert settling_s < 0.005
    assert abs(currents[-1] - 1.0) < 2e-3


def test_reset_returns_the_controller_to_rest(design):
    controller = TwoDofCurrentController(design)
    simulate(controller, 2.0, n=50)
    controller.reset()
    assert controller.step(0.0, 0.0) == 0.0
    assert controller.model_current_a == 0.0


def test_design_is_cached_for_equal_arguments(design):
    assert design_two_dof(MODEL, step_a=2.0, command_limit_v=10.0) is design
