"""Manipulator control (controllers/manipulator.py): the model copy, both LQ servo
readings and the decision, anti-windup, the discrete per-cycle loop on the plant."""

import numpy as np
import pytest

from controllers import manipulator as mc
from devices.plants import two_link_arm as arm_mod

ISSUE_A = (-430.9, -29.4, 3162.0, 343.5, 15.4)


def test_model_copy_matches_the_plant():
    for payload in (0.0, 1.0, 7.0):
        plant = arm_mod.TwoLinkArmParameters(payload_kg=payload, m_c1=4.7, l_c2=0.55)
        model = mc.ArmModel(payload_kg=payload, m_c1=4.7, l_c2=0.55)
        assert model.lumped() == arm_mod._lumped(plant)
        for th, w in [((0.3, -1.1), (0.7, 2.0)), ((2.0, 0.4), (-1.0, 0.1))]:
            m11, m12, m22, d1, d2, g1, g2 = mc.model_terms(model.lumped(), *th, *w)
            assert ((m11, m12), (m12, m22)) == arm_mod.inertia_matrix(plant, th)
            assert (g1, g2) == arm_mod.gravity_torque(plant, th)
            d = np.array(arm_mod.coriolis_matrix(plant, th, w)) @ np.array(w)
            assert np.allclose((d1, d2), d, rtol=1e-14, atol=1e-14)


def test_reading_a_reproduces_the_printed_gains():
    design = mc.design_double_integrator()
    for got, want in zip(design.gains, ISSUE_A):
        assert got == pytest.approx(want, rel=5e-3)
    # against the source's print: four within 0.5 %, K_b[1] 29.36 vs 28.6 is 2.6 % off
    rel = [abs(abs(g) - p) / p for g, p in zip(design.gains, mc.PRINTED_GAINS)]
    assert max(rel[i] for i in (0, 2, 3, 4)) < 5e-3
    assert rel[1] == pytest.approx(0.0265, abs=1e-3)
    poles = np.array(design.poles)
    assert np.sort(np.abs(poles[np.abs(poles) > 12]))[0] == pytest.approx(14.678, abs=1e-3)
    assert poles.real.max() < 0


def test_reading_b_gains_and_poles():
    design = mc.design_table_loop()
    kb0, kb1, ki, kf0, kf1 = design.gains
    assert (kb0, kb1) == pytest.approx((-91.84, -1.2212), rel=1e-3)
    assert ki == pytest.approx(3162.28, rel=1e-5)
    assert (kf0, kf1) == pytest.approx((-kb0, -kb1), rel=1e-9)
    poles = sorted(design.poles, key=abs)
    assert [abs(p) for p in poles[-3:]] == pytest.approx([68.12] * 3, rel=1e-3)
    assert max(p.real for p in design.poles) < 0


def test_printed_gains_on_the_table_loop_give_the_fast_pole_and_fail_sampled():
    printed = mc.printed_design()
    poles = mc.closed_loop_poles(printed, mc.ALPHA0, mc.ALPHA1, mc.LAMBDA)
    assert min(p.real for p in poles) == pytest.approx(-2859.0, abs=0.5)
    z = mc.discrete_closed_loop_poles(printed, 1e-3, mc.ALPHA0, mc.ALPHA1, mc.LAMBDA)
    assert max(abs(p) for p in z) > 1.5  # unstable at 1 ms


@pytest.mark.parametrize("design", [mc.design_table_loop(), mc.design_double_integrator()])
def test_each_reading_is_stable_on_its_own_loop_continuous_and_at_1ms(design):
    assert max(p.real for p in mc.closed_loop_poles(design)) < 0
    assert max(abs(p) for p in mc.discrete_closed_loop_poles(design, 1e-3)) < 1.0


def test_anti_windup_holds_the_integrator():
    servo = mc.JointServo(mc.design_table_loop())
    servo.update(0.0, 0.0, 1.0, False)
    for _ in range(50):
        servo.update(0.0, 0.0, 1.0, False)
    before = servo.integral
    assert before > 0.0
    for _ in range(100):
        servo.update(0.0, 0.0, 1.0, True)
    assert servo.integral == before and servo.held_cycles == 100
    servo.update(0.0, 0.0, 1.0, False)
    assert servo.integral > before


