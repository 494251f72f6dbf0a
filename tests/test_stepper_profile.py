"""Tests of the stepper card's motion profile generator (devices.stepper.profile).

Every motion is sampled at a fine dt by `Watch`, which asserts the profile
invariants at each sample: finite state, |v| <= v_max, |a| <= accel while |v|
rises and <= decel while it falls (reported and by finite differences),
|jerk| <= jerk for S-curves, reported velocity/acceleration consistent with
the position, no overshoot of a position target beyond the stopping distance,
and an exact end (position == target, v == a == 0) once the target is reached.
"""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.stepper.profile import AxisProfile, RampLimits, RampShape

REL = 1e-9  # relative float tolerance
FINE_DT = 1e-4


def trapezoid(v_max=10_000.0, accel=1_000.0, decel=4_000.0):
    return RampLimits(v_max=v_max, accel=accel, decel=decel)


def s_curve(v_max=10_000.0, accel=1_000.0, decel=4_000.0, jerk=20_000.0):
    return RampLimits(v_max=v_max, accel=accel, decel=decel, jerk=jerk, shape=RampShape.S_CURVE)


def heading(velocity, acceleration, jerk):
    """Velocity reached when the acceleration is ramped to zero at the jerk limit."""
    if jerk is None:
        return velocity
    return velocity + acceleration * abs(acceleration) / (2.0 * jerk)


class Watch:
    """Drives an AxisProfile at a fixed dt, records samples and asserts the invariants."""

    def __init__(self, axis=None, dt=FINE_DT):
        self.axis = axis or AxisProfile()
        self.dt = dt
        self.time = 0.0
        self.p, self.v, self.a = [self.axis.position], [0.0], [0.0]
        self._bounds(accel=1.0, decel=1.0, jerk=None, v_max=None)
        self.target = None

    # -- commands, recording the bounds they imply --------------------------

    def _bounds(self, accel, decel, jerk, v_max):
        ax = self.axis
        self.jerk = jerk
        # an S-curve cannot drop an acceleration above new bounds at once
        transient = abs(ax.acceleration) if jerk is not None else 0.0
        self.up, self.down = max(accel, transient), max(decel, transient)
        self.v_max = v_max
        reach = abs(heading(ax.velocity, ax.acceleration, jerk))
        self.v_cap = max(v_max or 0.0, abs(ax.velocity), reach)
        self.below_v_max = False

    def move_to(self, target, limits):
        ax = self.axis
        jerk = limits.jerk if limits.shape is RampShape.S_CURVE else None
        self._bounds(limits.accel, limits.decel, jerk, limits.v_max)
        sign = 1.0 if target >= ax.position else -1.0
        braking = sign * ax.stopping_distance(limits.decel, jerk)
        distance = sign * (target - ax.position)
        self.target, self.sign, self.start = float(target), sign, ax.position
        self.overshoot = max(braking - distance, 0.0)  # allowed beyond the target
        self.backoff = max(-braking, 0.0)  # allowed behind the start
        ax.move_to(target, limits)

    def run_at(self, velocity, limits):
        jerk = limits.jerk if limits.shape is RampShape.S_CURVE else None
        self._bounds(limits.accel, limits.decel, jerk, limits.v_max)
        self.target = None
        self.axis.run_at(velocity, limits)

    def stop(self, decel, jerk=None):
        self._bounds(decel, decel, jerk, None)
        self.target = None
        self.axis.stop(decel, jerk)

    # -- sampling -------------------------------------------------------------

    def run(self, duration):
        for _ in range(round(duration / self.dt)):
            self.step(self.dt)

    def run_until_reached(self, timeout=60.0):
        """Step until target_reached; return the number of steps taken."""
        steps = 0
        while not self.axis.target_reached:
            assert steps * self.dt < timeout, "motion did not finish"
            self.step(self.dt)
            steps += 1
        return steps

    def step(self, dt):
        ax = self.axis
        p0, v0, a0 = ax.position, ax.velocity, ax.acceleration
        p1 = ax.advance(dt)
        v1, a1 = ax.velocity, ax.acceleration
        self.time += dt
        for series, value in zip((self.p, self.v, self.a), (p1, v1, a1)):
            series.append(value)
        assert p1 == ax.position
        assert all(math.isfinite(x) for x in (p1, v1, a1))
        self._check_bounds(dt, v0, a0, v1, a1)
        self._check_consistency(dt, p0, v0, a0, p1, v1, a1)
        self._check_target(p1, v1, a1)

    def _check_bounds(self, dt, v0, a0, v1, a1):
        up, down, jerk = self.up, self.down, self.jerk
        assert abs(v1) <= self.v_cap * (1 + REL) + REL
        if self.v_max is not None:
            if self.below_v_max:
                assert abs(v1) <= self.v_max * (1 + REL) + REL
            elif max(abs(v1), abs(heading(v1, a1, jerk))) <= self.v_max:
                self.below_v_max = True
        if abs(v1) > 1e-6:
            bound = up if v1 * a1 > 0.0 else down
            assert abs(a1) <= bound * (1 + REL), (v1, a1, bound)
        rise = abs(v1) - abs(v0)
        assert rise <= up * dt * (1 + REL) + REL
        assert -rise <= down * dt * (1 + REL) + REL
        if jerk is not None:
            assert abs(a1 - a0) <= jerk * dt * (1 + REL) + REL * max(up, down)

    def _check_consistency(self, dt, p0, v0, a0, p1, v1, a1):
        """Reported velocity and acceleration are the derivatives of the position."""
        jerk_term = 0.0 if self.jerk is None else self.jerk * dt**3 / 12
        trapezoid_error = abs(p1 - p0 - 0.5 * (v0 + v1) * dt)
        scale = REL * (1.0 + abs(p1) + abs(v1) * dt)
        assert trapezoid_error <= (self.up + self.down) * dt * dt / 8 + jerk_term + scale
        if self.jerk is not None:
            slope_error = abs(v1 - v0 - 0.5 * (a0 + a1) * dt)
            assert slope_error <= self.jerk * dt * dt / 4 + REL * (1 + abs(v1))

    def _check_target(self, p1, v1, a1):
        if self.target is None:
            return
        scale = REL * (1.0 + abs(self.target))
        assert self.sign * (p1 - self.target) <= self.overshoot + scale
        assert self.sign * (p1 - self.start) >= -self.backoff - scale
        if self.axis.target_reached:
            assert (p1, v1, a1) == (self.target, 0.0, 0.0)
            assert self.axis.at_rest


