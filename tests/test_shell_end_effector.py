"""Tests of the shell end-effector on three compliant contacts and of the planar model
(devices/plants/shell_end_effector.py)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.plants.shell_end_effector import (
    GRAVITY_M_S2,
    PlanarEndEffector,
    ShellEndEffector,
    ShellGeometry,
    gravity_in_sensor_frame,
    misfit_preload_n,
)

SHELL = ShellEndEffector()
MISFIT_ONLY = ShellEndEffector(
    ShellGeometry(preload_n=misfit_preload_n(ShellGeometry().contact_points_m, (0.4, -0.2, 0.3)))
)
wrenches = st.lists(st.floats(-20.0, 20.0), min_size=6, max_size=6).map(
    lambda w: np.array(w) * [1, 1, 1, 0.05, 0.05, 0.05]
)  # N and N*m of a hand-held tool


def balance(shell: ShellEndEffector, wrench, channel_forces):
    """F^e + sum F_i^s and M^e + sum (P_i - P^o) x F_i^s, F_i^s = -(force on sensor i)."""
    support = -np.asarray(channel_forces).reshape(3, 3)
    force = wrench[:3] + support.sum(axis=0)
    moment = wrench[3:] + np.cross(shell.lever_arms_m, support).sum(axis=0)
    return force, moment


# --- statics of the shell -------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(wrench=wrenches)
def test_support_forces_balance_the_wrench_with_a_self_equilibrated_preload(wrench):
    forces = MISFIT_ONLY.support_forces(wrench, gravity=False)
    force, moment = balance(MISFIT_ONLY, wrench, forces)
    np.testing.assert_allclose(force, 0.0, atol=1e-9)
    np.testing.assert_allclose(moment, 0.0, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(wrench=wrenches)
def test_with_the_default_clamp_preload_the_clamp_wrench_closes_the_balance(wrench):
    forces = SHELL.support_forces(wrench, gravity=False)
    force, moment = balance(SHELL, wrench + SHELL.clamp_wrench(), forces)
    np.testing.assert_allclose(force, 0.0, atol=1e-9)
    np.testing.assert_allclose(moment, 0.0, atol=1e-9)


def test_the_default_clamp_presses_down_and_the_misfit_has_no_resultant():
    np.testing.assert_allclose(SHELL.clamp_wrench()[:3], [0.0, 0.0, -3.0], atol=1e-12)
    np.testing.assert_allclose(MISFIT_ONLY.clamp_wrench(), 0.0, atol=1e-15)
    assert np.abs(MISFIT_ONLY.preload_n).max() > 0.1


def test_true_t_inv_is_a_right_inverse_of_t_but_not_the_pseudo_inverse():
    t, true, textbook = SHELL.rigid_t(), SHELL.true_t_inv(), SHELL.textbook_t_inv()
    np.testing.assert_allclose(t @ true, np.eye(6), atol=1e-12)
    np.testing.assert_allclose(t @ textbook, np.eye(6), atol=1e-12)
    significant = np.abs(textbook) >= 0.1 * np.abs(textbook).max(axis=0)
    relative = np.abs(true - textbook)[significant] / np.abs(textbook)[significant]
    assert relative.max() > 0.10
    # an F_y is not split in equal thirds: the y stiffnesses are 2.0, 1.8, 2.2 x 1e5 N/m
    np.testing.assert_allclose(true[[1, 4, 7], 1], [1 / 3, 0.3, 11 / 30], atol=1e-12)
    # cross-talk: an F_x loads the y channels, where the pseudo-inverse has zeros
    assert np.abs(true[[1, 4, 7], 0]).max() > 0.01
    np.testing.assert_allclose(textbook[[1, 4, 7], 0], 0.0, atol=1e-12)


def test_the_z_split_is_statically_determinate_and_the_same_in_both():
    true, textbook = SHELL.true_t_inv(), SHELL.textbook_t_inv()
    np.testing.assert_allclose(true[2::3], textbook[2::3], atol=1e-12)


def test_equal_isotropic_contacts_give_the_textbook_pseudo_inverse():
    shell = ShellEndEffector(ShellGeometry(contact_stiffness_n_m=[[3e5] * 3] * 3))
    np.testing.assert_allclose(shell.true_t_inv(), shell.textbook_t_inv(), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(w1=wrenches, w2=wrenches, a=st.floats(-3.0, 3.0), b=st.floats(-3.0, 3.0))
def test_support_forces_superpose_in_the_wrench(w1, w2, a, b):
    load = lambda w: SHELL.support_forces(w, gravity=False) - SHELL.preload_n  # noqa: E731
    np.testing.assert_allclose(load(a * w1 + b * w2), a * load(w1) + b * load(w2), atol=1e-9)


def test_forces_on_the_sensors_follow_the_body_displacement_through_the_springs():
    wrench = np.array([2.0, -1.0, -8.0, 0.05, 0.02, -0.03])
    d = SHELL.body_displacement(wrench)
    stiffness = np.asarray(SHELL.geometry.contact_stiffness_n_m)
    expected = [k * (d[:3] + np.cross(d[3:], r)) for k, r in zip(stiffness, SHELL.lever_arms_m)]
    np.testing.assert_allclose(
        SHELL.support_forces(wrench, gravity=False) - SHELL.preload_n,
        np.ravel(expected),
        rtol=1e-12,
        atol=1e-12,
    )
    assert 1e-6 < np.abs(d[:3]).max() < 1e-3  # micrometres: small-displacement model holds


@pytest.mark.parametrize("tilt_deg", [0.0, 20.0, -35.0])
def test_gravity_on_a_tilted_sensor_frame_sums_to_the_weight_in_that_frame(tilt_deg):
    tilt_rad = math.radians(tilt_deg)
    forces = SHELL.support_forces(np.zeros(6), gravity_tilt_rad=tilt_rad, attached_mass_kg=1.0)
    load = (forces - SHELL.preload_n).reshape(3, 3)
    weight_n = 1.05 * GRAVITY_M_S2 * np.array([0.0, -math.sin(tilt_rad), -math.cos(tilt_rad)])
    np.testing.assert_allclose(load.sum(axis=0), weight_n, atol=1e-12)
    np.testing.assert_allclose(gravity_in_sensor_frame(tilt_rad) * 1.05, weight_n, atol=1e-12)
    # moments about P^o: the shell's weight hangs 20 mm below it, the 1 kg at P^o itself
    lever = np.asarray(SHELL.geometry.centre_of_mass_m) - SHELL.load_point_m
    gravity_wrench = np.concatenate([weight_n, np.cross(lever, 0.05 * weight_n / 1.05)])
    force, moment = balance(SHELL, gravity_wrench, load)
    np.testing.assert_allclose(force, 0.0, atol=1e-12)
    np.testing.assert_allclose(moment, 0.0, atol=1e-12)


def test_gravity_flag_and_tilt_20_deg_put_weight_on_the_y_channels():
    level = SHELL.support_forces(np.zeros(6), gravity_tilt_rad=0.0)
    tilted = SHELL.support_forces(np.zeros(6), gravity_tilt_rad=math.radians(20.0))
    weightless = SHELL.support_forces(np.zeros(6), gravity=False)
    np.testing.assert_array_equal(weightless, SHELL.preload_n)
    assert (tilted - weightless)[1::3].sum() == pytest.approx(
        -0.05 * GRAVITY_M_S2 * math.sin(math.radians(20.0)), rel=1e-12
    )
    assert (level - weightless)[1::3].sum() == pytest.approx(0.0, abs=1e-15)


def test_collinear_contacts_are_rejected():
    with pytest.raises(ValueError, match="collinear"):
        ShellGeometry(contact_points_m=[[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]])
    with pytest.raises(ValueError, match="shape"):
        ShellGeometry(contact_stiffness_n_m=[1e5, 1e5, 1e5])


# --- the planar model -----------------------------------------------------------


def settle(plate: PlanarEndEffector, wrench, seconds=1.0, dt_s=1e-3):
    for _ in range(round(seconds / dt_s)):
        plate.step(wrench, dt_s)


def test_planar_settles_into_static_equilibrium_under_a_constant_wrench():
    plate = PlanarEndEffector()
    wrench = np.array([1.5, -0.8, 0.04])
    settle(plate, wrench)
    forces = plate.channel_forces()
    np.testing.assert_allclose(plate.static_t() @ forces, wrench, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(forces.reshape(3, 2).sum(axis=0), wrench[:2], rtol=1e-9)
    (px, py), (fx, fy) = plate.contact_points_m.T, forces.reshape(3, 2).T
    moment = (px * fy - py * fx).sum()
    assert moment == pytest.approx(wrench[2], rel=1e-9)
    np.testing.assert_allclose(plate.state[3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(plate.state[:3], [1.5 / 2700, -0.8 / 2700, 0.04 / 38.88], rtol=1e-9)


def zero_crossing_frequency_rad_s(signal, dt_s):
    """Angular frequency from the mean spacing of sign changes (linearly interpolated)."""
    idx = np.flatnonzero(np.signbit(signal[:-1]) != np.signbit(signal[1:]))
    crossings = (idx - signal[idx] / (signal[idx + 1] - signal[idx])) * dt_s
    return math.pi / np.diff(crossings).mean()


def free_response(plate, state, seconds, dt_s=1e-5, index=0):
    plate.reset(state)
    out = np.empty(round(seconds / dt_s))
    for k in range(len(out)):
        plate.step((0.0, 0.0, 0.0), dt_s)
        out[k] = plate.state[index]
    return out


def test_undamped_translation_oscillates_at_sqrt_of_3k_over_m():
    plate = PlanarEndEffector(damping_ns_m=0.0)
    x = free_response(plate, [1e-3, 0, 0, 0, 0, 0], 0.5)
    assert plate.translation_stiffness_n_m == pytest.approx(3 * 900.0)
    assert zero_crossing_frequency_rad_s(x, 1e-5) == pytest.approx(
        math.sqrt(2700.0 / 0.2), rel=1e-3
    )
    assert np.abs(x).max() == pytest.approx(1e-3, rel=1e-6)  # energy conserved


def test_damped_translation_rings_at_the_damped_frequency():
    plate = PlanarEndEffector()
    y = free_response(plate, [0, 0, 0, 0, 0.2, 0], 0.12, index=1)  # 3 zero crossings
    omega_n, zeta = math.sqrt(2700.0 / 0.2), 30.0 / (2.0 * math.sqrt(2700.0 * 0.2))
    measured = zero_crossing_frequency_rad_s(y, 1e-5)
    assert measured == pytest.approx(omega_n * math.sqrt(1.0 - zeta**2), rel=0.02)
    assert measured < 0.8 * omega_n  # zeta = 0.65: visibly below sqrt(k/m)


def test_undamped_rotation_uses_the_inertia_of_a_uniform_disc():
    plate = PlanarEndEffector(damping_ns_m=0.0)
    theta = free_response(plate, [0, 0, 1e-3, 0, 0, 0], 0.3, index=2)
    assert plate.inertia_kg_m2 == pytest.approx(0.5 * 0.2 * 0.12**2)
    assert zero_crossing_frequency_rad_s(theta, 1e-5) == pytest.approx(
        math.sqrt(3 * 900.0 * 0.12**2 / (0.5 * 0.2 * 0.12**2)), rel=1e-3
    )


def test_planar_step_is_exact_whatever_the_step_size():
    coarse, fine = PlanarEndEffector(), PlanarEndEffector()
    for k in range(40):
        wrench = (math.sin(k), math.cos(2 * k), 0.02 * math.sin(3 * k))
        coarse.step(wrench, 1e-3)
        for _ in range(10):
            fine.step(wrench, 1e-4)
    np.testing.assert_allclose(coarse.state, fine.state, rtol=1e-9, atol=1e-15)


def test_planar_static_t_is_the_rigid_contact_matrix():
    t = PlanarEndEffector().static_t()
    rim = 0.12 * np.array(
        [[math.cos(a), math.sin(a)] for a in (0, 2 * math.pi / 3, 4 * math.pi / 3)]
    )
    expected = np.zeros((3, 6))
    expected[0, 0::2] = expected[1, 1::2] = 1.0
    expected[2, 0::2], expected[2, 1::2] = -rim[:, 1], rim[:, 0]
    np.testing.assert_allclose(t, expected, atol=1e-15)
