"""Tests of the open-loop stepper shaft and the tentacle arm plant."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controllers import tentacle_kinematics as tk
from devices.plants.stepper_motor import StepperShaft
from devices.plants.tentacle import GRAVITY_M_S2, TentacleArmParameters, TentaclePlant

DT_S = 1e-3


# --- stepper shaft -----------------------------------------------------------


def test_follows_pulses_exactly_without_load():
    shaft = StepperShaft(steps_per_rev=1000)
    for k in range(1, 500):
        assert shaft.update(0.7 * k, 0.0, DT_S) == 0.7 * k
    assert shaft.lost_steps == 0 and shaft.slip_events == 0
    assert shaft.real_angle_rad == pytest.approx(0.7 * 499 / 1000 * 2 * math.pi)


@pytest.mark.parametrize("load_nm", [0.5, -1.0, 1.3])
def test_follows_without_loss_under_small_load(load_nm):
    shaft = StepperShaft(steps_per_rev=200)
    period = shaft.steps_per_period
    for k in range(1, 2000):
        commanded = 200 * math.sin(k * 1e-3)  # up to 200 steps/s
        real = shaft.update(commanded, load_nm, DT_S)
        assert abs(real - commanded) <= period / 4 + 1e-12
    assert shaft.lost_steps == 0 and shaft.slip_events == 0
    # the load angle leans the rotor towards the load
    assert math.copysign(1.0, real - commanded) == math.copysign(1.0, load_nm)


@pytest.mark.parametrize(("steps_per_rev", "period"), [(200, 4), (500, 10), (10000, 200)])
def test_electrical_period_is_one_rotor_tooth(steps_per_rev, period):
    assert StepperShaft(steps_per_rev=steps_per_rev).steps_per_period == period


@pytest.mark.parametrize(("load_nm", "sign"), [(-2.5, 1), (2.5, -1)])
def test_overload_loses_whole_electrical_periods(load_nm, sign):
    shaft = StepperShaft(steps_per_rev=400)
    period = shaft.steps_per_period
    for k in range(1, 11):
        shaft.update(float(k), 0.0, DT_S)
    assert shaft.lost_steps == 0
    for k in range(11, 16):
        shaft.update(float(k), load_nm, DT_S)
    assert shaft.slip_events == 5
    assert shaft.lost_steps == sign * 5 * period
    for k in range(16, 30):
        real = shaft.update(float(k), 0.0, DT_S)
    assert shaft.lost_steps == sign * 5 * period
    assert shaft.commanded_steps - real == shaft.lost_steps


def test_pull_out_torque_falls_with_step_rate():
    shaft = StepperShaft(steps_per_rev=200, pull_out_torque_nm=2.0, corner_speed_rev_s=2.5)
    rates = [0.0, 100.0, 500.0, 2000.0, 10000.0]
    torques = [shaft.pull_out_torque_nm(rate) for rate in rates]
    assert torques[0] == 2.0
    assert all(later < earlier for earlier, later in zip(torques, torques[1:]))
    assert shaft.pull_out_torque_nm(500.0) == pytest.approx(1.0)  # corner: 2.5 rev/s * 200
    assert shaft.pull_out_torque_nm(-500.0) == pytest.approx(1.0)
    # same shaft speed, other resolution: same pull-out torque
    assert StepperShaft(steps_per_rev=10000).pull_out_torque_nm(25000.0) == pytest.approx(1.0)


def test_load_held_at_standstill_slips_at_speed():
    slow, fast = StepperShaft(steps_per_rev=200), StepperShaft(steps_per_rev=200)
    for k in range(1, 100):
        slow.update(0.05 * k, -1.5, DT_S)  # 50 steps/s: T_po = 1.82 N*m
        fast.update(1.0 * k, -1.5, DT_S)  # 1000 steps/s: T_po = 0.67 N*m
    assert slow.lost_steps == 0
    assert fast.lost_steps == 99 * fast.steps_per_period


def test_rejects_resolution_not_a_multiple_of_rotor_teeth():
    with pytest.raises(ValueError):
        StepperShaft(steps_per_rev=210)


# --- tentacle plant ----------------------------------------------------------

GEOMETRY = tk.TentacleGeometry()
PARAMS = TentacleArmParameters()


def shaft_angles_for(bends, geometry=GEOMETRY):
    return tk.cable_displacements_m(geometry, bends) / geometry.spool_radius_m


def test_straight_arm_carries_preload_only():
    plant = TentaclePlant()
    np.testing.assert_allclose(
        plant.load_torques_nm, PARAMS.cable_preload_n * PARAMS.spool_radius_m
    )
    np.testing.assert_allclose(plant.bends, 0.0, atol=1e-15)


def test_torques_positive_and_increasing_with_pull():
    plant = TentaclePlant()
    angles = np.zeros((3, 3))
    previous = -np.inf
    for pull_rad in np.linspace(0.0, 6.0, 25):
        angles[1, 2] = -pull_rad  # negative shaft angle reels cable in
        torques = plant.update(angles)
        assert np.all(torques >= 0.0)
        assert torques[1, 2] > previous
        previous = torques[1, 2]
    assert plant.bends[1, 0] > 0.5 and plant.bends[1, 1] == pytest.approx(
        GEOMETRY.cable_angles_rad[2] - 2 * np.pi
    )


def test_paid_out_cables_go_slack():
    plant = TentaclePlant()
    torques = plant.update(np.full((3, 3), 1.0))  # every spool pays out 10 mm
    np.testing.assert_array_equal(torques, 0.0)
    np.testing.assert_allclose(plant.cable_payout_m, 0.01)


def test_flat_solve_is_update_in_plain_floats():
    """The per-cycle path (``solve``, ``bends_flat``, ``load_torques_flat``) gives the very bits
    of the array API on a fresh plant, also when it answers a repeated input from the last
    equilibrium."""
    flat = TentaclePlant()
    rng = np.random.default_rng(3)
    angles = np.zeros(9)
    for step in range(60):
        if step % 3:  # every third call repeats the last angles (motors at rest)
            angles = angles + rng.normal(0.0, 0.3, 9)
        torques = flat.solve(angles.tolist())
        assert torques == flat.load_torques_flat
        grid = TentaclePlant()
        np.testing.assert_array_equal(
            np.reshape(torques, (3, 3)), grid.update(angles.reshape(3, 3))
        )
        np.testing.assert_array_equal(np.reshape(flat.bends_flat, (3, 2)), grid.bends)
        np.testing.assert_array_equal(flat.cable_tensions_n, grid.cable_tensions_n)


def test_repeated_angles_with_other_zero_signs_are_solved_again():
    plant = TentaclePlant()
    plant.solve([0.0] * 9)
    plant._last.torques_nm = ()  # a stale answer would show
    assert plant.solve([0.0] * 9) == ()
    assert len(plant.solve([-0.0] * 9)) == 9
    # the equilibrium before the last one too
    plant.solve([0.1] * 9)
    plant._before.torques_nm = ()
    assert len(plant.solve([-0.0] * 9)) == 9


def test_two_alternating_equilibria_are_answered_as_solved():
    """At rest the motors' load angles and the cable tensions can flip between two inputs a bit
    apart every cycle: the plant answers the one before the last from memory. Every answer
    (torques, tensions, bends) has the bits of a plant that solves each call afresh from the
    same active set (the reference: its memory of the one before cleared before each call)."""
    plant, reference = TentaclePlant(), TentaclePlant()
    rng = np.random.default_rng(7)
    a = rng.normal(0.0, 0.3, 9).tolist()
    b = [x + 1e-16 * (i % 2) for i, x in enumerate(a)]
    c = rng.normal(0.0, 0.6, 9).tolist()
    slack = [1.0] * 9  # another active set: an input remembered from it is solved again
    for angles in (a, b, a, b, a, c, b, c, b, slack, b, slack, c, a, c):
        reference._before = None
        torques = plant.solve(angles)
        assert torques == reference.solve(angles)
        assert plant.bends_flat == reference.bends_flat
        np.testing.assert_array_equal(plant.cable_tensions_n, reference.cable_tensions_n)
        np.testing.assert_array_equal(plant.cable_path_change_m, reference.cable_path_change_m)


@pytest.mark.parametrize("coupled", [False, True])
def test_real_bends_close_to_kinematic_command(coupled):
    geometry = tk.TentacleGeometry(coupled_routing=coupled)
    plant = TentaclePlant(TentacleArmParameters(coupled_routing=coupled))
    bends = np.array([[0.6, 0.4], [0.9, -2.0], [0.3, 3.0]])
    plant.update(shaft_angles_for(bends, geometry))
    real = tk.bend_vectors(plant.bends)
    commanded = tk.bend_vectors(bends)
    tolerance = 0.15 if coupled else 0.05  # coupled: distal tensions also bend proximal segments
    assert (
        np.linalg.norm(real - commanded, axis=1).max()
        < tolerance * np.linalg.norm(commanded, axis=1).max()
    )
    # under-bends (elastic backbone), never over-bends, when routing is decoupled
    if not coupled:
        assert np.all(plant.bends[:, 0] < bends[:, 0])
    # plant's own cable map agrees with the controllers' kinematics
    np.testing.assert_allclose(
        plant.cable_path_change_m, tk.cable_displacements_m(geometry, plant.bends), atol=1e-15
    )


@pytest.mark.parametrize("coupled", [False, True])
@given(
    angles=st.lists(st.floats(-8.0, 8.0), min_size=9, max_size=9).map(
        lambda a: np.reshape(a, (3, 3))
    )
)
def test_equilibrium_satisfies_statics(coupled, angles):
    params = TentacleArmParameters(coupled_routing=coupled, payload_kg=0.2)
    plant = TentaclePlant(params)
    plant.update(angles)
    geometry = tk.TentacleGeometry(coupled_routing=coupled)
    g = tk.cable_displacement_matrix_m(geometry)
    tension = plant.cable_tensions_n.ravel()
    elastic = np.repeat(
        np.asarray(params.bending_stiffness_nm2) / np.asarray(params.segment_length_m), 2
    )
    u = tk.bend_vectors(plant.bends).ravel()
    lever = np.array([0.625, 0.375, 0.125])
    payload = (0.2 * GRAVITY_M_S2 * lever[:, None] * np.array([[-1.0, 0.0]])).ravel()
    np.testing.assert_allclose(elastic * u + g.T @ tension - payload, 0.0, atol=1e-8)
    would_be = params.cable_preload_n + params.cable_stiffness_n_per_m * (
        plant.cable_path_change_m - plant.cable_payout_m
    )
    np.testing.assert_allclose(plant.cable_tensions_n, np.maximum(would_be, 0.0), atol=1e-8)


def test_normal_shapes_well_under_pull_out_torque():
    rng = np.random.default_rng(7)
    plant = TentaclePlant()
    for _ in range(300):
        bends = np.stack(
            [rng.uniform(0.0, np.radians(60), 3), rng.uniform(-np.pi, np.pi, 3)], axis=1
        )
        assert plant.update(shaft_angles_for(bends)).max() < 1.25


def test_extreme_bend_exceeds_pull_out_torque():
    plant = TentaclePlant()
    torques = plant.update(
        shaft_angles_for(np.array([[np.radians(150), 0.3], [0.0, 0.0], [0.0, 0.0]]))
    )
    assert torques.max() > 2.0


def test_heavy_payload_exceeds_pull_out_torque():
    assert TentaclePlant(TentacleArmParameters(payload_kg=0.1)).load_torques_nm.max() < 1.0
    heavy = TentaclePlant(TentacleArmParameters(payload_kg=1.0))
    assert heavy.load_torques_nm.max() > 2.0
    theta, phi = heavy.bends[0]
    assert theta > 0.05 and phi == pytest.approx(np.pi)  # sags towards gravity (-x)


def run_closed_loop(target_bends, steps_per_rev=1000, duration_s=2.0):
    """Ramp the issued pulses to the kinematic target; shafts and plant close the loop."""
    plant = TentaclePlant()
    shafts = [StepperShaft(steps_per_rev=steps_per_rev) for _ in range(9)]
    target = tk.cable_steps(
        GEOMETRY, tk.cable_displacements_m(GEOMETRY, target_bends), steps_per_rev
    ).ravel()
    torques = plant.load_torques_nm.ravel()
    n = int(duration_s / DT_S)
    for k in range(1, n + 1):
        fraction = min(1.0, 2.0 * k / n)
        real = [shaft.real_angle_rad for shaft in shafts]
        torques = plant.update(np.reshape(real, (3, 3))).ravel()
        for shaft, goal, torque in zip(shafts, target, torques):
            shaft.update(fraction * goal, torque, DT_S)
    plant.update(np.reshape([shaft.real_angle_rad for shaft in shafts], (3, 3)))
    return plant, shafts


def test_closed_loop_normal_bend_loses_no_steps():
    target = np.array([[np.radians(45), 0.0], [np.radians(30), 2.0], [np.radians(20), -1.0]])
    plant, shafts = run_closed_loop(target)
    assert all(shaft.lost_steps == 0 for shaft in shafts)
    np.testing.assert_allclose(plant.bends[:, 0], target[:, 0], rtol=0.06)


def test_closed_loop_extreme_bend_drifts_open_loop():
    target = np.array([[np.radians(170), 0.0], [0.0, 0.0], [0.0, 0.0]])
    plant, shafts = run_closed_loop(target)
    lost = [shaft.lost_steps for shaft in shafts]
    assert (
        lost[0] < 0 and lost[0] % shafts[0].steps_per_period == 0
    )  # pulling cable slipped towards pay-out
    assert plant.bends[0, 0] < np.radians(
        150
    )  # the real arm bends far less than the controller believes
    assert plant.load_torques_nm.max() <= 2.0 + 1e-9
