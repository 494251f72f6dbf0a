"""Safety monitoring logic: modes, transitions, stops, interaction levels, safeguards, impacts."""

from __future__ import annotations

import numpy as np
import pytest

from safety.impact import (
    DECELERATIONS_MM_S2,
    ENERGY_DENSITY_TABLE_J_CM2,
    POINT_END_EFFECTOR_AREA_CM2,
    STOP_DEPTHS_MM,
    energy_density_j_cm2,
    head_force_check,
    injury_check,
)
from safety.levels import (
    LevelClassifier,
    LevelGeometry,
    crisp_level,
    memberships,
    min_safe_distance_m,
)
from safety.modes import (
    DEFAULT_MODES,
    PRESENCE_INPUTS,
    EventCode,
    Interval,
    Mode,
    ModeConfig,
    MonitorInputs,
    SafetyMonitor,
    StopRequest,
)
from safety.safeguards import Safeguard, is_valid, missing, missing_by_category

ALL = 0xFFFFF


def inputs(**kw) -> MonitorInputs:
    base = dict(
        arm_speed_mm_s=0.0,
        human_distance_m=1.6,
        safeguards_installed=ALL,
        enabling_switch_held=True,
    )
    base.update(kw)
    return MonitorInputs(**base)


def monitor_in(mode: Mode, **kw) -> SafetyMonitor:
    m = SafetyMonitor(mode=mode, **kw)
    m.step(inputs())
    return m


# -- modes -----------------------------------------------------------------


def test_default_intervals_are_the_kr6_case_study():
    assert [DEFAULT_MODES[m].speed_mm_s.hi for m in (Mode.M1, Mode.M2, Mode.M3)] == [140, 250, 650]
    assert [DEFAULT_MODES[m].force_n.hi for m in (Mode.M1, Mode.M2, Mode.M3)] == [10, 50, 150]
    assert [(DEFAULT_MODES[m].distance_m.lo, DEFAULT_MODES[m].distance_m.hi) for m in Mode] == [
        (0.30, 1.10),
        (1.10, 1.50),
        (1.50, 2.00),
        (2.00, float("inf")),
    ]
    assert not DEFAULT_MODES[Mode.M4].authorised
    assert DEFAULT_MODES[Mode.M1].enabling_switch_required


# -- transitions up --------------------------------------------------------


def test_step_up_accepted_when_authorised_clear_and_guarded():
    m = SafetyMonitor(mode=Mode.M2)
    out = m.step(inputs(human_distance_m=1.6, mode_request=Mode.M3))
    assert out.active_mode == Mode.M3 and out.speed_limit_mm_s == 650
    assert EventCode.MODE_CHANGED in out.codes()


def test_step_up_rejected_when_human_too_close():
    m = SafetyMonitor(mode=Mode.M2)
    out = m.step(inputs(human_distance_m=1.3, mode_request=Mode.M3))
    assert out.active_mode == Mode.M2
    rejection = [e for e in out.events if e.code == EventCode.REJECT_HUMAN_TOO_CLOSE]
    assert rejection and "1.30 m" in rejection[0].reason


def test_step_up_rejected_when_a_safeguard_is_missing():
    m = SafetyMonitor(mode=Mode.M2)
    out = m.step(inputs(safeguards_installed=ALL & ~Safeguard.LIGHT_CURTAIN, mode_request=Mode.M3))
    assert out.active_mode == Mode.M2
    rejection = [e for e in out.events if e.code == EventCode.REJECT_SAFEGUARD_MISSING]
    assert rejection and "LIGHT_CURTAIN" in rejection[0].reason


def test_m4_is_not_authorised():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(human_distance_m=3.0, mode_request=Mode.M4))
    assert out.active_mode == Mode.M3 and EventCode.REJECT_NOT_AUTHORISED in out.codes()
    assert EventCode.MODE_CHANGED not in out.codes()


# -- transitions down ------------------------------------------------------