def ramp_durations(watch):
    """Total time spent with positive and with negative acceleration."""
    up = sum(watch.dt for a in watch.a if a > 0.0)
    down = sum(watch.dt for a in watch.a if a < 0.0)
    return up, down


# --- trapezoid (T-curve) ---------------------------------------------------------------


def test_trapezoid_long_move_bounds_exact_end_and_analytic_time():
    limits = trapezoid()
    watch = Watch()
    watch.move_to(100_000, limits)
    optimal = 100_000 / 10_000 + 10_000 / (2 * 1_000) + 10_000 / (2 * 4_000)
    assert watch.axis.remaining_time == pytest.approx(optimal, rel=1e-12)
    steps = watch.run_until_reached()
    assert optimal - 1e-9 <= steps * watch.dt < optimal + watch.dt + 1e-9  # within one call
    assert max(watch.v) == pytest.approx(10_000.0, rel=REL)
    assert max(watch.a) == 1_000.0 and min(watch.a) == -4_000.0
    assert watch.p == sorted(watch.p)  # monotone, never past the target


@pytest.mark.parametrize("dt", [50e-6, 1e-3, 10e-3])
def test_trapezoid_arrival_within_one_call_at_any_dt(dt):
    axis = AxisProfile(position=-7.0)
    axis.move_to(993, trapezoid(v_max=500, accel=2_000, decel=3_000))
    planned = axis.remaining_time
    calls = 0
    while not axis.target_reached:
        axis.advance(dt)
        calls += 1
    assert (calls - 1) * dt < planned <= calls * dt * (1 + REL)
    assert (axis.position, axis.velocity, axis.acceleration) == (993.0, 0.0, 0.0)


