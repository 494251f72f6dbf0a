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

Units: kg, m, s, N, N·m, rad. Pure numpy; a call costs a few µs.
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
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]))


class PayloadMotion:
    """The payload's wrench on the sensor at time t (see module docstring)."""

    def __init__(self, payload: ToolPayload = ToolPayload(), pushes=()):
        self.payload = payload
        self.c = np.asarray(payload.centre_of_mass_m, dtype=float)
        self.inertia = np.asarray(payload.inertia_kg_m2, dtype=float)
        self.tip = np.asarray(payload.tip_m, dtype=float)
        #: (t_start_s, t_end_s, force_n (3,)): half-sine force pulses on the tip
        self.pushes = [(float(a), float(b), np.asarray(f, dtype=float)) for a, b, f in pushes]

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
        moment = (_cross(self.c, inertial) - (self.inertia * alpha + _cross(
            omega, self.inertia * omega)) + _cross(self.tip, push))
        return np.concatenate([inertial + push, moment])
