"""A tool payload on a flange-mounted force/torque sensor, swung through a known motion.

What a wrist sensor feels from the tool it carries: the payload (mass m,
centre of mass c in the sensor frame, inertia I about c) hangs on the sensor
while the robot tilts the flange about the sensor's x axis by
θ(t) = A sin(2π f t), and an operator or a workpiece pushes on the tool tip p
with scheduled forces (half-sine pulses). Rigid body, sensor frame attached to the flange:

- gravity in the sensor frame: g_s = R_x(θ)^T (0, 0, −9.81);
- the COM's acceleration in the sensor frame (rotation about x through the
  sensor origin, ω = θ̇ e_x, α = θ̈ e_x): a = α × c + ω × (ω × c);
- the wrench the payload exerts on the sensor, at the sensor origin:
  F = m (g_s − a) + F_push, M = c × m (g_s − a) − (I α + ω × I ω) + p × F_push.

Units: kg, m, s, N, N·m, rad. Pure numpy (:meth:`PayloadMotion.wrench`, the reference) and plain
floats
(:meth:`PayloadMotion.wrench_block`, the same bits for a block of instants).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class ToolPayload:
    mass_kg: float = 1.2
    centre_of_mass_m: tuple = (0.0, 0.01, 0.06)
    inertia_kg_m2: tuple = (0.002, 0.002, 0.001)  # principal, about the COM, sensor-aligned
    tip_m: tuple = (0.0, 0.0, 0.15)
    swing_amplitude_rad: float = math.radians(30.0)
    swing_frequency_hz: float = 0.5


def _cross(a, b) -> np.ndarray:
    """a × b for 3-vectors (numpy's cross costs ~10 µs on this path)."""
    return np.array(
        (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    )


class PayloadMotion:
    """The payload's wrench on the sensor at time t (see module docstring)."""

    def __init__(self, payload: ToolPayload = ToolPayload(), pushes=()):
        self.payload = payload
        self.c = np.asarray(payload.centre_of_mass_m, dtype=float)
        self.inertia = np.asarray(payload.inertia_kg_m2, dtype=float)
        self.tip = np.asarray(payload.tip_m, dtype=float)
        #: (t_start_s, t_end_s, force_n (3,)): half-sine force pulses on the tip
        self.pushes = [(float(a), float(b), np.asarray(f, dtype=float)) for a, b, f in pushes]
        self._constants: tuple | None = None  # wrench_block's, at the first block
        self._block_pushes: list[tuple] = []
        self._no_push_moments = (0.0, 0.0, 0.0)

    def angle(self, t_s: float) -> tuple[float, float, float]:
        """θ, θ̇, θ̈ of the swing."""
        p = self.payload
        w = 2 * math.pi * p.swing_frequency_hz
        a = p.swing_amplitude_rad
        return a * math.sin(w * t_s), a * w * math.cos(w * t_s), -a * w * w * math.sin(w * t_s)

    def push_n(self, t_s: float) -> np.ndarray:
        force = np.zeros(3)
        for start, end, peak in self.pushes:
            if start <= t_s < end:
                force += peak * math.sin(math.pi * (t_s - start) / (end - start))
        return force

    def wrench(self, t_s: float, swing_s: float | None = None) -> np.ndarray:
        """At time ``t_s`` (pushes), ``swing_s`` into a swing (None: at rest, θ = 0)."""
        theta, rate, accel = (0.0, 0.0, 0.0) if swing_s is None else self.angle(swing_s)
        c, s = math.cos(theta), math.sin(theta)
        gravity = np.array([0.0, -GRAVITY_M_S2 * s, -GRAVITY_M_S2 * c])  # R_x(θ)^T g
        omega = np.array([rate, 0.0, 0.0])
        alpha = np.array([accel, 0.0, 0.0])
        a_com = _cross(alpha, self.c) + _cross(omega, _cross(omega, self.c))
        inertial = self.payload.mass_kg * (gravity - a_com)
        push = self.push_n(t_s)
        moment = (
            _cross(self.c, inertial)
            - (self.inertia * alpha + _cross(omega, self.inertia * omega))
            + _cross(self.tip, push)
        )
        return np.concatenate([inertial + push, moment])

    def wrench_block(self, times_s, swing_s=None) -> np.ndarray:
        """:meth:`wrench` at many instants at once, ``(n, 6)``: row k is bit for bit
        ``wrench(times_s[k], swing_s[k])`` (``swing_s`` None, or an entry None or NaN:
        at rest, θ = 0).

        For the few samples of a cycle (a JR3 takes 8 per ms) numpy's cost per call
        dominates the scalar path (about 30 us a sample, 40 small-array operations);
        here each sample is the same IEEE operations in the same order on Python
        floats, with the vector components that are 0 by construction (ω and α lie
        on x) left in as the scalar path has them (so signed zeros and non-finite
        values come out the same too), the subexpressions of constants alone
        evaluated once (:meth:`_block_constants`), ``math.sin``/``math.cos`` as in
        :meth:`angle` (``sin(w x)`` once for θ and θ̈: the same argument), the pushes
        looked at only when one overlaps the block, the row at rest without a push
        computed once, and one array built at the end."""
        times = (
            times_s
            if type(times_s) is list
            else np.asarray(times_s, dtype=float).reshape(-1).tolist()
        )
        n = len(times)
        if swing_s is None:
            swings = [None] * n
        else:
            swings = list(swing_s)
            if len(swings) != n:
                raise ValueError(f"{n} times and {len(swings)} swing times")
        if not n:
            return np.zeros((0, 6))
        (w, amp, amp_w, accel_k, c0, c1, c2, i0, m, neg_g, x0, z0, zu0, l1, l2, cw0, p0, p1, p2) = (
            self._block_constants()
        )
        nm0, nm1, nm2 = self._no_push_moments
        pushes = self._block_pushes
        if pushes:  # only those that overlap the block's span
            early, late = min(times), max(times)
            pushes = [p for p in pushes if p[0] <= late and early < p[1]]
        sin, cos, pi = math.sin, math.cos, math.pi
        rest = None
        values: list[float] = []  # the rows, flat
        extend = values.extend
        pushed = False
        for t, x in zip(times, swings):
            if pushes:
                q0 = q1 = q2 = 0.0  # push_n(t)
                pushed = False
                for start, end, span, k0, k1, k2 in pushes:
                    if start <= t < end:
                        s = sin(pi * (t - start) / span)
                        q0, q1, q2 = q0 + k0 * s, q1 + k1 * s, q2 + k2 * s
                        pushed = True
            resting = x is None or x != x
            if resting:
                if not pushed and rest is not None:
                    extend(rest)
                    continue
                th = r = al = 0.0
            else:
                s = sin(w * x)
                th, r, al = amp * s, amp_w * cos(w * x), accel_k * s
            cs, sn = cos(th), sin(th)
            # a_com = α × c + ω × (ω × c)
            u1, u2 = z0 - r * c2, r * c1 - z0
            a0 = x0 + (0.0 * u2 - 0.0 * u1)
            a1 = (z0 - al * c2) + (zu0 - r * u2)
            a2 = (al * c1 - z0) + (r * u1 - zu0)
            f0, f1, f2 = m * (0.0 - a0), m * (neg_g * sn - a1), m * (neg_g * cs - a2)
            # I α + ω × I ω
            zv0 = 0.0 * (i0 * r)
            b0, b1, b2 = i0 * al + cw0, l1 + (zv0 - r * l2), l2 + (r * l1 - zv0)
            if pushed:
                row = (
                    f0 + q0,
                    f1 + q1,
                    f2 + q2,
                    ((c1 * f2 - c2 * f1) - b0) + (p1 * q2 - p2 * q1),
                    ((c2 * f0 - c0 * f2) - b1) + (p2 * q0 - p0 * q2),
                    ((c0 * f1 - c1 * f0) - b2) + (p0 * q1 - p1 * q0),
                )
            else:  # q = 0: the tip's moment terms are constants
                row = (
                    f0 + 0.0,
                    f1 + 0.0,
                    f2 + 0.0,
                    ((c1 * f2 - c2 * f1) - b0) + nm0,
                    ((c2 * f0 - c0 * f2) - b1) + nm1,
                    ((c0 * f1 - c1 * f0) - b2) + nm2,
                )
                if resting:
                    rest = row  # at rest without a push: every such row is this one
            extend(row)
        return np.array(values).reshape(n, 6)

    def _block_constants(self) -> tuple:
        """:meth:`wrench_block`'s constants: the swing's, the payload's as floats, and the
        scalar path's subexpressions of constants alone (ω = (r, 0, 0), α = (α, 0, 0)),
        in the order the scalar path evaluates them (computed at the first block)."""
        constants = self._constants
        if constants is None:
            p = self.payload
            w = 2 * math.pi * p.swing_frequency_hz
            amp = p.swing_amplitude_rad
            c0, c1, c2 = (float(v) for v in self.c)
            i0, i1, i2 = (float(v) for v in self.inertia)
            x0 = 0.0 * c2 - 0.0 * c1  # (α × c)_x, also (ω × c)_x
            l1, l2 = i1 * 0.0, i2 * 0.0  # (I α)_y,z and (I ω)_y,z
            constants = (
                w,
                amp,
                amp * w,  # angle()'s a * w
                -amp * w * w,  # and -a * w * w
                c0,
                c1,
                c2,
                i0,
                p.mass_kg,
                -GRAVITY_M_S2,
                x0,
                0.0 * c0,  # z0
                0.0 * x0,  # zu0: 0 * (ω × c)_x
                l1,
                l2,
                0.0 * l2 - 0.0 * l1,  # cw0: (ω × I ω)_x
                *(float(v) for v in self.tip),
            )
            self._constants = constants
            p0, p1, p2 = constants[-3:]
            #: p x F_push with F_push = 0 (push_n's zeros): the scalar path's products
            self._no_push_moments = (p1 * 0.0 - p2 * 0.0, p2 * 0.0 - p0 * 0.0, p0 * 0.0 - p1 * 0.0)
            self._block_pushes = [
                (a, b, b - a, float(f[0]), float(f[1]), float(f[2])) for a, b, f in self.pushes
            ]
        return constants