def test_step_down_slows_first_and_switches_when_within_the_target_interval():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(arm_speed_mm_s=600, mode_request=Mode.M2))
    assert out.active_mode == Mode.M3 and out.pending_mode == Mode.M2
    assert out.speed_limit_mm_s == 250 and EventCode.SLOW_DOWN_REQUESTED in out.codes()
    out = m.step(inputs(arm_speed_mm_s=400))
    assert out.active_mode == Mode.M3 and EventCode.SLOW_DOWN_REQUESTED in out.codes()
    out = m.step(inputs(arm_speed_mm_s=240))
    assert out.active_mode == Mode.M2 and out.pending_mode is None
    assert EventCode.MODE_CHANGED in out.codes() and out.stop_request == StopRequest.NONE


def test_non_consecutive_transition_goes_through_an_operational_stop():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(arm_speed_mm_s=300, human_distance_m=1.0, mode_request=Mode.M1))
    assert out.stop_request == StopRequest.OS and out.speed_limit_mm_s == 0
    assert out.active_mode == Mode.M3 and EventCode.VIA_OPERATIONAL_STOP in out.codes()
    out = m.step(inputs(arm_speed_mm_s=50, human_distance_m=1.0))
    assert out.stop_request == StopRequest.OS and out.active_mode == Mode.M3
    out = m.step(inputs(arm_speed_mm_s=0, human_distance_m=1.0))
    assert out.active_mode == Mode.M1 and out.stop_request == StopRequest.NONE
    assert {EventCode.MODE_CHANGED, EventCode.STOP_RELEASED} <= set(out.codes())


def test_non_consecutive_step_up_also_goes_through_an_operational_stop():
    m = SafetyMonitor(mode=Mode.M1)
    out = m.step(inputs(arm_speed_mm_s=100, mode_request=Mode.M3))
    assert out.stop_request == StopRequest.OS and out.active_mode == Mode.M1
    out = m.step(inputs(arm_speed_mm_s=0))
    assert out.active_mode == Mode.M3 and out.stop_request == StopRequest.NONE


def test_human_approach_engages_the_backup_mode_one_level_down():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(arm_speed_mm_s=500, human_distance_m=1.3))
    assert EventCode.BACKUP_MODE in out.codes() and out.pending_mode == Mode.M2
    assert out.speed_limit_mm_s == 250 and out.stop_request == StopRequest.NONE
    out = m.step(inputs(arm_speed_mm_s=200, human_distance_m=1.3))
    assert out.active_mode == Mode.M2


def test_human_inside_every_mode_minimum_is_an_operational_stop():
    m = SafetyMonitor(mode=Mode.M1)
    out = m.step(inputs(human_distance_m=0.2))
    assert out.stop_request == StopRequest.OS and EventCode.OS_HUMAN_IN_HAZARD in out.codes()


# -- stops -----------------------------------------------------------------


def test_estop_gives_es_latched_until_released_and_reset_at_standstill():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(arm_speed_mm_s=500, estop_pressed=True))
    assert out.stop_request == StopRequest.ES and out.speed_limit_mm_s == 0
    assert out.codes() == [EventCode.ES_ESTOP_PRESSED]
    assert m.step(inputs(estop_pressed=True)).codes() == [], "the cause is reported once"
    assert m.step(inputs()).stop_request == StopRequest.ES, "releasing alone does not restart"
    out = m.step(inputs(mode_request=Mode.M3, estop_pressed=True))
    assert out.stop_request == StopRequest.ES
    out = m.step(inputs(mode_request=Mode.M3))
    assert out.stop_request == StopRequest.NONE and EventCode.STOP_RELEASED in out.codes()


