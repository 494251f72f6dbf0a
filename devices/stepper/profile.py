"""Motion profile generator of the virtual stepper motion controller card.

One `AxisProfile` per axis turns CiA 402 commands into the commanded pulse
position, evaluated once per communication cycle by `advance(dt)`:

  * profile position (`move_to`) with a linear ramp (T-curve, motion profile
    type 0) or a jerk-limited ramp (S-curve, type 3), separate acceleration
    (bound while |v| increases) and deceleration (bound while |v| decreases);
  * profile velocity (`run_at`), halt / quick stop (`stop`), immediate stop
    (`hold`) and homing (`set_position`).

Method.  Every command plans the whole remaining motion analytically from the
current state (position, velocity, acceleration) as a list of polynomial
segments (duration, acceleration at start, jerk); `advance` then only
evaluates the segment containing the new time with Horner's rule, so a call
costs well under a microsecond and any dt (also one spanning several
segments) lands exactly on the planned curve.  The plan is the double-S trajectory of
Biagiotti & Melchiorri, "Trajectory Planning for Automatic Machines and
Robots" (Springer 2008), ch. 3.4, generalised to a non-zero initial velocity
and acceleration and to different acceleration and deceleration limits (the
T-curve is its infinite-jerk limit, ch. 3.2):

  1. a velocity phase from the current (v, a) to the peak velocity v_p with
     a = 0 at its end (a ramps at the jerk limit to a peak, may hold it, and
     ramps back; for the T-curve one constant-acceleration segment);
  2. a cruise at v_p;
  3. a velocity phase from v_p down to standstill.

v_p = v_max when the move is long enough; otherwise the largest v_p that
fits the distance (closed form for the T-curve; for the S-curve a bracketed
root search, Illinois regula falsi, on the distance-versus-v_p function), so
short moves get a reduced peak velocity and, for the S-curve, a reduced peak
acceleration.  The end of a position move is snapped to the target, and on
the final approach the position is clamped to it, so the axis ends exactly
at (target, 0, 0) and never passes the target through float round-off.

On-the-fly changes (a new `move_to`, `run_at` or `stop` while moving):

  * The new plan starts from the current state.  An S-curve's first phase
    starts at the current acceleration and changes it at the jerk limit, so
    acceleration is continuous and |jerk| <= jerk at every junction; a raised
    v_max while accelerating therefore accelerates on without a dip.
  * A target behind the axis, or closer than the stopping distance: the axis
    brakes to standstill (passing a target inside the stopping distance by
    stopping distance - remaining distance, the unavoidable minimum), then
    makes a rest-to-rest move back to it (so an S-curve dwells at a = 0 for
    an instant at the turning point instead of reversing with a != 0).
  * Limits lowered below the current state: a T-curve obeys them at once.
    An S-curve cannot cut the acceleration instantly: an acceleration above
    the new bound is ramped down at the jerk limit, and a velocity still
    rising when v_max is lowered overshoots the new v_max by at most
    a^2 / (2 jerk) before it is brought down.
  * A target beyond the stopping distance but too close to first let the
    acceleration die out (or to first brake to a lowered v_max) and cruise:
    an S-curve brakes in two phases, to some v_p, then to standstill, so
    that it still stops on the target without passing it.

Units: steps (position, float), steps/s, steps/s^2, steps/s^3, seconds.
Plain floats only, no I/O.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = ["AxisProfile", "RampLimits", "RampShape"]

# A segment before integration: (duration, acceleration at its start, jerk).
_Segment = tuple[float, float, float]

#: Distances below this (steps) are float round-off: a move that far off is snapped.
SNAP_DISTANCE = 1e-9


class RampShape(enum.IntEnum):
    """Motion profile type, CiA 402 object 0x6086."""

    TRAPEZOID = 0
    S_CURVE = 3


def _require_positive(name: str, value: float) -> None:
    if not value > 0.0:
        raise ValueError(f"{name} must be positive, got {value!r}")


@dataclass(frozen=True)
class RampLimits:
    """Bounds of a move: profile velocity, acceleration, deceleration, jerk (S-curve only)."""

    v_max: float
    accel: float
    decel: float
    jerk: float | None = None
    shape: RampShape = RampShape.TRAPEZOID

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", RampShape(self.shape))
        _require_positive("v_max", self.v_max)
        _require_positive("accel", self.accel)
        _require_positive("decel", self.decel)
        if self.shape is RampShape.S_CURVE and self.jerk is None:
            raise ValueError("an S-curve needs a jerk limit")
        if self.jerk is not None:
            _require_positive("jerk", self.jerk)


class _Ramp:
    """Minimum-time velocity phases under acceleration, deceleration and jerk bounds."""

    __slots__ = ("accel", "decel", "jerk")

    def __init__(self, accel: float, decel: float, jerk: float | None) -> None:
        self.accel, self.decel, self.jerk = accel, decel, jerk

    @classmethod
    def of(cls, limits: RampLimits) -> _Ramp:
        jerk = limits.jerk if limits.shape is RampShape.S_CURVE else None
        return cls(limits.accel, limits.decel, jerk)

    def heading(self, v: float, a: float) -> float:
        """Velocity reached by bringing the acceleration to zero as fast as allowed."""
        return v if self.jerk is None else v + a * abs(a) / (2.0 * self.jerk)

    def phase(self, v: float, a: float, v_end: float) -> list[_Segment]:
        """Fastest segments from (v, a) to (v_end, 0); v and v_end must not differ in sign."""
        jerk = self.jerk
        if jerk is None:
            dv = v_end - v
            a_max = self.accel if abs(v_end) > abs(v) else self.decel
            return [(abs(dv) / a_max, math.copysign(a_max, dv), 0.0)]
        # sigma: sign of the peak acceleration (down if a reaching zero alone overshoots v_end)
        sigma = 1.0 if v_end - v >= a * abs(a) / (2.0 * jerk) else -1.0
        dv, a0 = sigma * (v_end - v), sigma * a
        a_max = self.accel if sigma * (v + v_end) > 0.0 else self.decel
        a_peak = math.sqrt(max(jerk * dv + 0.5 * a0 * a0, 0.0))
        hold = 0.0
        if a_peak > a_max:
            a_peak = a_max
            dv_ramps = (0.5 * (a0 + a_peak) * abs(a_peak - a0) + 0.5 * a_peak * a_peak) / jerk
            hold = max(dv - dv_ramps, 0.0) / a_peak
        rise = a_peak - a0
        return [
            (abs(rise) / jerk, sigma * a0, sigma * math.copysign(jerk, rise)),
            (hold, sigma * a_peak, 0.0),
            (a_peak / jerk, sigma * a_peak, -sigma * jerk),
        ]


def _travel(segments: list[_Segment], v: float) -> float:
    """Displacement over the segments, starting at velocity v."""
    p = 0.0
    for duration, a, jerk in segments:
        p += duration * (v + duration * (0.5 * a + duration * jerk / 6.0))
        v += duration * (a + 0.5 * duration * jerk)
    return p


def _solve(f, lo: float, hi: float, goal: float) -> float:
    """The largest x found with f(x) <= goal, given f(lo) <= goal < f(hi) (Illinois method)."""
    f_lo, f_hi = f(lo) - goal, f(hi) - goal
    side = 0
    for _ in range(100):
        x = lo - f_lo * (hi - lo) / (f_hi - f_lo)
        if not lo < x < hi:
            x = 0.5 * (lo + hi)
            if not lo < x < hi:
                break
        f_x = f(x) - goal
        if f_x <= 0.0:
            lo, f_lo = x, f_x
            if side < 0:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, f_x
            if side > 0:
                f_lo *= 0.5
            side = 1
        if hi - lo <= 1e-12 * hi:
            break
    return lo


def _peak_velocity(ramp: _Ramp, v: float, a: float, distance: float, v_max: float) -> float:
    """Highest cruise velocity <= v_max that still stops within distance from (v, a)."""

    def reach(v_peak: float) -> float:
        return _travel(ramp.phase(v, a, v_peak) + ramp.phase(v_peak, 0.0, 0.0), v)

    if reach(v_max) <= distance:
        return v_max
    if ramp.jerk is None:  # (v_p^2 - v^2) / 2A + v_p^2 / 2D = distance
        accel, decel = ramp.accel, ramp.decel
        v_peak = math.sqrt((2.0 * accel * decel * distance + decel * v * v) / (accel + decel))
        return min(max(v_peak, v), v_max)
    heading = ramp.heading(v, a)
    if heading < v_max and reach(heading) <= distance:
        return _solve(reach, heading, v_max, distance)
    # short of braking to v_max and cruising: brake to some v_p, then to standstill
    return _solve(reach, 0.0, min(heading, v_max), distance)


def _signed(segments: list[_Segment], sign: float) -> list[_Segment]:
    return [(duration, sign * a, sign * jerk) for duration, a, jerk in segments]


def _plan_move(
    position: float, velocity: float, acceleration: float, target: float, limits: RampLimits
) -> tuple[list[_Segment], int]:
    """Segments from the given state to rest at target, and the index of the final leg."""
    ramp = _Ramp.of(limits)
    sign = 1.0 if target >= position else -1.0
    v, distance = sign * velocity, sign * (target - position)
    a = sign * acceleration if ramp.jerk is not None else 0.0
    stop = ramp.phase(v, a, 0.0)
    stop_distance = _travel(stop, v)
    if v < 0.0 or ramp.heading(v, a) < 0.0 or stop_distance > distance + SNAP_DISTANCE:
        # moving away or cannot stop in time: brake to standstill, then go from rest
        braking = _signed(stop, sign)
        rest, _ = _plan_move(position + sign * stop_distance, 0.0, 0.0, target, limits)
        return braking + rest, len(braking)
    if stop_distance >= distance:
        return _signed(stop, sign), 0
    v_peak = _peak_velocity(ramp, v, a, distance, limits.v_max)
    up, down = ramp.phase(v, a, v_peak), ramp.phase(v_peak, 0.0, 0.0)
    rest = distance - _travel(up + down, v)
    cruise = rest / v_peak if rest > SNAP_DISTANCE else 0.0
    return _signed(up + [(cruise, 0.0, 0.0)] + down, sign), 0


class AxisProfile:
    """Online profile generator for one axis (see the module docstring)."""

    __slots__ = (
        "position",
        "velocity",
        "acceleration",
        "_plan",
        "_index",
        "_segment",
        "_segment_end",
        "_time",
        "_target",
        "_idle",
    )

    def __init__(self, position: float = 0.0) -> None:
        self.position = float(position)
        self.velocity = 0.0
        self.acceleration = 0.0
        self._start([])

    # -- commands ---------------------------------------------------------

    def move_to(self, target: float, limits: RampLimits) -> None:
        """Profile position: plan from the current state to standstill exactly at target."""
        target = float(target)
        segments, final_leg = _plan_move(
            self.position, self.velocity, self.acceleration, target, limits
        )
        self._start(segments, target=target, final_leg=final_leg)

    def run_at(self, velocity: float, limits: RampLimits) -> None:
        """Profile velocity: ramp to the signed velocity (clamped to +-v_max) and hold it."""
        ramp = _Ramp.of(limits)
        v_end = max(-limits.v_max, min(float(velocity), limits.v_max))
        v = self.velocity
        a = self.acceleration if ramp.jerk is not None else 0.0
        if v * v_end < 0.0 or ramp.heading(v, a) * v_end < 0.0:  # reverse through standstill
            segments = ramp.phase(v, a, 0.0) + ramp.phase(0.0, 0.0, v_end)
        else:
            segments = ramp.phase(v, a, v_end)
        self._start(segments, end_velocity=v_end)

    def stop(self, decel: float, jerk: float | None = None) -> None:
        """Halt / quick stop: brake to standstill with decel (and jerk, if given), then hold."""
        self._start(self._braking(decel, jerk))

    def hold(self) -> None:
        """Immediate stop without a ramp (disable voltage, emergency)."""
        self._start([])  # a plan of only the final hold: v = a = 0 from now on

    def set_position(self, position: float) -> None:
        """Homing: redefine the current position; any motion is dropped (use it at standstill)."""
        self.position = float(position)
        self.hold()

    # -- evaluation -------------------------------------------------------

    def advance(self, dt: float) -> float:
        """Advance time by dt seconds and return the new position."""
        if dt < 0.0:
            raise ValueError(f"dt must not be negative, got {dt!r}")
        if self._idle:
            return self.position
        t = self._time + dt
        self._time = t
        if t >= self._segment_end:
            self._enter(t)
        t0, p0, v0, a0, jerk, clamp = self._segment
        tau = t - t0
        self.acceleration = a0 + tau * jerk
        self.velocity = v0 + tau * (a0 + tau * 0.5 * jerk)
        p = p0 + tau * (v0 + tau * (0.5 * a0 + tau * jerk / 6.0))
        if clamp and (p - self._target) * clamp > 0.0:
            p = self._target
        self.position = p
        return p

    @property
    def at_rest(self) -> bool:
        """Standstill with no motion planned."""
        return self._idle

    @property
    def target_reached(self) -> bool:
        """Statusword bit 10: at the target (move_to), stopped (stop/hold), at speed (run_at)."""
        return self._segment_end == math.inf

    @property
    def remaining_time(self) -> float:
        """Seconds until the planned motion ends (0 when it has)."""
        return max(self._plan[-1][0] - self._time, 0.0)

    def stopping_distance(self, decel: float, jerk: float | None = None) -> float:
        """Signed displacement that `stop(decel, jerk)` issued now would travel."""
        return _travel(self._braking(decel, jerk), self.velocity)

    # -- internals --------------------------------------------------------

    def _braking(self, decel: float, jerk: float | None) -> list[_Segment]:
        _require_positive("decel", decel)
        if jerk is not None:
            _require_positive("jerk", jerk)
        a = self.acceleration if jerk is not None else 0.0
        return _Ramp(decel, decel, jerk).phase(self.velocity, a, 0.0)

    def _start(
        self,
        segments: list[_Segment],
        end_velocity: float = 0.0,
        target: float | None = None,
        final_leg: int = 0,
    ) -> None:
        """Integrate segments from the current state into the plan, then hold end_velocity.

        A position move (target given) ends snapped to target; from segment
        final_leg on, the position is clamped so that it cannot pass target.
        """
        plan = []
        t, p, v, clamp = 0.0, self.position, self.velocity, 0.0
        for index, (duration, a, jerk) in enumerate(segments):
            if target is not None and index == final_leg:
                clamp = 1.0 if target >= p else -1.0
            if duration > 0.0:
                plan.append((t, t + duration, p, v, a, jerk, clamp))
                p += duration * (v + duration * (0.5 * a + duration * jerk / 6.0))
                v += duration * (a + 0.5 * duration * jerk)
                t += duration
        plan.append((t, math.inf, p if target is None else target, end_velocity, 0.0, 0.0, 0.0))
        self._plan = plan
        self._target = target
        self._time = 0.0
        self._index = 0
        self._load(plan[0])

    def _enter(self, t: float) -> None:
        """Switch to the plan segment containing time t."""
        plan = self._plan
        index = self._index + 1
        while t >= plan[index][1]:
            index += 1
        self._index = index
        self._load(plan[index])

    def _load(self, segment: tuple) -> None:
        t0, t1, p0, v0, a0, jerk, clamp = segment
        self._segment = (t0, p0, v0, a0, jerk, clamp)
        self._segment_end = t1
        self._idle = t1 == math.inf and v0 == 0.0
        if self._idle:
            self.position, self.velocity, self.acceleration = p0, 0.0, 0.0