def test_asymmetric_ramps_decel_four_times_accel_gives_quarter_ramp_down():
    watch = Watch()
    watch.move_to(50_000, trapezoid(v_max=8_000, accel=1_000, decel=4_000))
    watch.run_until_reached()
    up, down = ramp_durations(watch)
    assert up == pytest.approx(8.0, abs=2 * watch.dt)
    assert down == pytest.approx(up / 4, abs=2 * watch.dt)


@pytest.mark.parametrize("distance", [1.0, -3.0, 0.25, 1e-6])
def test_trapezoid_short_move_reduces_peak_velocity(distance):
    # triangle: v_p^2 (1/2A + 1/2D) = |d|
    v_peak = math.sqrt(abs(distance) / (1 / 2_000 + 1 / 8_000))
    duration = v_peak / 1_000 + v_peak / 4_000
    watch = Watch(AxisProfile(position=10.0), dt=duration / 500)
    watch.move_to(10.0 + distance, trapezoid(v_max=10_000, accel=1_000, decel=4_000))
    assert watch.axis.remaining_time == pytest.approx(duration, rel=1e-12)
    watch.run_until_reached()
    assert max(abs(v) for v in watch.v) == pytest.approx(v_peak, rel=1e-2)


# --- S-curve -----------------------------------------------------------------


def test_s_curve_long_move_bounds_exact_end_and_analytic_time():
    limits = s_curve(v_max=10_000, accel=1_000, decel=4_000, jerk=20_000)
    watch = Watch()
    watch.move_to(100_000, limits)
    watch.run_until_reached()
    # double-S, both phases reach their acceleration limit: T = d/v + (Ta + Td)/2
    t_accel = 1_000 / 20_000 + 10_000 / 1_000
    t_decel = 4_000 / 20_000 + 10_000 / 4_000
    optimal = 100_000 / 10_000 + (t_accel + t_decel) / 2
    assert watch.time == pytest.approx(optimal, abs=watch.dt)
    assert max(watch.a) == pytest.approx(1_000.0) and min(watch.a) == pytest.approx(-4_000.0)
    jerks = [(a1 - a0) / watch.dt for a0, a1 in zip(watch.a, watch.a[1:])]
    assert max(jerks) == pytest.approx(20_000, rel=1e-6)
    assert min(jerks) == pytest.approx(-20_000, rel=1e-6)
    assert watch.p == sorted(watch.p)


@pytest.mark.parametrize("distance", [1.0, -3.0, 0.5, 1e-6])
def test_s_curve_tiny_move_reduces_peak_velocity_and_acceleration(distance):
    jerk = 10_000.0
    watch = Watch(AxisProfile(position=-2.0), dt=1e-5)
    watch.move_to(-2.0 + distance, s_curve(v_max=10_000, accel=1_000, decel=1_000, jerk=jerk))
    watch.run_until_reached()
    # symmetric rest-to-rest move with triangular acceleration: T = 4 (|d| / 2J)^(1/3)
    t_jerk = (abs(distance) / (2 * jerk)) ** (1 / 3)
    assert watch.time == pytest.approx(4 * t_jerk, abs=2 * watch.dt)
    assert max(abs(a) for a in watch.a) == pytest.approx(jerk * t_jerk, rel=1e-2)
    assert max(abs(a) for a in watch.a) < 1_000.0


def test_s_curve_asymmetric_ramps():
    watch = Watch()
    watch.move_to(50_000, s_curve(v_max=8_000, accel=1_000, decel=4_000, jerk=1e6))
    watch.run_until_reached()
    up, down = ramp_durations(watch)
    assert up == pytest.approx(1_000 / 1e6 + 8.0, abs=2 * watch.dt)
    assert down == pytest.approx(4_000 / 1e6 + 2.0, abs=2 * watch.dt)


# --- on-the-fly changes ------------------------------------------------------------