def test_force_above_the_mode_limit_is_an_emergency_stop():
    m = SafetyMonitor(mode=Mode.M1)
    assert m.step(inputs(human_distance_m=0.8, force_n=9.0)).stop_request == StopRequest.NONE
    out = m.step(inputs(human_distance_m=0.8, force_n=12.0))
    assert out.stop_request == StopRequest.ES and EventCode.ES_FORCE_LIMIT in out.codes()
    assert m.step(inputs(human_distance_m=0.8)).stop_request == StopRequest.ES, "latched"


def test_speed_far_above_the_limit_is_an_operational_stop_slightly_above_a_slow_down():
    m = monitor_in(Mode.M2)
    out = m.step(inputs(arm_speed_mm_s=260))
    assert out.stop_request == StopRequest.NONE and EventCode.SLOW_DOWN_REQUESTED in out.codes()
    out = m.step(inputs(arm_speed_mm_s=300))
    assert out.stop_request == StopRequest.OS and EventCode.OS_SPEED_LIMIT in out.codes()
    out = m.step(inputs(arm_speed_mm_s=0, mode_request=Mode.M2))
    assert out.stop_request == StopRequest.NONE and out.active_mode == Mode.M2


def test_configured_acceleration_limit_is_monitored():
    modes = dict(DEFAULT_MODES)
    c = modes[Mode.M2]
    modes[Mode.M2] = ModeConfig(
        c.speed_mm_s,
        c.force_n,
        c.distance_m,
        c.required_safeguards,
        acceleration_mm_s2=Interval(0, 2000),
    )
    m = SafetyMonitor(modes, mode=Mode.M2)
    out = m.step(inputs(acceleration_mm_s2=3000))
    assert out.stop_request == StopRequest.OS and EventCode.OS_ACCELERATION_LIMIT in out.codes()


def test_enabling_switch_release_in_m1_is_hold_to_run():
    m = SafetyMonitor(mode=Mode.M1)
    out = m.step(inputs(human_distance_m=0.8, enabling_switch_held=False))
    assert out.stop_request == StopRequest.OS and EventCode.OS_ENABLING_RELEASED in out.codes()
    assert m.step(inputs(human_distance_m=0.8)).stop_request == StopRequest.NONE


def test_leaving_an_operational_stop_while_its_cause_persists_is_rejected():
    m = monitor_in(Mode.M2)
    m.step(inputs(safeguards_installed=ALL & ~Safeguard.LASER_SCANNER))
    out = m.step(inputs(safeguards_installed=ALL & ~Safeguard.LASER_SCANNER, mode_request=Mode.M2))
    assert out.stop_request == StopRequest.OS and EventCode.REJECT_STOP_CAUSE_ACTIVE in out.codes()


def test_an_os_cause_that_would_not_hold_in_the_requested_mode_does_not_block_it():
    m = SafetyMonitor(mode=Mode.M1)
    m.step(inputs(human_distance_m=2.0, enabling_switch_held=False))  # OS: hold-to-run
    out = m.step(
        inputs(human_distance_m=2.0, enabling_switch_held=False, mode_request=Mode.M2)
    )  # M2 needs no enabling switch
    assert out.active_mode == Mode.M2 and out.stop_request == StopRequest.NONE
    assert EventCode.STOP_RELEASED in out.codes()
    m = SafetyMonitor(mode=Mode.M1)
    m.step(inputs(human_distance_m=0.8, enabling_switch_held=False))
    out = m.step(
        inputs(human_distance_m=0.8, enabling_switch_held=False, mode_request=Mode.M1)
    )  # the cause holds in M1 itself
    assert out.stop_request == StopRequest.OS
    assert EventCode.REJECT_STOP_CAUSE_ACTIVE in out.codes()


# -- presence sensing (light curtain, safety mats) -------------------------

CURTAIN, MAT = frozenset({"light_curtain"}), frozenset({"safety_mat"})


def test_default_presence_stops_guard_the_perimeter_and_the_collaboration_zone():
    assert PRESENCE_INPUTS == {"light_curtain", "safety_mat"}
    assert [DEFAULT_MODES[m].presence_stops for m in Mode] == [
        frozenset(),
        MAT,
        CURTAIN | MAT,
        CURTAIN | MAT,
    ]