def _run(controller, params, reference, cycles, limit=None):
    arm = arm_mod.TwoLinkArm(params)
    flags = (False, False)
    thetas, taus = [], []
    for _ in range(cycles):
        tau = controller.update(arm.theta, arm.omega, reference, flags)
        if limit is not None:
            clamped = tuple(max(-limit, min(limit, t)) for t in tau)
            flags = tuple(c != t for c, t in zip(clamped, tau))
            tau = clamped
        arm.step(1e-3, tau)
        thetas.append(arm.theta)
        taus.append(tau)
    return np.array(thetas), np.array(taus)


def test_servo_tracks_a_step_on_the_plant_with_and_without_payload():
    for payload in (0.0, 1.0, 3.0):
        params = arm_mod.TwoLinkArmParameters(payload_kg=payload)
        thetas, _ = _run(mc.ManipulatorController(), params, (1.0, -0.5), 3000)
        assert abs(thetas[-1, 0] - 1.0) < 1e-4 and abs(thetas[-1, 1] + 0.5) < 1e-4
    # without the servo, the unmodelled 7 kg payload leaves a steady-state error
    loaded = arm_mod.TwoLinkArmParameters(payload_kg=7.0)
    thetas, _ = _run(mc.ManipulatorController(servo=False), loaded, (1.0, -0.5), 3000)
    assert abs(thetas[-1, 0] - 1.0) > 1e-2


@pytest.mark.parametrize("design", [mc.design_table_loop(), mc.design_double_integrator()])
def test_finding_a_7kg_payload_destabilises_the_step_with_either_reading(design):
    """Not the source's claim (it follows at 7 kg, on ramps): with the assumed 1 m links the
    no-load model's M0 is ~0.2x the loaded M for joint 2, below LQ's 1/2 gain margin, and
    a 1 rad step is lost with either reading (pinned so a later round sees it)."""
    kwargs = {} if design.lam != 1.0 else {"design": design}
    thetas, _ = _run(
        mc.ManipulatorController(**kwargs),
        arm_mod.TwoLinkArmParameters(payload_kg=7.0),
        (1.0, -0.5),
        6000,
    )
    assert np.abs(thetas[-1] - (1.0, -0.5)).max() > 0.1
    # the linear reason: a loop gain factor 0.19 on the decoupled joint is unstable
    assert (
        max(
            p.real
            for p in mc.closed_loop_poles(
                design, 0.19 * design.alpha0, 0.19 * design.alpha1, 0.19 * design.lam
            )
        )
        > 0
    )


def test_the_exact_model_decouples_joint_two():
    """Decoupled to O(T): the torque is held over the 1 ms cycle while M(theta) moves."""
    thetas, _ = _run(
        mc.ManipulatorController(servo=False), arm_mod.TwoLinkArmParameters(), (1.0, 0.0), 2000
    )
    assert np.abs(thetas[:, 1]).max() < 1e-3
    assert thetas[-1, 0] == pytest.approx(1.0, abs=1e-3)


def test_windup_and_hold_under_a_torque_limit():
    """With an 80 N*m clamp a 1 rad step saturates; holding the integrator on the limit
    flag gives less overshoot than integrating through it."""
    params = arm_mod.TwoLinkArmParameters()
    ctrl_wind = mc.ManipulatorController()
    th_wind, _ = _run_no_hold(ctrl_wind, params, (1.0, 0.0), 3000, 80.0)
    th_hold, tau_hold = _run(mc.ManipulatorController(), params, (1.0, 0.0), 3000, 80.0)
    assert np.abs(tau_hold).max() <= 80.0
    over_wind = th_wind[:, 0].max() - 1.0
    over_hold = th_hold[:, 0].max() - 1.0
    assert over_wind > over_hold


def _run_no_hold(controller, params, reference, cycles, limit):
    arm = arm_mod.TwoLinkArm(params)
    thetas = []
    for _ in range(cycles):
        tau = controller.update(arm.theta, arm.omega, reference, (False, False))
        tau = tuple(max(-limit, min(limit, t)) for t in tau)
        arm.step(1e-3, tau)
        thetas.append(arm.theta)
    return np.array(thetas), None


def test_per_cycle_update_is_bit_reproducible():
    a = _run(
        mc.ManipulatorController(), arm_mod.TwoLinkArmParameters(payload_kg=1.0), (0.8, 0.3), 500
    )
    b = _run(
        mc.ManipulatorController(), arm_mod.TwoLinkArmParameters(payload_kg=1.0), (0.8, 0.3), 500
    )
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
