"""The robot feed axis: the chosen G_v, exact ZOH integration, the compliance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from devices.plants.robot_feed_axis import DEFAULT_FEED_AXIS, RobotCompliance, RobotFeedAxis


def test_chosen_coefficients_give_an_industrial_robots_bandwidth():
    num, den = DEFAULT_FEED_AXIS.transfer()
    assert num[-1] == pytest.approx(den[-1])  # unit static gain
    w = np.logspace(0, 3, 20000)
    _, h = scipy.signal.freqs(num, den, w)
    bandwidth_hz = w[np.argmax(np.abs(h) < 1 / math.sqrt(2))] / (2 * math.pi)
    assert 5.0 <= bandwidth_hz <= 15.0
    assert bandwidth_hz == pytest.approx(8.0, abs=0.1)


def test_zoh_integration_is_exact_and_the_position_is_the_integral():
    axis = RobotFeedAxis(step_s=0.004)
    num, den = DEFAULT_FEED_AXIS.transfer()
    t = np.arange(0, 251) * 0.004
    _, ref = scipy.signal.step((num, den), T=t)
    got = [axis.velocity_mm_s]
    means = []
    for _ in range(250):
        means.append(axis.step(1.0))
        got.append(axis.velocity_mm_s)
    assert np.max(np.abs(np.array(got) - ref)) < 1e-6
    assert axis.position_mm == pytest.approx(sum(means) * 0.004, rel=1e-12)
    fine = RobotFeedAxis(step_s=0.0005)
    for _ in range(2000):
        fine.step(1.0)
    assert fine.velocity_mm_s == pytest.approx(axis.velocity_mm_s, abs=1e-9)


def test_steps_are_bit_identical():
    a, b = RobotFeedAxis(), RobotFeedAxis()
    for k in range(500):
        a.step(math.sin(k * 0.01) * 10)
        b.step(math.sin(k * 0.01) * 10)
    assert a.state == b.state


def test_compliance_deflects_with_the_force_and_oscillates_under_load():
    robot = RobotCompliance()
    static = robot.field.compliance_mm_per_n(300.0) * 100.0
    samples = [robot.deflection_mm(100.0, 300.0, t) for t in np.arange(0, 1, 0.001)]
    assert np.mean(samples) == pytest.approx(static, abs=1e-3)
    assert (max(samples) - min(samples)) / 2 == pytest.approx(0.012, rel=0.01)
    assert robot.deflection_mm(0.0, 300.0, 0.3) == 0.0
    assert robot.field.stiffness_n_per_mm(600.0) < robot.field.stiffness_n_per_mm(0.0)
    with pytest.raises(ValueError):
        RobotFeedAxis(step_s=0.0)