def test_light_curtain_in_m3_is_an_operational_stop_reported_on_the_rising_edge_only():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(arm_speed_mm_s=400, presence=CURTAIN))
    assert out.stop_request == StopRequest.OS and out.speed_limit_mm_s == 0
    cause = [e for e in out.events if e.code == EventCode.OS_LIGHT_CURTAIN]
    assert len(cause) == 1 and "light_curtain" in cause[0].reason and "M3" in cause[0].reason
    assert (
        EventCode.OS_LIGHT_CURTAIN
        not in m.step(inputs(arm_speed_mm_s=100, presence=CURTAIN)).codes()
    )
    assert EventCode.OS_LIGHT_CURTAIN not in m.step(inputs()).codes()
    out = m.step(inputs(presence=CURTAIN))
    assert out.stop_request == StopRequest.OS and EventCode.OS_LIGHT_CURTAIN in out.codes(), (
        "a new edge"
    )


def test_presence_in_m1_does_not_stop_a_person_belongs_there():
    m = SafetyMonitor(mode=Mode.M1)
    for presence in (CURTAIN, MAT, CURTAIN | MAT):
        out = m.step(inputs(arm_speed_mm_s=100, human_distance_m=0.8, presence=presence))
        assert out.stop_request == StopRequest.NONE and out.active_mode == Mode.M1
        assert not {EventCode.OS_LIGHT_CURTAIN, EventCode.OS_SAFETY_MAT} & set(out.codes())


def test_safety_mat_in_m2_is_an_operational_stop_the_curtain_is_not():
    m = monitor_in(Mode.M2)
    out = m.step(inputs(arm_speed_mm_s=200, human_distance_m=1.2, presence=CURTAIN))
    assert out.stop_request == StopRequest.NONE, "in M2 the curtain is passed on purpose"
    out = m.step(inputs(arm_speed_mm_s=200, human_distance_m=1.2, presence=MAT))
    assert out.stop_request == StopRequest.OS
    cause = [e for e in out.events if e.code == EventCode.OS_SAFETY_MAT]
    assert len(cause) == 1 and "safety_mat" in cause[0].reason and "M2" in cause[0].reason


def test_request_into_a_mode_whose_presence_input_detects_someone_is_rejected():
    m = monitor_in(Mode.M2)
    out = m.step(inputs(human_distance_m=1.6, presence=CURTAIN, mode_request=Mode.M3))
    assert out.active_mode == Mode.M2 and out.stop_request == StopRequest.NONE
    rejection = [e for e in out.events if e.code == EventCode.REJECT_PRESENCE_DETECTED]
    assert (
        len(rejection) == 1
        and "light_curtain" in rejection[0].reason
        and "M3" in rejection[0].reason
    )
    assert int(EventCode.REJECT_PRESENCE_DETECTED) == 0xFF1D
    assert m.step(inputs(human_distance_m=1.6, mode_request=Mode.M3)).active_mode == Mode.M3


def test_presence_rejection_comes_after_distance_and_before_safeguards():
    m = monitor_in(Mode.M2)
    out = m.step(inputs(human_distance_m=1.3, presence=CURTAIN, mode_request=Mode.M3))
    assert EventCode.REJECT_HUMAN_TOO_CLOSE in out.codes()
    assert EventCode.REJECT_PRESENCE_DETECTED not in out.codes()
    out = m.step(
        inputs(presence=CURTAIN, safeguards_installed=ALL & ~Safeguard.FENCE, mode_request=Mode.M3)
    )
    assert EventCode.REJECT_PRESENCE_DETECTED in out.codes()
    assert EventCode.REJECT_SAFEGUARD_MISSING not in out.codes()


