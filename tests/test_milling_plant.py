"""The milling-process plant: exact first-order force, contact loss, the D_f schedule."""

from __future__ import annotations

import math

import pytest

from devices.plants.milling import PRESETS, DfSchedule, MillingProcess


def test_presets_are_the_sources():
    assert PRESETS == {"simulation": 50.0, "cibatool": 85.0, "aluminium_7075": 143.0}


def test_exact_step_matches_the_closed_form_and_the_steady_state():
    mill = MillingProcess(stiffness_n_per_mm=50.0, damping=DfSchedule.constant(2.0))
    for _ in range(10):
        mill.step(6.0, 0.004)
    tau = 2.0 / 50.0
    assert mill.force_n == pytest.approx(12.0 * (1 - math.exp(-0.04 / tau)), rel=1e-12)
    for _ in range(1000):
        mill.step(6.0, 0.004)
    assert mill.force_n == pytest.approx(2.0 * 6.0, rel=1e-9)  # f = D_f v
    # one long step gives what many short ones give
    a = MillingProcess(50.0, DfSchedule.constant(1.0))
    b = MillingProcess(50.0, DfSchedule.constant(1.0))
    a.step(5.0, 0.04)
    for _ in range(8):
        b.step(5.0, 0.005)
    assert a.force_n == pytest.approx(b.force_n, rel=1e-12)
    assert a.removed_mm == pytest.approx(b.removed_mm, rel=1e-12)


def test_removed_material_is_the_tool_advance_minus_the_engagement():
    mill = MillingProcess(50.0, DfSchedule.constant(1.0))
    for _ in range(100):
        mill.step(4.0, 0.004)
    assert mill.removed_mm == pytest.approx(4.0 * 0.4 - mill.force_n / 50.0, rel=1e-12)


def test_out_of_contact_force_is_zero_and_the_tool_reengages_at_the_cut_surface():
    mill = MillingProcess(50.0, DfSchedule.constant(1.0))
    for _ in range(200):
        mill.step(10.0, 0.004)
    removed = mill.removed_mm
    f = mill.step(-20.0, 0.1)  # backs off: the force crosses 0 within the step
    assert f == 0.0 and not mill.in_contact and mill.gap_mm < 0.0
    assert mill.removed_mm > removed  # it still cut until the crossing
    gap, removed = mill.gap_mm, mill.removed_mm
    assert mill.step(5.0, 0.004) == 0.0 and mill.gap_mm == pytest.approx(gap + 0.02)
    assert mill.removed_mm == removed  # nothing grows back, nothing is cut in the air
    while mill.gap_mm < 0.0:
        mill.step(5.0, 0.004)
    assert mill.in_contact and mill.force_n > 0.0


def test_schedule_steps_ramps_and_bad_input():
    s = DfSchedule([(0, 1.0), (4, 1.0), (4, 2.0), (10, 2.0), (16, 0.5)])
    assert s(-1) == 1.0 and s(3.999) == 1.0 and s(4.0) == 2.0 and s(13.0) == pytest.approx(1.25)
    assert s(99) == 0.5 and s.steps_at() == [4.0]
    with pytest.raises(ValueError, match="must not decrease"):
        DfSchedule([(1, 1.0), (0, 1.0)])
    with pytest.raises(ValueError, match="> 0"):
        DfSchedule([(0, 0.0)])
    with pytest.raises(ValueError, match="K_f"):
        MillingProcess(stiffness_n_per_mm=0.0)
