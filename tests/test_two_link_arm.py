"""The two-link arm plant (devices/plants/two_link_arm.py): structure, statics, energy,
accuracy of the fixed-order RK4 against solve_ivp, bit-determinism."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from devices.plants.two_link_arm import (
    TwoLinkArm,
    TwoLinkArmParameters,
    acceleration,
    coriolis_matrix,
    energy,
    gravity_torque,
    inertia_matrix,
)

NOMINAL = TwoLinkArmParameters()
LOADED = TwoLinkArmParameters(payload_kg=7.0)
ANGLES = [(a, b) for a in np.linspace(-3.0, 3.0, 7) for b in np.linspace(-3.1, 3.1, 9)]


@pytest.mark.parametrize("params", [NOMINAL, LOADED])
def test_inertia_matrix_is_symmetric_positive_definite(params):
    for theta in ANGLES:
        (m11, m12), (m21, m22) = inertia_matrix(params, theta)
        assert m12 == m21
        assert m11 > 0.0 and m11 * m22 - m12 * m12 > 0.0
    # stretched out: the textbook value I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2)
    (m11, _), _ = inertia_matrix(NOMINAL, (0.0, 0.0))
    assert m11 == pytest.approx(5 / 12 + 5 / 12 + 5 * 0.25 + 5 * (1 + 0.25 + 1.0))


def test_gravity_holds_a_static_pose():
    for params in (NOMINAL, LOADED):
        for theta in [(0.3, -0.7), (1.2, 0.4), (0.0, 0.0)]:
            arm = TwoLinkArm(params, theta=theta)
            tau = gravity_torque(params, theta)
            for _ in range(1000):
                arm.step(1e-3, tau)
            assert max(abs(a - b) for a, b in zip(arm.theta, theta)) < 1e-12
            assert max(abs(w) for w in arm.omega) < 1e-12
    # the horizontal, loaded arm: hand-computed moments
    g1, g2 = gravity_torque(LOADED, (0.0, 0.0))
    assert g2 == pytest.approx(9.81 * (5 * 0.5 + 7 * 1.0))
    assert g1 == pytest.approx(9.81 * (5 * 0.5 + 12 * 1.0) + g2)


def test_m_dot_minus_2d_is_skew_symmetric():
    theta, omega, h = (0.4, 0.9), (1.3, -2.1), 1e-6
    plus = inertia_matrix(NOMINAL, (theta[0] + h * omega[0], theta[1] + h * omega[1]))
    minus = inertia_matrix(NOMINAL, (theta[0] - h * omega[0], theta[1] - h * omega[1]))
    m_dot = (np.array(plus) - np.array(minus)) / (2 * h)
    n = m_dot - 2 * np.array(coriolis_matrix(NOMINAL, theta, omega))
    assert np.allclose(n, -n.T, atol=1e-8)


def test_energy_conserved_without_torque_and_damping():
    arm = TwoLinkArm(LOADED, theta=(0.0, 0.0))
    start = arm.energy()
    worst = 0.0
    for _ in range(3000):  # 3 s of a wild double-pendulum swing
        arm.step(1e-3, (0.0, 0.0))
        worst = max(worst, abs(arm.energy() - start))
    peak_kinetic = (LOADED.m_c1 * 0.5 + 12 * 1.0 + 5 * 0.5 + 7 * 1.0) * 9.81  # generous scale
    assert worst < 1e-9 * peak_kinetic
    # friction takes energy out
    damped = TwoLinkArm(LOADED.with_(friction_nms=(0.5, 0.5)))
    for _ in range(3000):
        damped.step(1e-3, (0.0, 0.0))
    assert damped.energy() < start - 1.0


def test_rk4_substep_accuracy_against_solve_ivp():
    """The documented accuracy: 0.25 ms RK4 within 1e-9 rad of DOP853 (rtol 1e-12) over a
    2 s unactuated swing from the horizontal (measured: 1.6e-12 rad)."""
    arm = TwoLinkArm(NOMINAL)
    for _ in range(2000):
        arm.step(1e-3, (0.0, 0.0))

    def rhs(_t, y):
        a = acceleration(NOMINAL, y[:2], y[2:], (0.0, 0.0))
        return [y[2], y[3], a[0], a[1]]

    sol = solve_ivp(rhs, (0.0, 2.0), [0.0, 0.0, 0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-14)
    assert np.abs(sol.y[:2, -1] - np.array(arm.theta)).max() < 1e-9
    assert np.abs(sol.y[2:, -1] - np.array(arm.omega)).max() < 1e-8
    # a coarser sub-step is measurably worse (the bound is not vacuous)
    coarse = TwoLinkArm(NOMINAL, max_substep_s=1e-2)
    for _ in range(200):
        coarse.step(1e-2, (0.0, 0.0))
    assert np.abs(sol.y[:2, -1] - np.array(coarse.theta)).max() > 1e-7


def test_accelerations_satisfy_the_equation_of_motion():
    arm = TwoLinkArm(LOADED, theta=(0.2, 0.5), omega=(0.3, -0.4))
    tau = (40.0, -10.0)
    arm.step(1e-3, tau)
    m = np.array(inertia_matrix(LOADED, arm.theta))
    d = np.array(coriolis_matrix(LOADED, arm.theta, arm.omega))
    g = np.array(gravity_torque(LOADED, arm.theta))
    residual = m @ np.array(arm.alpha) + d @ np.array(arm.omega) + g - np.array(tau)
    assert np.abs(residual).max() < 1e-10


def test_bit_identical_golden():
    """Scalar float code in a fixed order: these bits on every CPU."""
    arm = TwoLinkArm(NOMINAL)
    for _ in range(2000):
        arm.step(1e-3, (0.0, 0.0))
    assert [v.hex() for v in arm.theta] == ["-0x1.a74f5b4186574p+0", "0x1.f5e21e0a89ea0p-2"]


def test_bad_parameters_and_inputs():
    with pytest.raises(ValueError, match="m_c1"):
        TwoLinkArmParameters(m_c1=0.0)
    with pytest.raises(ValueError, match="payload_kg"):
        TwoLinkArmParameters(payload_kg=-1.0)
    arm = TwoLinkArm()
    with pytest.raises(ValueError, match="finite"):
        arm.step(1e-3, (math.nan, 0.0))
    with pytest.raises(ValueError, match="dt"):
        arm.step(0.0, (0.0, 0.0))
    assert arm.theta == (0.0, 0.0) and arm.time_s == 0.0
    assert energy(NOMINAL, (0.0, 0.0), (0.0, 0.0)) == 0.0


def test_fast_step_is_bit_equal_to_the_reference_form():
    """TwoLinkArm.step writes the RK4 stages out; rk4_reference calls _acceleration per
    stage. Same floats in the same order: equal to the bit, friction and payload or not,
    on several step lengths (1 to 14 sub-steps), and alpha as the old step left it."""
    import random

    from devices.plants.two_link_arm import _acceleration, _lumped, rk4_reference

    rng = random.Random(14)
    for _ in range(400):
        params = TwoLinkArmParameters(
            payload_kg=rng.choice([0.0, 1.0, 7.0]),
            friction_nms=rng.choice([(0.0, 0.0), (0.5, 0.2)]),
            m_c1=rng.uniform(4.0, 6.0),
            l_c2=rng.uniform(0.3, 0.7),
        )
        theta = (rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0))
        omega = (rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0))
        arm = TwoLinkArm(params, theta=theta, omega=omega)
        lumped = _lumped(params)
        for _ in range(3):  # consecutive steps, the sub-step split kept or new
            tau = (rng.uniform(-300.0, 300.0), rng.uniform(-300.0, 300.0))
            dt = rng.choice([1e-3, 1e-3, 2.5e-4, 7e-4, 3.3e-3])
            n = max(1, math.ceil(dt / arm.max_substep_s - 1e-9))
            expected = rk4_reference(lumped, params.friction_nms, theta, omega, tau, n, dt / n)
            arm.step(dt, tau)
            assert (arm.theta, arm.omega) == expected
            theta, omega = expected
            assert arm.alpha == _acceleration(lumped, params.friction_nms, *theta, *omega, *tau)
