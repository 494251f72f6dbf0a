"""A person walking in a robot cell, and what the cell's safety sensors see of them.

Why: the safety-PLC scenario needs a human whose motion and actions are a
schedule (so a run is reproducible from its seed) and whose presence is seen
the way real sensing devices see it -- a laser scanner measuring a distance, a
light curtain interrupted only while the body is in its plane, safety mats
occupied only over their span, buttons held for intervals, a hand pushing on
the end effector only when within reach.  The model knows nothing about modes
or limits: the PLC's logic (``safety.modes``) judges what it sees.

Geometry is one-dimensional: the person's distance from the hazard (the
robot), piecewise linear in time between ``path`` breakpoints and constant
before the first and after the last.  The body is a slab ``body_depth_m`` deep
centred on that distance.

Decisions (documented here because the sensors' datasheets would fix them):

- intervals (enabling switch, e-stop) are half-open ``[t_on, t_off)``;
- a contact's trapezoid is 0 at ``t_s``, ramps linearly to ``force_n`` over
  ``rise_s``, holds ``hold_s``, ramps to 0 over ``fall_s``; overlapping
  contacts add; a zero rise or fall is a step;
- the scanner draws one Gaussian sample per call (even with zero noise, so the
  random stream depends only on the number of calls), then clips to
  ``[0, scanner_range_m]``;
- ``crossings`` reports a crossing that dwells on the border at the instant it
  leaves the border (that is when the person is first strictly on the other
  side); a path that starts on the border has come from nowhere, so leaving it
  is not a crossing.

Units: seconds of simulated time, metres, newtons.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

MODES = (1, 2, 3, 4)


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _at_least(name: str, value: object, lo: float, unit: str, strict: bool = False) -> float:
    x = _finite(name, value)
    if x < lo or (strict and x == lo):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {lo:g} {unit}, got {x:g}")
    return x


def _pair(name: str, item: object) -> tuple[object, object]:
    if isinstance(item, (str, bytes)) or not isinstance(item, Sequence) or len(item) != 2:
        raise ValueError(f"{name} must be a pair, got {item!r}")
    return item[0], item[1]


@dataclass(frozen=True)
class Contact:
    """A push on the end effector: trapezoidal force, peak ``force_n`` (> 0 N), starting at
    ``t_s``."""

    t_s: float
    force_n: float
    rise_s: float = 0.1
    hold_s: float = 0.5
    fall_s: float = 0.1

    def __post_init__(self) -> None:
        _finite("Contact.t_s", self.t_s)
        _at_least("Contact.force_n", self.force_n, 0.0, "N", strict=True)
        for name in ("rise_s", "hold_s", "fall_s"):
            _at_least(f"Contact.{name}", getattr(self, name), 0.0, "s")

    @property
    def end_s(self) -> float:
        return self.t_s + self.rise_s + self.hold_s + self.fall_s

    def force_at(self, t: float) -> float:
        """The trapezoid at time t (reach not considered)."""
        dt = t - self.t_s
        if dt < 0.0 or t >= self.end_s:
            return 0.0
        if dt < self.rise_s:
            return self.force_n * dt / self.rise_s
        dt -= self.rise_s
        if dt <= self.hold_s:
            return self.force_n
        dt -= self.hold_s
        return self.force_n * (1.0 - dt / self.fall_s) if self.fall_s else 0.0


class HumanInCell:
    """One person in the cell and their safety-sensor readings as functions of simulated time."""

    def __init__(
        self,
        *,
        path: Iterable[tuple[float, float]] = ((0.0, 3.0),),
        enabling: Iterable[tuple[float, float]] = (),
        estop: Iterable[tuple[float, float]] = (),
        contacts: Iterable[Contact] = (),
        reach_m: float = 0.9,
        light_curtain_m: float = 1.3,
        body_depth_m: float = 0.3,
        mat_span_m: tuple[float, float] = (0.0, 1.1),
        scanner_range_m: float = 5.0,
        scanner_noise_m: float = 0.0,
        seed: int = 0,
        selector: Iterable[tuple[float, int]] = (),
    ):
        self.path = self._check_path(list(path))
        self._path_t = [t for t, _ in self.path]
        self.enabling = self._check_intervals("enabling", list(enabling))
        self.estop = self._check_intervals("estop", list(estop))
        self.contacts = tuple(contacts)
        for i, c in enumerate(self.contacts):
            if not isinstance(c, Contact):
                raise ValueError(f"contacts[{i}] must be a Contact, got {c!r}")
        self.reach_m = _at_least("reach_m", reach_m, 0.0, "m")
        self.light_curtain_m = _at_least("light_curtain_m", light_curtain_m, 0.0, "m")
        self.body_depth_m = _at_least("body_depth_m", body_depth_m, 0.0, "m", strict=True)
        inner, outer = _pair("mat_span_m", mat_span_m)
        inner = _at_least("mat_span_m[0] (inner)", inner, 0.0, "m")
        outer = _finite("mat_span_m[1] (outer)", outer)
        if outer < inner:
            raise ValueError(
                f"mat_span_m must be (inner, outer) with 0 <= inner <= outer, got {mat_span_m!r}"
            )
        self.mat_span_m = (inner, outer)
        self.scanner_range_m = _at_least("scanner_range_m", scanner_range_m, 0.0, "m", strict=True)
        self.scanner_noise_m = _at_least("scanner_noise_m", scanner_noise_m, 0.0, "m")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        self.selector = self._check_selector(list(selector))
        self._selector_t = [t for t, _ in self.selector]

    # -- validation ---------------------------------------------------------
    @staticmethod
    def _check_path(path: list) -> tuple[tuple[float, float], ...]:
        if not path:
            raise ValueError("path must have at least one (t_s, distance_m) breakpoint")
        out = []
        for i, item in enumerate(path):
            t, d = _pair(f"path[{i}]", item)
            t = _finite(f"path[{i}] t_s", t)
            d = _at_least(f"path[{i}] distance_m", d, 0.0, "m")
            if out and t <= out[-1][0]:
                raise ValueError(
                    f"path times must be strictly increasing: path[{i}] t_s = {t:g} s "
                    f"after {out[-1][0]:g} s"
                )
            out.append((t, d))
        return tuple(out)

    @staticmethod
    def _check_intervals(name: str, intervals: list) -> tuple[tuple[float, float], ...]:
        out = []
        for i, item in enumerate(intervals):
            t_on, t_off = _pair(f"{name}[{i}]", item)
            t_on = _finite(f"{name}[{i}] t_on", t_on)
            t_off = _finite(f"{name}[{i}] t_off", t_off)
            if t_off <= t_on:
                raise ValueError(
                    f"{name}[{i}]: t_off must be > t_on, got t_on = {t_on:g} s, t_off = {t_off:g} s"
                )
            out.append((t_on, t_off))
        return tuple(out)

    @staticmethod
    def _check_selector(selector: list) -> tuple[tuple[float, int], ...]:
        out = []
        for i, item in enumerate(selector):
            t, mode = _pair(f"selector[{i}]", item)
            t = _finite(f"selector[{i}] t_s", t)
            if (
                isinstance(mode, bool)
                or not isinstance(mode, (int, np.integer))
                or int(mode) not in MODES
            ):
                raise ValueError(f"selector[{i}] mode must be an integer in 1..4, got {mode!r}")
            if out and t <= out[-1][0]:
                raise ValueError(
                    f"selector times must be strictly increasing: selector[{i}] t_s = {t:g} s "
                    f"after {out[-1][0]:g} s"
                )
            out.append((t, int(mode)))
        return tuple(out)

    # -- motion -------------------------------------------------------------
    def distance_m(self, t: float) -> float:
        """Distance from the hazard at t: linear between breakpoints, constant outside them."""
        p = self.path
        if t <= p[0][0]:
            return p[0][1]
        if t >= p[-1][0]:
            return p[-1][1]
        i = bisect.bisect_right(self._path_t, t) - 1
        (t0, d0), (t1, d1) = p[i], p[i + 1]
        return d0 + (d1 - d0) * (t - t0) / (t1 - t0)

    def approach_speed_m_s(self, t: float) -> float:
        """-d(distance)/dt of the segment at t (a breakpoint uses the segment starting there); 0
        outside."""
        p = self.path
        if t < p[0][0] or t >= p[-1][0]:
            return 0.0
        i = bisect.bisect_right(self._path_t, t) - 1
        (t0, d0), (t1, d1) = p[i], p[i + 1]
        return -(d1 - d0) / (t1 - t0)

    def crossings(self, border_m: float) -> list[tuple[float, str]]:
        """Times the path crosses ``border_m``: "in" when it gets closer than it, "out" when it
        leaves."""
        b = _finite("border_m", border_m)
        found: list[tuple[float, str]] = []
        side = 0  # side of the border last seen strictly off it (0: none yet)
        prev: tuple[float, float] | None = None
        for t, d in self.path:
            s = (d > b) - (d < b)
            if s and side and s != side:
                t0, d0 = prev
                if d0 == b:  # dwelt on (or touched) the border: it leaves it at t0
                    tc = t0
                else:
                    tc = t0 + (b - d0) * (t - t0) / (d - d0)
                found.append((tc, "in" if s < 0 else "out"))
            if s:
                side = s
            prev = (t, d)
        return found

    # -- sensors ------------------------------------------------------------
    def scanner_m(self, t: float) -> float:
        """Laser scanner reading: distance + Gaussian noise (one draw per call), clipped to its
        range."""
        noisy = self.distance_m(t) + float(self._rng.normal(0.0, self.scanner_noise_m))
        return min(max(noisy, 0.0), self.scanner_range_m)

    def light_curtain_interrupted(self, t: float) -> bool:
        """True while the body slab overlaps the curtain plane."""
        return abs(self.distance_m(t) - self.light_curtain_m) < self.body_depth_m / 2.0

    def mat_occupied(self, t: float) -> bool:
        inner, outer = self.mat_span_m
        return inner <= self.distance_m(t) <= outer

    def enabling_held(self, t: float) -> bool:
        """3-position enabling switch held (middle position)."""
        return any(t_on <= t < t_off for t_on, t_off in self.enabling)

    def estop_pressed(self, t: float) -> bool:
        return any(t_on <= t < t_off for t_on, t_off in self.estop)

    def contact_force_n(self, t: float) -> float:
        """Force the person exerts on the end effector; 0 while out of reach."""
        if self.distance_m(t) > self.reach_m:
            return 0.0
        return sum(c.force_at(t) for c in self.contacts)

    def selector_mode(self, t: float) -> int | None:
        """Mode-selector key position (1..4) last set at or before t; None before the first."""
        i = bisect.bisect_right(self._selector_t, t) - 1
        return self.selector[i][1] if i >= 0 else None
