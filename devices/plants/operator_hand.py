"""An operator's hand on the lever: grab, move it to a position, hold, let go; push.

The source's experiments start with the operator holding the lever away from
rest (about 8 cm) and releasing it. A grab is a stiff spring-damper from the
lever to the hand; from the grab time the hand moves from wherever the lever
is to the hold position in ``approach_s`` (a smooth cosine move, so a grab
does not kick the lever), holds there, and at ``release_s`` lets go (force 0).
Several grabs may follow one another (a second release with other impedance
settings). A push is a scheduled force (breakpoints, linearly interpolated).

Units: s, m, N, N/m, N·s/m. Forces are sampled by the drive at the start of
each 50 µs PWM period (explicit coupling: √(k/m)·dt = 0.003 for the default
20 kN/m on 5.8 kg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Grab:
    t_s: float
    position_m: float
    release_s: float
    approach_s: float = 0.3
    stiffness_n_m: float = 20_000.0
    damping_ns_m: float = 400.0


class OperatorHand:
    """The hand's force on the lever at time t (see module docstring).

    ``force_n`` is the drive's load input, called at every PWM period: it reads the
    grabs from plain tuples and keeps each grab's hold point once the approach is over;
    ``reference_force_n`` is the same force written out from the grabs (the tests
    compare the two bit for bit)."""

    def __init__(self, grabs: list[Grab] = (), pushes: list[tuple[float, float]] = ()):
        self.grabs = sorted(grabs, key=lambda g: g.t_s)
        self.pushes = sorted(pushes)
        self._start_m: dict[int, float] = {}  # where the lever was when grab i began
        #: grab i's hand position once it holds, and the first time it was asked for (the
        #: approach's progress is 1 from there on: it does not decrease with time)
        self._hold: dict[int, tuple[float, float]] = {}
        #: per grab: (t_s, release_s, position_m, approach_s, -stiffness, damping)
        self._rows = tuple(
            (g.t_s, g.release_s, g.position_m, g.approach_s, -g.stiffness_n_m, g.damping_ns_m)
            for g in self.grabs
        )
        self._held_blend = 0.5 - 0.5 * math.cos(math.pi * 1.0)  # the blend at progress 1

    def force_n(self, t_s: float, position_m: float, velocity_m_s: float) -> float:
        force = self._push_n(t_s) if self.pushes else 0.0
        for i, (t0, t1, hold_m, approach_s, minus_k, c) in enumerate(self._rows):
            if t0 <= t_s < t1:
                hold = self._hold.get(i)
                if hold is not None and t_s >= hold[0]:
                    hand_m = hold[1]
                else:
                    start = self._start_m.setdefault(i, position_m)
                    progress = min(1.0, (t_s - t0) / approach_s) if approach_s else 1.0
                    if progress == 1.0:
                        hand_m = start + (hold_m - start) * self._held_blend
                        if hold is None:
                            self._hold[i] = (t_s, hand_m)
                    else:
                        blend = 0.5 - 0.5 * math.cos(math.pi * progress)
                        hand_m = start + (hold_m - start) * blend
                force += minus_k * (position_m - hand_m) - (c * velocity_m_s)
                break
        return force

    def piece(self, t_s: float) -> tuple[float, float, float, float, float] | None:
        """The force around ``t_s`` as an affine law the drive's PWM kernel evaluates without
        calling ``force_n``: ``(lo, hi, kx, x0, kv)`` such that for every ``lo <= t < hi``
        (``t_s`` among them) ``force_n(t, x, v)`` is ``0.0 + (kx * (x - x0) - kv * v)``,
        the same floats (x and v finite). None where there is no such law: pushes, a grab
        still approaching or not yet asked at its hold. Calling it changes nothing; the
        laws it gives stay true (a grab's hold point is kept once set)."""
        if self.pushes:
            return None
        ended = -math.inf  # the latest release of the grabs before the one that holds
        for i, (t0, t1, _hold_m, _approach_s, minus_k, c) in enumerate(self._rows):
            if t0 <= t_s < t1:
                hold = self._hold.get(i)
                if hold is None or t_s < hold[0]:
                    return None
                return (max(hold[0], ended), t1, minus_k, hold[1], c)
            ended = max(ended, t1)
        # no grab holds the lever: no force until the next grab starts
        starts = [row[0] for row in self._rows if row[0] > t_s]
        return (t_s, min(starts, default=math.inf), 0.0, 0.0, 0.0)

    def reference_force_n(self, t_s: float, position_m: float, velocity_m_s: float) -> float:
        """``force_n`` from the grabs as the module docstring says it."""
        force = self._push_n(t_s)
        for i, grab in enumerate(self.grabs):
            if grab.t_s <= t_s < grab.release_s:
                start = self._start_m.setdefault(i, position_m)
                progress = min(1.0, (t_s - grab.t_s) / grab.approach_s) if grab.approach_s else 1.0
                blend = 0.5 - 0.5 * math.cos(math.pi * progress)
                hand_m = start + (grab.position_m - start) * blend
                force += -grab.stiffness_n_m * (position_m - hand_m) - (
                    grab.damping_ns_m * velocity_m_s
                )
                break
        return force

    def _push_n(self, t_s: float) -> float:
        pushes = self.pushes
        if not pushes or t_s < pushes[0][0] or t_s > pushes[-1][0]:
            return 0.0
        for (t0, f0), (t1, f1) in zip(pushes, pushes[1:]):
            if t0 <= t_s <= t1:
                return f0 if t1 == t0 else f0 + (f1 - f0) * (t_s - t0) / (t1 - t0)
        return pushes[-1][1]