@pytest.mark.parametrize("limits", [trapezoid(v_max=2_000), s_curve(v_max=2_000)])
def test_raising_v_max_mid_move_cruises_faster_and_arrives_earlier(limits):
    baseline = Watch()
    baseline.move_to(20_000, limits)
    baseline.run_until_reached()

    watch = Watch()
    watch.move_to(20_000, limits)
    watch.run(1.0)  # still accelerating (S-curve: with a > 0)
    faster = RampLimits(
        v_max=5_000, accel=limits.accel, decel=limits.decel, jerk=limits.jerk, shape=limits.shape
    )
    watch.move_to(20_000, faster)
    watch.run_until_reached()
    assert max(baseline.v) == pytest.approx(2_000, rel=REL)
    assert max(watch.v) == pytest.approx(5_000, rel=REL)
    assert watch.time < baseline.time - 1.0


@pytest.mark.parametrize("limits", [trapezoid(), s_curve()])
def test_new_target_behind_decelerates_reverses_and_ends_there(limits):
    watch = Watch()
    watch.move_to(100_000, limits)
    watch.run(13.0)  # cruising at v_max
    assert watch.axis.velocity == pytest.approx(10_000)
    reversal_from = len(watch.v)
    stop_at = watch.axis.position + watch.axis.stopping_distance(limits.decel, limits.jerk)
    watch.move_to(0, limits)
    watch.run_until_reached()
    after = watch.v[reversal_from:]
    assert min(watch.a[reversal_from:]) == pytest.approx(-4_000)  # braking with decel
    assert min(after) == pytest.approx(-10_000, rel=REL)  # back at full speed
    assert max(watch.p) == pytest.approx(stop_at, rel=1e-9)  # turned at the braking point
    assert watch.axis.position == 0.0


@pytest.mark.parametrize("limits", [trapezoid(), s_curve()])
def test_new_target_inside_braking_distance_overshoots_at_most_braking_distance(limits):
    watch = Watch()
    watch.move_to(100_000, limits)
    watch.run(13.0)
    here = watch.axis.position
    braking = watch.axis.stopping_distance(limits.decel, limits.jerk)
    target = here + braking / 2
    watch.move_to(target, limits)  # Watch asserts overshoot <= braking - distance
    watch.run_until_reached()
    assert max(watch.p) == pytest.approx(here + braking, rel=1e-12)
    assert watch.axis.position == target


def test_s_curve_target_change_during_acceleration_keeps_jerk_bound():
    limits = s_curve(v_max=10_000, accel=2_000, decel=2_000, jerk=5_000)
    watch = Watch()
    watch.move_to(50_000, limits)
    watch.run(0.2)  # acceleration still ramping up
    assert 0 < watch.axis.acceleration < 2_000
    watch.move_to(-500, limits)  # Watch asserts the jerk bound across the change
    watch.run_until_reached()
    assert watch.axis.position == -500.0


def test_lowering_v_max_mid_cruise_brakes_with_decel_to_new_cruise():
    watch = Watch()
    watch.move_to(100_000, trapezoid())
    watch.run(13.0)
    watch.move_to(100_000, trapezoid(v_max=3_000))
    watch.run(0.5)
    assert watch.axis.velocity == pytest.approx(10_000 - 4_000 * 0.5)
    watch.run_until_reached()
    assert watch.axis.position == 100_000.0


def test_trapezoid_target_change_while_moving_is_time_optimal():
    axis = AxisProfile()
    axis.move_to(100_000, trapezoid())
    for _ in range(3_000):  # 3 s: v = 3000 while accelerating at 1000
        axis.advance(1e-3)
    v0, here = axis.velocity, axis.position
    axis.move_to(here + 20_000, trapezoid())
    # accelerate from v0 to v_p, brake to 0: (v_p^2 - v0^2)/2A + v_p^2/2D = d
    v_peak = math.sqrt((2 * 1_000 * 4_000 * 20_000 + 4_000 * v0**2) / (1_000 + 4_000))
    assert v_peak < 10_000
    optimal = (v_peak - v0) / 1_000 + v_peak / 4_000
    assert axis.remaining_time == pytest.approx(optimal, rel=1e-12)


@pytest.mark.parametrize("limits", [trapezoid(v_max=3_000), s_curve(v_max=3_000, jerk=5_000)])
def test_reissuing_the_same_move_every_cycle_follows_the_single_command(limits):
    single, reissued = AxisProfile(), AxisProfile()
    single.move_to(2_000, limits)
    for _ in range(5_000):
        reissued.move_to(2_000, limits)  # re-plans from every intermediate state
        single.advance(1e-3)
        reissued.advance(1e-3)
        assert reissued.position == pytest.approx(single.position, abs=1e-6)
        if reissued.target_reached:
            break
    assert reissued.position == 2_000.0
    assert single.remaining_time < 1e-3  # both arrive within the same call, up to round-off


