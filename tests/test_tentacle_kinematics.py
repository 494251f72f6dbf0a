"""Tests of controllers.tentacle_kinematics (constant-curvature tentacle arm)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import tentacle_kinematics as tk

GEOMETRY = tk.TentacleGeometry(segment_length_m=(0.3, 0.25, 0.2))
BOTH_ROUTINGS = [
    GEOMETRY,
    tk.TentacleGeometry(segment_length_m=(0.3, 0.25, 0.2), coupled_routing=True),
]

bend = st.tuples(st.floats(1e-3, 3.0), st.floats(-np.pi, np.pi, exclude_min=True))
bends3 = st.lists(bend, min_size=3, max_size=3).map(np.array)


def wrapped(angle):
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@pytest.mark.parametrize("geometry", BOTH_ROUTINGS, ids=["decoupled", "coupled"])
@given(bends=bends3)
def test_forward_inverse_round_trip(geometry, bends):
    dl = tk.cable_displacements_m(geometry, bends)
    recovered = tk.bends_from_cable_displacements(geometry, dl)
    np.testing.assert_allclose(recovered[:, 0], bends[:, 0], atol=1e-9)
    np.testing.assert_allclose(wrapped(recovered[:, 1] - bends[:, 1]), 0.0, atol=1e-6)
    assert np.all(recovered[:, 1] > -np.pi) and np.all(recovered[:, 1] <= np.pi)


@given(bends=bends3)
def test_decoupled_displacements_match_formula(bends):
    beta = 2.0 * np.pi * np.arange(3) / 3
    expected = -GEOMETRY.cable_radius_m * bends[:, :1] * np.cos(bends[:, 1:] - beta)
    np.testing.assert_allclose(tk.cable_displacements_m(GEOMETRY, bends), expected, atol=1e-12)


@given(bends=bends3)
def test_coupled_cable_sums_proximal_bending(bends):
    decoupled = tk.cable_displacements_m(BOTH_ROUTINGS[0], bends)
    coupled = tk.cable_displacements_m(BOTH_ROUTINGS[1], bends)
    np.testing.assert_allclose(coupled, np.cumsum(decoupled, axis=0), atol=1e-12)


@pytest.mark.parametrize("geometry", BOTH_ROUTINGS, ids=["decoupled", "coupled"])
@given(bends=bends3)
def test_cable_displacements_of_a_segment_sum_to_zero(geometry, bends):
    dl = tk.cable_displacements_m(geometry, bends)
    np.testing.assert_allclose(dl.sum(axis=1), 0.0, atol=1e-12)


def test_inverse_discards_common_mode():
    bends = np.array([[0.4, 0.2], [1.0, -2.5], [0.1, np.pi]])
    dl = tk.cable_displacements_m(GEOMETRY, bends)
    stretched = dl + np.array([[0.003], [-0.001], [0.002]])
    np.testing.assert_allclose(
        tk.bends_from_cable_displacements(GEOMETRY, stretched),
        tk.bends_from_cable_displacements(GEOMETRY, dl),
        atol=1e-12,
    )


def test_straight_arm_and_its_inverse():
    straight = np.zeros((3, 2))
    expected = np.eye(4)
    expected[2, 3] = sum(GEOMETRY.segment_length_m)
    np.testing.assert_allclose(tk.tip_pose(GEOMETRY, straight), expected, atol=1e-15)
    np.testing.assert_array_equal(
        tk.bends_from_cable_displacements(GEOMETRY, np.zeros((3, 3))), straight
    )


@pytest.mark.parametrize("phi", [0.0, np.pi / 2, np.pi, -2.0])
def test_single_segment_quarter_circle_tip(phi):
    length = 0.4
    geometry = tk.TentacleGeometry(segment_length_m=(length,))
    pose = tk.tip_pose(geometry, np.array([[np.pi / 2, phi]]))
    radius = 2.0 * length / np.pi
    np.testing.assert_allclose(
        pose[:3, 3], [radius * np.cos(phi), radius * np.sin(phi), radius], atol=1e-12
    )
    np.testing.assert_allclose(pose[:3, 2], [np.cos(phi), np.sin(phi), 0.0], atol=1e-12)


def test_quarter_circle_on_distal_segment_and_straight_after_proximal_bend():
    length = 0.25
    geometry = tk.TentacleGeometry(segment_length_m=(length,) * 3)
    r = 2.0 * length / np.pi
    distal = tk.tip_pose(geometry, np.array([[0.0, 0.0], [0.0, 0.0], [np.pi / 2, 0.0]]))
    np.testing.assert_allclose(distal[:3, 3], [r, 0.0, 2 * length + r], atol=1e-12)
    proximal = tk.tip_pose(geometry, np.array([[np.pi / 2, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(proximal[:3, 3], [r + 2 * length, 0.0, r], atol=1e-12)


@given(bends=bends3)
def test_tip_orientation_is_a_rotation(bends):
    rotation = tk.tip_pose(GEOMETRY, bends)[:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)


@settings(max_examples=200)
@given(
    signed=st.lists(st.floats(-3.0, 3.0, allow_subnormal=False), min_size=3, max_size=3).map(
        np.array
    )
)
def test_planar_case_reproduces_paper_chord_rule(signed):
    frames = tk.segment_frames(GEOMETRY, tk.planar_bends(signed))
    joints = frames[:, :3, 3]
    np.testing.assert_allclose(joints[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(
        joints[:, [2, 0]], tk.planar_chord_points(GEOMETRY, signed), atol=1e-12
    )
    # the rule itself, segment by segment: chord angle to O-X and chord length
    chords = np.diff(joints[:, [2, 0]], axis=0)
    lengths = np.asarray(GEOMETRY.segment_length_m)
    for k in range(3):
        expected_angle = signed[:k].sum() + signed[k] / 2.0
        expected_length = (
            lengths[k] if signed[k] == 0 else 2 * lengths[k] * np.sin(signed[k] / 2) / signed[k]
        )
        assert np.hypot(*chords[k]) == pytest.approx(expected_length, abs=1e-12)
        if expected_length > 0:
            assert wrapped(
                np.arctan2(chords[k][1], chords[k][0]) - expected_angle
            ) == pytest.approx(0.0, abs=1e-9)


def test_planar_chord_tends_to_arc_length_when_straight():
    points = tk.planar_chord_points(GEOMETRY, np.array([1e-9, 0.0, -1e-9]))
    np.testing.assert_allclose(points[-1], [0.75, 0.0], atol=1e-9)


def test_backbone_points_follow_the_arcs():
    bends = np.array([[1.2, 0.5], [0.0, 0.0], [2.0, -1.0]])
    n = 10
    points = tk.backbone_points(GEOMETRY, bends, n=n)
    assert points.shape == (3 * n + 1, 3)
    np.testing.assert_allclose(points[0], 0.0)
    frames = tk.segment_frames(GEOMETRY, bends)
    np.testing.assert_allclose(points[::n], frames[:, :3, 3], atol=1e-12)
    # equal arc steps on a circle of radius L/theta: equal chords 2 (L/theta) sin(theta/(2n))
    for s, (theta, _) in enumerate(bends):
        length = GEOMETRY.segment_length_m[s]
        gaps = np.linalg.norm(np.diff(points[s * n : (s + 1) * n + 1], axis=0), axis=1)
        expected = length / n if theta == 0 else 2 * length / theta * np.sin(theta / (2 * n))
        np.testing.assert_allclose(gaps, expected, atol=1e-12)


@pytest.mark.parametrize("steps_per_rev", [200, 500, 10000])
def test_steps_through_the_spool(steps_per_rev):
    one_turn_m = 2 * np.pi * GEOMETRY.spool_radius_m
    dl = np.array([[one_turn_m, -one_turn_m / 4, 0.0]])
    steps = tk.cable_steps(GEOMETRY, dl, steps_per_rev)
    np.testing.assert_allclose(steps, [[steps_per_rev, -steps_per_rev / 4, 0.0]])
    np.testing.assert_allclose(tk.cable_displacement_from_steps(GEOMETRY, steps, steps_per_rev), dl)


def test_geometry_rejects_too_few_cables():
    with pytest.raises(ValueError):
        tk.TentacleGeometry(n_cables=2)
