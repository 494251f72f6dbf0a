"""The milling process: the feed force from the tool's engagement (issue 17).

The tool at feed position x_p (mm) presses into the material whose cut surface
is at x_removed; the force is elastic in the engagement and material goes at a
rate set by the force:

    f = K_f (x_p - x_removed),   d x_removed / dt = f / D_f
    => df/dt = -(K_f / D_f) f + K_f v          (v = dx_p/dt; steady state f = D_f v)

K_f (N/mm) is the stiffness of the tool-workpiece contact, D_f (N s/mm) the
process "damping": how much force one mm/s of feed costs, set by depth and
width of cut and the material. :data:`PRESETS` holds the source's K_f:
``simulation`` 50 N/mm, ``cibatool`` 85 N/mm, ``aluminium_7075`` 143 N/mm.
D_f varies in time (:class:`DfSchedule`: steps and ramps, e.g. a varying depth
of cut).

Integration: exact for a velocity held over the step (the coupling passes the
step's mean velocity ``(x_p(t+h) - x_p(t)) / h``, which keeps the feed
position exact) and D_f held at its value at the start of the step:
f(t) = D_f v + (f_0 - D_f v) exp(-t K_f / D_f).

Out of contact: the tool cannot pull on the material. When the solution would
go below 0 (the tool backs off faster than it relaxes), the force is 0 from the
crossing instant on (computed exactly), the cut surface x_removed stays where
it is (material does not grow back), and the tool moves freely in the gap;
when it comes forward it re-engages exactly at x_removed (the instant is
computed too) and the force rises from 0 again. :attr:`MillingProcess.in_contact`
says which.

Units: mm, s, N (v mm/s, K_f N/mm, D_f N s/mm, material removal rate in mm/s
of feed advance of the cut surface). Time in s.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

#: K_f in N/mm for the source's three cases
PRESETS = {"simulation": 50.0, "cibatool": 85.0, "aluminium_7075": 143.0}


class DfSchedule:
    """D_f(t) in N s/mm, piecewise linear through knots (t_s, value); two knots at the
    same time make a step. Before the first knot the first value holds, after the
    last the last one.

    ``DfSchedule([(0, 1.0), (4, 1.0), (4, 2.0), (10, 2.0), (16, 0.5)])``: 1 until
    4 s, a step to 2, then from 10 s a continuous decrease to 0.5 at 16 s.
    """

    def __init__(self, knots):
        knots = [(float(t), float(v)) for t, v in knots]
        if not knots:
            raise ValueError("DfSchedule needs at least one knot (t_s, value)")
        for (t0, _), (t1, _) in zip(knots, knots[1:]):
            if t1 < t0:
                raise ValueError(f"DfSchedule knot times must not decrease: {t0} then {t1}")
        for t, v in knots:
            if not (math.isfinite(t) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"DfSchedule values must be finite and > 0 N s/mm, got ({t}, {v})")
        self.knots = tuple(knots)
        self._times = [t for t, _ in knots]

    @classmethod
    def constant(cls, value: float) -> "DfSchedule":
        return cls([(0.0, value)])

    def steps_at(self) -> list[float]:
        """Times of the steps (two knots at one time with different values)."""
        return [
            t0 for (t0, v0), (t1, v1) in zip(self.knots, self.knots[1:]) if t0 == t1 and v0 != v1
        ]

    def __call__(self, t_s: float) -> float:
        i = bisect.bisect_right(self._times, t_s)
        if i == 0:
            return self.knots[0][1]
        if i == len(self.knots):
            return self.knots[-1][1]
        (t0, v0), (t1, v1) = self.knots[i - 1], self.knots[i]
        if t1 == t0:
            return v1
        return v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)


@dataclass
class MillingProcess:
    """The feed force of the process; :meth:`step` advances it by ``h`` with ``v`` held."""

    stiffness_n_per_mm: float = PRESETS["simulation"]
    damping: DfSchedule = None  # D_f(t); None: constant 1 N s/mm
    force_n: float = 0.0
    #: the tool's position minus the cut surface when out of contact (mm, <= 0)
    gap_mm: float = 0.0
    time_s: float = 0.0
    removed_mm: float = 0.0  # how far the cut surface has advanced

    def __post_init__(self):
        if not self.stiffness_n_per_mm > 0.0:
            raise ValueError(f"K_f must be > 0 N/mm, got {self.stiffness_n_per_mm!r}")
        if self.damping is None:
            self.damping = DfSchedule.constant(1.0)

    @property
    def in_contact(self) -> bool:
        return self.force_n > 0.0 or self.gap_mm >= 0.0

    def step(self, velocity_mm_s: float, h_s: float) -> float:
        """Advance by ``h_s`` with the feed velocity held; returns the force at the end."""
        k = self.stiffness_n_per_mm
        d = self.damping(self.time_s)
        v = float(velocity_mm_s)
        f0 = self.force_n
        left = h_s
        if f0 <= 0.0 and self.gap_mm < 0.0:  # free: travel the gap first
            if v <= 0.0 or self.gap_mm + v * left < 0.0:
                self.gap_mm += v * left
                self.time_s += h_s
                return 0.0
            left -= -self.gap_mm / v
            self.gap_mm = 0.0
            f0 = 0.0
        f_ss = d * v
        tau = d / k
        if f_ss < 0.0:  # backing off: does the force reach 0 within the step?
            cross = tau * math.log((f0 - f_ss) / -f_ss)  # f0 >= 0 > f_ss: cross >= 0
            if cross < left:
                # removed while in contact: integral of f/D_f = x advance - f drop / K_f
                self.removed_mm += v * cross + f0 / k
                self.force_n = 0.0
                self.gap_mm = v * (left - cross)
                self.time_s += h_s
                return 0.0
        f1 = f_ss + (f0 - f_ss) * math.exp(-left / tau)
        self.removed_mm += v * left - (f1 - f0) / k
        self.force_n = f1
        self.gap_mm = 0.0
        self.time_s += h_s
        return f1