def test_dt_spanning_several_segments_lands_on_the_same_curve():
    limits = s_curve(v_max=3_000, accel=5_000, decel=9_000, jerk=1e6)  # 5 ms and 9 ms jerk ramps
    fine, coarse = AxisProfile(), AxisProfile()
    fine.move_to(4_321, limits)
    coarse.move_to(4_321, limits)
    for k in range(200):
        dt = 0.0137 + 0.003 * (k % 5)  # a call spans whole ramps and their junctions
        for _ in range(100):
            fine.advance(dt / 100)
        coarse.advance(dt)
        assert coarse.position == pytest.approx(fine.position, rel=1e-12, abs=1e-9)
        assert coarse.velocity == pytest.approx(fine.velocity, rel=1e-9, abs=1e-6)
        assert coarse.acceleration == pytest.approx(fine.acceleration, rel=1e-9, abs=1e-6)
    assert coarse.position == fine.position == 4_321.0


# --- stop, hold, homing --------------------------------------------------------------


@pytest.mark.parametrize("jerk", [None, 50_000.0])
def test_stop_brakes_with_given_decel_and_holds(jerk):
    limits = trapezoid(v_max=6_000)
    watch = Watch()
    watch.move_to(1e6, limits)
    watch.run(7.0)
    assert watch.axis.velocity == 6_000
    braking = watch.axis.stopping_distance(3_000, jerk)
    predicted = watch.axis.position + braking
    watch.stop(3_000, jerk)  # Watch asserts |a| <= 3000 (and the jerk bound)
    assert not watch.axis.target_reached
    watch.run_until_reached()
    assert watch.axis.at_rest and watch.axis.velocity == 0.0 and watch.axis.acceleration == 0.0
    assert watch.axis.position == pytest.approx(predicted, rel=1e-12)
    if jerk is None:
        assert braking == 6_000**2 / (2 * 3_000)
        assert watch.time - 7.0 == pytest.approx(2.0, abs=watch.dt)
    else:  # a ramps from 0 to -3000 in 0.06 s: 90 steps more than the T-curve's 6000
        assert braking == pytest.approx(6_000 + 0.5 * 6_000 * 0.06, rel=1e-12)
    resting = watch.axis.position
    watch.run(0.1)
    assert watch.axis.position == resting


def test_hold_stops_immediately_and_set_position_rehomes():
    axis = AxisProfile()
    axis.move_to(10_000, trapezoid())
    for _ in range(500):
        axis.advance(1e-3)
    axis.hold()
    frozen = axis.position
    assert (axis.velocity, axis.acceleration) == (0.0, 0.0)
    assert axis.at_rest and axis.target_reached
    assert axis.advance(1e-3) == frozen
    axis.set_position(0.0)
    assert axis.advance(1e-3) == 0.0 and axis.at_rest
    axis.move_to(5, trapezoid())
    assert not axis.at_rest and not axis.target_reached
    while not axis.target_reached:
        axis.advance(1e-3)
    assert axis.position == 5.0


# --- profile velocity ----------------------------------------------------------


@pytest.mark.parametrize("limits", [trapezoid(v_max=3_000), s_curve(v_max=3_000)])
def test_profile_velocity_reaches_holds_and_reverses(limits):
    watch = Watch(AxisProfile(position=100.0))
    watch.run_at(-2_500, limits)
    watch.run_until_reached()
    assert watch.axis.velocity == -2_500.0 and watch.axis.acceleration == 0.0
    held_from = watch.axis.position
    watch.run(1.0)
    assert watch.axis.position == pytest.approx(held_from - 2_500.0, rel=1e-12)
    reverse_from = len(watch.v)
    watch.run_at(9_999, limits)  # clamped to v_max
    watch.run_until_reached()
    assert watch.axis.velocity == 3_000.0
    accelerations = watch.a[reverse_from:]
    assert max(accelerations) == pytest.approx(4_000)  # slowing: decel
    speeding = [a for v, a in zip(watch.v[reverse_from:], accelerations) if v > 1e-6]
    assert max(speeding) == pytest.approx(1_000)  # speeding up: accel
    assert not watch.axis.at_rest
    watch.run_at(0.0, limits)
    watch.run_until_reached()
    assert watch.axis.at_rest