def test_unknown_presence_input_is_a_value_error_naming_the_accepted_ones_and_changes_nothing():
    m = monitor_in(Mode.M3)
    with pytest.raises(ValueError, match=r"'door_switch'.*accepted: light_curtain, safety_mat"):
        m.step(inputs(arm_speed_mm_s=900, presence=frozenset({"door_switch"})))
    assert m.stop == StopRequest.NONE and m.mode == Mode.M3
    with pytest.raises(ValueError, match="accepted: light_curtain, safety_mat"):
        ModeConfig(Interval(), Interval(), Interval(), 0, presence_stops=frozenset({"radar"}))


def test_operational_stop_on_the_mats_is_left_by_requesting_m1_at_standstill():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(arm_speed_mm_s=300, human_distance_m=0.8, presence=MAT))
    assert out.stop_request == StopRequest.OS and EventCode.OS_SAFETY_MAT in out.codes()
    out = m.step(inputs(human_distance_m=0.8, presence=MAT, mode_request=Mode.M3))
    assert out.stop_request == StopRequest.OS and EventCode.REJECT_STOP_CAUSE_ACTIVE in out.codes()
    out = m.step(
        inputs(arm_speed_mm_s=50, human_distance_m=0.8, presence=MAT, mode_request=Mode.M1)
    )
    assert out.stop_request == StopRequest.OS and EventCode.REJECT_NOT_STANDSTILL in out.codes()
    out = m.step(inputs(human_distance_m=0.8, presence=MAT, mode_request=Mode.M1))
    assert out.active_mode == Mode.M1 and out.stop_request == StopRequest.NONE
    assert {EventCode.MODE_CHANGED, EventCode.STOP_RELEASED} <= set(out.codes())
    out = m.step(inputs(arm_speed_mm_s=100, human_distance_m=0.8, presence=MAT))
    assert out.stop_request == StopRequest.NONE and out.speed_limit_mm_s == 140


def test_presence_stop_is_not_restarted_by_a_pending_backup_mode_alone():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(arm_speed_mm_s=400, human_distance_m=1.3, presence=CURTAIN))
    assert out.stop_request == StopRequest.OS and out.pending_mode == Mode.M2
    for _ in range(3):  # the person has left, the arm stands still: no restart without a request
        out = m.step(inputs(human_distance_m=2.5))
        assert out.stop_request == StopRequest.OS and out.active_mode == Mode.M3
    out = m.step(inputs(human_distance_m=2.5, mode_request=Mode.M3))
    assert out.stop_request == StopRequest.NONE and EventCode.STOP_RELEASED in out.codes()


def test_presence_event_codes_are_the_documented_ones():
    assert (int(EventCode.OS_LIGHT_CURTAIN), int(EventCode.OS_SAFETY_MAT)) == (0xFF26, 0xFF27)


# -- interaction levels ----------------------------------------------------


def test_min_safe_distance_formula():
    assert min_safe_distance_m(0.65, 0.3, 0.05, 0.05, 1.6, 0.1) == pytest.approx(0.65 * 0.4 + 0.16)


@pytest.mark.parametrize(
    "geometry",
    [
        LevelGeometry(),
        LevelGeometry(v2max_m_s=2.0, v3max_m_s=3.0),
        LevelGeometry(robot_stop_s=1.0, human_reach_m=0.0),
    ],
)
def test_borders_are_monotone_and_levels_grow_with_distance(geometry):
    edges = [x for border in geometry.borders_m() for x in border]
    assert edges == sorted(edges)
    d = np.linspace(0.0, 4.0, 801)
    levels = [crisp_level(x, geometry) for x in d]
    assert levels == sorted(levels) and levels[0] == 1 and levels[-1] == 4
    for x in d:
        assert sum(memberships(x, geometry)) == pytest.approx(1.0)


def test_default_borders_follow_the_documented_reading():
    (lo1, hi1), (lo2, hi2), (lo3, hi3) = LevelGeometry().borders_m()
    assert (lo1, hi1) == pytest.approx((0.9, 1.2))  # D1, D1 + max(0.25*0.4, 0.3)
    assert hi3 == pytest.approx(2.1)  # max(D2 + H, D1 + 1.2)


