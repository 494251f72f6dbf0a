"""The person in the robot cell and what the safety sensors see of them
(devices/plants/human.py)."""

from __future__ import annotations

import numpy as np
import pytest

from devices.plants.human import Contact, HumanInCell

V_PATH = [(0.0, 3.0), (2.0, 1.0), (4.0, 3.0)]  # walks in to 1 m and back out, 1 m/s


# -- motion ----------------------------------------------------------------


def test_distance_is_piecewise_linear_and_constant_outside_the_path():
    h = HumanInCell(path=V_PATH)
    assert [h.distance_m(t) for t in (-1.0, 0.0, 0.5, 2.0, 3.25, 4.0, 9.0)] == pytest.approx(
        [3.0, 3.0, 2.5, 1.0, 2.25, 3.0, 3.0]
    )
    assert HumanInCell().distance_m(123.0) == 3.0, "default: standing 3 m away"


def test_approach_speed_is_positive_approaching_and_uses_the_segment_starting_at_a_breakpoint():
    h = HumanInCell(path=[(1.0, 3.0), (3.0, 1.0), (4.0, 1.0), (5.0, 2.5)])
    assert h.approach_speed_m_s(0.5) == 0.0, "before the path"
    assert h.approach_speed_m_s(1.0) == pytest.approx(1.0)
    assert h.approach_speed_m_s(2.0) == pytest.approx(1.0)
    assert h.approach_speed_m_s(3.0) == 0.0, "the standing segment starts at 3 s"
    assert h.approach_speed_m_s(4.0) == pytest.approx(-1.5), "walking away"
    assert h.approach_speed_m_s(5.0) == 0.0 and h.approach_speed_m_s(7.0) == 0.0


def test_crossings_are_exact_and_in_time_order():
    h = HumanInCell(path=V_PATH)
    assert h.crossings(1.5) == [(1.5, "in"), (2.5, "out")]
    assert h.crossings(0.5) == [] and h.crossings(3.5) == []


def test_touching_the_border_is_no_crossing_dwelling_on_it_crosses_when_leaving():
    assert HumanInCell(path=V_PATH).crossings(1.0) == [], "touches 1 m and turns back"
    assert HumanInCell(path=V_PATH).crossings(3.0) == [], "starts and ends on the border"
    h = HumanInCell(path=[(0.0, 2.0), (1.0, 1.3), (3.0, 1.3), (4.0, 0.5), (5.0, 1.3), (6.0, 2.0)])
    assert h.crossings(1.3) == [(3.0, "in"), (5.0, "out")]
    h = HumanInCell(path=[(0.0, 1.3), (1.0, 0.5), (2.0, 2.0)])
    assert h.crossings(1.3) == [(pytest.approx(1.0 + 0.8 / 1.5), "out")], "started on it: no 'in'"


# -- presence sensors --------------------------------------------------------


def test_light_curtain_is_interrupted_while_the_body_slab_overlaps_its_plane():
    h = HumanInCell(path=[(0.0, 2.0), (2.0, 0.0)])  # 1 m/s; curtain at 1.3 m, body 0.3 m deep
    assert not h.light_curtain_interrupted(0.54)  # front of the body at 1.31 m
    assert h.light_curtain_interrupted(0.56)
    assert h.light_curtain_interrupted(0.70)
    assert h.light_curtain_interrupted(0.84)
    assert not h.light_curtain_interrupted(0.86)  # back of the body at 1.29 m: passed through
    wide = HumanInCell(path=[(0.0, 1.6)], light_curtain_m=1.3, body_depth_m=0.7)
    assert wide.light_curtain_interrupted(0.0)


def test_safety_mats_are_occupied_over_their_span_inclusive():
    h = HumanInCell(path=[(0.0, 1.5), (1.0, 0.5)])
    assert not h.mat_occupied(0.3) and h.mat_occupied(0.4) and h.mat_occupied(1.0)
    ring = HumanInCell(path=[(0.0, 0.2)], mat_span_m=(0.5, 1.1))
    assert not ring.mat_occupied(0.0), "inside the inner edge of the mats"


def test_enabling_switch_and_estop_are_held_over_half_open_intervals():
    h = HumanInCell(enabling=[(1.0, 2.0), (3.0, 3.5)], estop=[(2.5, 2.75)])
    assert [h.enabling_held(t) for t in (0.9, 1.0, 1.99, 2.0, 3.2, 3.5)] == [
        False,
        True,
        True,
        False,
        True,
        False,
    ]
    assert [h.estop_pressed(t) for t in (2.49, 2.5, 2.7, 2.75)] == [False, True, True, False]
    assert not HumanInCell().enabling_held(0.0) and not HumanInCell().estop_pressed(0.0)


# -- contact -----------------------------------------------------------------


def test_contact_force_is_a_trapezoid_and_overlapping_contacts_add():
    c = Contact(t_s=1.0, force_n=40.0, rise_s=0.2, hold_s=0.5, fall_s=0.4)
    h = HumanInCell(path=[(0.0, 0.5)], contacts=[c])
    times = [0.99, 1.0, 1.1, 1.2, 1.5, 1.7, 1.8, 2.1, 2.2]
    assert [h.contact_force_n(t) for t in times] == pytest.approx(
        [0.0, 0.0, 20.0, 40.0, 40.0, 40.0, 30.0, 0.0, 0.0]
    )
    two = HumanInCell(path=[(0.0, 0.5)], contacts=[c, Contact(t_s=1.5, force_n=5.0, rise_s=0.0)])
    assert two.contact_force_n(1.5) == pytest.approx(45.0), "a zero rise is a step"