# --- argument validation ------------------------------------------------------------


@pytest.mark.parametrize("field", ["v_max", "accel", "decel", "jerk"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_non_positive_limits_are_rejected(field, value):
    arguments = dict(v_max=1.0, accel=1.0, decel=1.0, jerk=1.0, shape=RampShape.S_CURVE)
    arguments[field] = value
    with pytest.raises(ValueError):
        RampLimits(**arguments)


def test_invalid_commands_are_rejected():
    with pytest.raises(ValueError):
        RampLimits(v_max=1.0, accel=1.0, decel=1.0, shape=RampShape.S_CURVE)  # no jerk
    with pytest.raises(ValueError):
        RampLimits(v_max=1.0, accel=1.0, decel=1.0, shape=2)
    cia402_code = RampLimits(v_max=1.0, accel=1.0, decel=1.0, jerk=1.0, shape=3)
    assert cia402_code.shape is RampShape.S_CURVE
    axis = AxisProfile()
    with pytest.raises(ValueError):
        axis.stop(0.0)
    with pytest.raises(ValueError):
        axis.stop(1.0, jerk=-1.0)


# --- random command sequences ------------------------------------------------------

positions = st.floats(-3_000, 3_000).map(round)
delays = st.one_of(st.floats(0.0, 0.03), st.floats(0.0, 0.4))  # short ones hit the ramps


@st.composite
def ramp_limits(draw, jerk):
    return RampLimits(
        v_max=draw(st.floats(50.0, 20_000.0)),
        accel=draw(st.floats(2_000.0, 100_000.0)),
        decel=draw(st.floats(2_000.0, 100_000.0)),
        jerk=jerk,
        shape=RampShape.TRAPEZOID if jerk is None else RampShape.S_CURVE,
    )


@st.composite
def command_sequences(draw):
    jerk = draw(st.one_of(st.none(), st.floats(1e5, 1e7)))
    commands = draw(
        st.lists(
            st.tuples(
                st.sampled_from(["move_to", "run_at", "stop"]),
                positions,
                st.floats(-20_000.0, 20_000.0),
                ramp_limits(jerk),
                delays,
            ),
            min_size=1,
            max_size=6,
        )
    )
    final = (draw(positions), draw(ramp_limits(jerk)))
    return jerk, commands, final


@settings(max_examples=150, deadline=None)
@given(command_sequences())
def test_random_command_sequences_keep_invariants_and_end_exactly(scenario):
    jerk, commands, (final_target, final_limits) = scenario
    watch = Watch(dt=2e-4)
    for kind, target, velocity, limits, delay in commands:
        if kind == "move_to":
            watch.move_to(target, limits)
        elif kind == "run_at":
            watch.run_at(velocity, limits)
        else:
            watch.stop(limits.decel, jerk)
        watch.run(delay)
    watch.move_to(final_target, final_limits)
    watch.run_until_reached(timeout=watch.axis.remaining_time + 1.0)
    assert watch.axis.position == final_target


@st.composite
def single_moves(draw):
    jerk = draw(st.one_of(st.none(), st.floats(1e3, 1e9)))
    start = draw(st.floats(-1e5, 1e5))
    return (
        draw(ramp_limits(jerk)),
        start,
        round(start) + draw(positions),
        draw(st.integers(50, 3_000)),
    )


@settings(max_examples=300, deadline=None)
@given(single_moves())
def test_position_never_passes_the_target_even_by_round_off(move):
    limits, start, target, calls = move
    axis = AxisProfile(position=start)
    axis.move_to(target, limits)
    sign = 1.0 if target >= start else -1.0
    dt = axis.remaining_time / calls
    while not axis.target_reached:
        assert sign * (axis.advance(dt) - target) <= 0.0  # exactly, no tolerance
    assert axis.position == target