def test_hysteresis_no_chattering_when_distance_dithers_at_a_border():
    lo, hi = LevelGeometry().borders_m()[0]
    c = LevelClassifier()
    assert c.update(0.5) == 1
    dither = [lo + 0.01, hi - 0.01] * 20
    assert {c.update(x) for x in dither} == {1}, "no switch up until the lower level's maximum"
    assert c.update(hi) == 2
    assert {c.update(x) for x in dither} == {2}, "no switch down until the upper level's minimum"
    assert c.update(lo) == 1


def test_level_changes_are_reported_by_the_monitor():
    m = SafetyMonitor(mode=Mode.M1)
    m.step(inputs(human_distance_m=0.5))
    out = m.step(inputs(human_distance_m=1.25))
    assert out.interaction_level == 2 and EventCode.LEVEL_CHANGED in out.codes()


# -- safeguards (Tab. 4 / Fig. 3 style) -----------------------------------


def test_safeguard_set_passes_when_all_required_are_installed():
    required = DEFAULT_MODES[Mode.M2].required_safeguards
    installed = required | Safeguard.FENCE | Safeguard.DISPLAY
    assert is_valid(installed, required) and missing(installed, required) == 0


def test_safeguard_set_fails_and_names_the_missing_category():
    required = DEFAULT_MODES[Mode.M3].required_safeguards
    installed = required & ~Safeguard.FENCE & ~Safeguard.TRAINED_OPERATOR
    assert not is_valid(installed, required)
    assert missing_by_category(installed, required) == {
        "physical": int(Safeguard.FENCE),
        "personnel": int(Safeguard.TRAINED_OPERATOR),
    }


def test_losing_a_required_safeguard_while_running_is_an_operational_stop():
    m = monitor_in(Mode.M3)
    out = m.step(inputs(safeguards_installed=ALL & ~Safeguard.FENCE))
    assert out.stop_request == StopRequest.OS and EventCode.OS_SAFEGUARD_LOST in out.codes()


def test_event_codes_are_distinct_and_manufacturer_specific():
    codes = [int(c) for c in EventCode]
    assert len(set(codes)) == len(codes) and all(0xFF10 <= c <= 0xFF3F for c in codes)


# -- impact ----------------------------------------------------------------


def test_impact_table_flags_exactly_the_four_injury_cells():
    flagged = injury_check(ENERGY_DENSITY_TABLE_J_CM2)
    cells = {(STOP_DEPTHS_MM[i], DECELERATIONS_MM_S2[j]) for i, j in zip(*np.nonzero(flagged))}
    assert cells == {(20, 5000), (25, 5000), (30, 4000), (30, 5000)}


def test_energy_density_of_a_linear_contact_reproduces_a_table_cell():
    depth_m, e_target = 0.020, 2.59  # the 20 mm / 5000 mm/s^2 cell
    work_j = e_target * POINT_END_EFFECTOR_AREA_CM2
    s = np.linspace(0.0, depth_m, 201)
    f = 2.0 * work_j / depth_m * s / depth_m  # F rises linearly to 2W/depth
    rebound = (s[::-1][1:], f[::-1][1:] * 0.5)  # unloading must not count
    e = energy_density_j_cm2(
        np.r_[f, rebound[1]], np.r_[s, rebound[0]], POINT_END_EFFECTOR_AREA_CM2
    )
    assert e == pytest.approx(e_target, rel=1e-9)
    assert injury_check(e) is True
    assert injury_check(2.52) is False


def test_energy_density_rejects_bad_input():
    with pytest.raises(ValueError):
        energy_density_j_cm2([1.0, 2.0], [0.0, 0.01], 0.0)


def test_head_force_criteria():
    assert [head_force_check(f) for f in (100, 131, 661)] == ["ok", "pain", "injury"]
