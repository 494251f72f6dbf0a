"""Human-robot interaction levels L1..L4 by human distance, fuzzy borders with hysteresis.

Source: the safety monitoring system for human-robot cells.  Levels:

- L1 inside the restricted (operating) space D1: collaboration, teaching;
- L2 outside the operating space but within the restricted zone: operation,
  programming;
- L3 in the safeguarded space within maximal reach D2: verification, monitoring;
- L4 outside maximal reach: observing.

Minimal safe distance (``min_safe_distance_m``):

    L_s = v_i (T_i + T_c + T_s) + v_h T_r

with v_i the robot speed, T_i / T_c / T_s the robot stopping, control and sensor
response times (T_st = T_i + T_c + T_s), v_h the human approach speed and T_r
the time the human keeps approaching (reaction time).

Border reading (the source's formulas are ambiguous as written; this is ours).
Each border L_k | L_k+1 is a ramp [lo_k, hi_k]: below lo_k the membership of
L_k is 1, above hi_k that of L_k+1 is 1, linear in between (trapezoidal
membership).  The source's "L_k+1 from x" is read as hi_k, the distance from
which the upper level holds fully:

    hi_1 = D1 + max(v_2max T_st, 0.3 m)                       lo_1 = D1
    hi_2 = max(D1 + v_3max T_st, hi_1 + ramp)                 lo_2 = hi_2 - ramp
    hi_3 = max(D2 + H, D1 + 1.2 m, hi_2 + ramp)               lo_3 = hi_3 - ramp

i.e. the v_3max T_st stopping allowance is measured from D1 like v_2max T_st,
the "at least D2 + H" clause belongs to L4 (outside maximal reach plus the
human's reach H), and the max() terms make the borders monotone by
construction (lo_1 <= hi_1 <= lo_2 <= hi_2 <= lo_3 <= hi_3).

Hysteresis: switching up (L_k -> L_k+1, human leaving) needs d >= hi_k (the lower
level's maximum, where its membership reaches 0); switching down
(L_k+1 -> L_k) needs d <= lo_k (the upper level's minimum, where its membership
starts).  A distance dithering inside a ramp therefore never changes the level.

Units: metres, seconds, m/s.  Pure Python.
"""

from __future__ import annotations

from dataclasses import dataclass


def min_safe_distance_m(
    robot_speed_m_s: float,
    robot_stop_s: float,
    control_s: float,
    sensor_s: float,
    human_speed_m_s: float = 1.6,
    human_reaction_s: float = 0.0,
) -> float:
    """L_s = v_i (T_i + T_c + T_s) + v_h T_r (1.6 m/s: the ISO 13855 walking speed)."""
    return (
        robot_speed_m_s * (robot_stop_s + control_s + sensor_s) + human_speed_m_s * human_reaction_s
    )


@dataclass(frozen=True)
class LevelGeometry:
    """Cell geometry and timing; defaults = the source's KUKA KR6 case study.

    D1 = 0.9 m operating space and D2 = 1.5 m maximal reach are the source's; the
    times, H and the ramp width are ours (documented guesses for a KR6 cell).
    """

    d1_m: float = 0.9
    d2_m: float = 1.5
    human_reach_m: float = 0.6  # H, arm reach added beyond D2
    v2max_m_s: float = 0.25  # M2 speed limit
    v3max_m_s: float = 0.65  # M3 speed limit
    robot_stop_s: float = 0.3  # T_i
    control_s: float = 0.05  # T_c
    sensor_s: float = 0.05  # T_s
    ramp_m: float = 0.1  # width of the L2|L3 and L3|L4 ramps

    @property
    def stop_time_s(self) -> float:
        """T_st = T_i + T_c + T_s."""
        return self.robot_stop_s + self.control_s + self.sensor_s

    def borders_m(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """(lo_k, hi_k) of the three borders, monotone by construction."""
        t = self.stop_time_s
        hi1 = self.d1_m + max(self.v2max_m_s * t, 0.3)
        hi2 = max(self.d1_m + self.v3max_m_s * t, hi1 + self.ramp_m)
        hi3 = max(self.d2_m + self.human_reach_m, self.d1_m + 1.2, hi2 + self.ramp_m)
        return (self.d1_m, hi1), (hi2 - self.ramp_m, hi2), (hi3 - self.ramp_m, hi3)


def memberships(distance_m: float, geometry: LevelGeometry = LevelGeometry()) -> tuple[float, ...]:
    """Trapezoidal membership of L1..L4 at a distance (adjacent ones sum to 1 on a ramp)."""

    def up(x: float, lo: float, hi: float) -> float:
        if x <= lo:
            return 0.0
        if x >= hi or hi <= lo:
            return 1.0
        return (x - lo) / (hi - lo)

    rises = [up(distance_m, lo, hi) for lo, hi in geometry.borders_m()]
    edges = [1.0] + rises + [0.0]
    return tuple(edges[k] - edges[k + 1] for k in range(4))


def crisp_level(distance_m: float, geometry: LevelGeometry = LevelGeometry()) -> int:
    """Level 1..4 of largest membership; a tie goes to the lower (more protective) level."""
    mu = memberships(distance_m, geometry)
    return 1 + max(range(4), key=lambda k: (mu[k], -k))


class LevelClassifier:
    """Interaction level with hysteresis: state = the current level."""

    def __init__(self, geometry: LevelGeometry = LevelGeometry(), level: int | None = None):
        self.geometry = geometry
        self._borders = geometry.borders_m()
        self.level = level

    def update(self, distance_m: float) -> int:
        """Level after seeing a distance; several borders may be crossed at once."""
        if self.level is None:
            self.level = crisp_level(distance_m, self.geometry)
            return self.level
        while self.level < 4 and distance_m >= self._borders[self.level - 1][1]:
            self.level += 1
        while self.level > 1 and distance_m <= self._borders[self.level - 2][0]:
            self.level -= 1
        return self.level