def test_contact_force_acts_only_within_reach():
    c = Contact(t_s=0.0, force_n=30.0, rise_s=0.0, hold_s=10.0)
    h = HumanInCell(path=[(0.0, 1.5), (6.0, 0.3)], contacts=[c])  # 0.2 m/s, reach 0.9 m at 3 s
    assert h.contact_force_n(2.9) == 0.0
    assert h.contact_force_n(3.0) == pytest.approx(30.0)
    assert h.contact_force_n(5.0) == pytest.approx(30.0)
    assert HumanInCell(path=[(0.0, 0.95)], contacts=[c], reach_m=1.0).contact_force_n(1.0) == 30.0


# -- scanner -----------------------------------------------------------------


def test_scanner_clips_to_its_range_and_is_exact_without_noise():
    h = HumanInCell(path=[(0.0, 7.0), (7.0, 0.0)], scanner_range_m=5.0)
    assert h.scanner_m(0.0) == 5.0, "beyond the range it reports the range"
    assert h.scanner_m(4.0) == pytest.approx(3.0)
    noisy = HumanInCell(path=[(0.0, 0.01)], scanner_noise_m=0.5)
    readings = [noisy.scanner_m(0.0) for _ in range(200)]
    assert min(readings) == 0.0 and max(readings) > 0.01, "clipped at 0, not below"
    far = HumanInCell(path=[(0.0, 4.99)], scanner_noise_m=0.5)
    assert max(far.scanner_m(0.0) for _ in range(200)) == 5.0


def test_scanner_noise_is_deterministic_for_a_seed_one_draw_per_call():
    def readings(seed):
        h = HumanInCell(path=[(0.0, 2.0)], scanner_noise_m=0.05, seed=seed)
        return [h.scanner_m(0.1 * k) for k in range(500)]

    a, b, c = readings(7), readings(7), readings(8)
    assert a == b and a != c
    assert np.std(a) == pytest.approx(0.05, rel=0.15) and np.mean(a) == pytest.approx(2.0, abs=0.01)
    expected = 2.0 + np.random.default_rng(7).normal(0.0, 0.05, 500)
    assert a == pytest.approx(list(expected), abs=1e-12)


# -- selector ----------------------------------------------------------------


def test_selector_reports_the_latest_position_at_or_before_t():
    h = HumanInCell(selector=[(1.0, 3), (5.0, 1), (6.0, 2)])
    assert [h.selector_mode(t) for t in (0.0, 1.0, 4.9, 5.0, 5.5, 60.0)] == [None, 3, 3, 1, 1, 2]
    assert HumanInCell().selector_mode(10.0) is None


# -- validation ----------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(path=[]), r"path must have at least one"),
        (dict(path=[(0.0, 3.0), (0.0, 2.0)]), r"path times must be strictly increasing: path\[1\]"),
        (dict(path=[(1.0, 3.0), (0.5, 2.0)]), r"strictly increasing"),
        (dict(path=[(0.0, -0.1)]), r"path\[0\] distance_m must be >= 0 m"),
        (dict(path=[(0.0, float("nan"))]), r"path\[0\] distance_m must be a finite number"),
        (dict(path=[(0.0,)]), r"path\[0\] must be a pair"),
        (dict(enabling=[(2.0, 2.0)]), r"enabling\[0\]: t_off must be > t_on"),
        (dict(estop=[(0.0, 1.0), (3.0, 1.0)]), r"estop\[1\]: t_off must be > t_on"),
        (dict(contacts=[(0.0, 10.0)]), r"contacts\[0\] must be a Contact"),
        (dict(reach_m=-1.0), r"reach_m must be >= 0 m"),
        (dict(light_curtain_m=-0.5), r"light_curtain_m must be >= 0 m"),
        (dict(body_depth_m=0.0), r"body_depth_m must be > 0 m"),
        (
            dict(mat_span_m=(1.1, 0.5)),
            r"mat_span_m must be \(inner, outer\) with 0 <= inner <= outer",
        ),
        (dict(mat_span_m=(-0.1, 1.1)), r"mat_span_m\[0\] \(inner\) must be >= 0 m"),
        (dict(scanner_range_m=0.0), r"scanner_range_m must be > 0 m"),
        (dict(scanner_noise_m=-0.01), r"scanner_noise_m must be >= 0 m"),
        (dict(seed=-1), r"seed must be an integer >= 0"),
        (dict(seed=1.5), r"seed must be an integer >= 0"),
        (dict(selector=[(0.0, 5)]), r"selector\[0\] mode must be an integer in 1..4"),
        (dict(selector=[(0.0, 0)]), r"selector\[0\] mode must be an integer in 1..4"),
        (dict(selector=[(1.0, 1), (1.0, 2)]), r"selector times must be strictly increasing"),
    ],
)
def test_bad_constructor_input_is_a_precise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HumanInCell(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(t_s=0.0, force_n=0.0), r"Contact.force_n must be > 0 N"),
        (dict(t_s=0.0, force_n=-5.0), r"Contact.force_n must be > 0 N"),
        (dict(t_s=0.0, force_n=5.0, rise_s=-0.1), r"Contact.rise_s must be >= 0 s"),
        (dict(t_s=0.0, force_n=5.0, hold_s=-1.0), r"Contact.hold_s must be >= 0 s"),
        (
            dict(t_s=0.0, force_n=5.0, fall_s=float("inf")),
            r"Contact.fall_s must be a finite number",
        ),
        (dict(t_s=float("nan"), force_n=5.0), r"Contact.t_s must be a finite number"),
    ],
)
def test_bad_contact_is_a_precise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Contact(**kwargs)


def test_crossings_rejects_a_non_finite_border():
    with pytest.raises(ValueError, match="border_m must be a finite number"):
        HumanInCell().crossings(float("nan"))
