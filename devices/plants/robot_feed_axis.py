"""An industrial robot's tool-centre-point feed axis and its compliance (issue 17).

Velocity response (feed direction). The robot's own controller closes its
joint loops; seen from an open external interface (250 Hz), the TCP velocity
``v`` answers the velocity reference ``v_r`` as a third-order closed loop

    G_v(s) = (b2 s^2 + b1 s + b0) / (s^3 + a2 s^2 + a1 s + a0)

with unit static gain. The source gives no coefficients; :data:`DEFAULT_FEED_AXIS`
factors them as a real pole at 6 Hz (the slowest joint velocity loop seen at
the TCP), a complex pair at 9 Hz with damping 0.5 (the first arm mode inside the
loop) and a zero at 20 Hz (the controller's velocity feed-forward), b2 = 0
(relative degree two: the motor current loops are far faster and add no
direct feed-through). -3 dB bandwidth 8.0 Hz, step overshoot 2.8 %, 10-90 %
rise 45 ms (``docs/machining.md``): what an ABB/KUKA-class arm with an open
controller interface shows (5-15 Hz).

Integration: exact for a piecewise-constant ``v_r`` (what the device latches
per cycle). The state [controllable canonical form of G_v (3); position] is
discretised with a zero-order hold at construction (``scipy.linalg.expm`` of
the augmented matrix, start-up code), and every step applies the fixed
4x5 matrix in scalar floats in a fixed order (``_fixed_order.matvec``: no BLAS
per step, the same bits on every CPU). The position state is the exact
integral of v, so the mean velocity over a step is ``(x_{k+1} - x_k) / h``.

Compliance (perpendicular to the feed). Under a normal process force f_n the
tool deflects by ``f_n / k(z)`` (``k`` the arm's stiffness at workspace
coordinate ``z`` along the pass, :class:`StiffnessField`) plus a small
oscillation of the robot's position under load, amplitude proportional to the
load (``oscillation_mm_per_n`` * f_n, default 0.12 um/N: 12 um at 100 N) at
``oscillation_hz`` (default 11 Hz, a structural mode of the arm above the
velocity-loop bandwidth). :class:`RobotCompliance` gives the deflection.

Units: mm, s, N (velocities mm/s, stiffness N/mm). Path errors are reported
in micrometres by whoever measures them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from devices.plants._fixed_order import matvec


def _coefficients(pole_hz: float, mode_hz: float, mode_damping: float, zero_hz: float):
    p = 2.0 * math.pi * pole_hz
    wn = 2.0 * math.pi * mode_hz
    z = 2.0 * math.pi * zero_hz
    den = np.polymul([1.0, p], [1.0, 2.0 * mode_damping * wn, wn * wn])
    a0 = float(den[3])
    return (0.0, a0 / z, a0), (float(den[1]), float(den[2]), a0)


@dataclass(frozen=True)
class FeedAxisModel:
    """G_v(s) = (b2 s^2 + b1 s + b0) / (s^3 + a2 s^2 + a1 s + a0); tuples (b2, b1, b0), (a2, a1,
    a0)."""

    numerator: tuple[float, float, float]
    denominator: tuple[float, float, float]

    @classmethod
    def from_factors(cls, pole_hz=6.0, mode_hz=9.0, mode_damping=0.5, zero_hz=20.0):
        num, den = _coefficients(pole_hz, mode_hz, mode_damping, zero_hz)
        return cls(num, den)

    def transfer(self):
        """(numerator, denominator) coefficient arrays, highest power first (scipy.signal style)."""
        return (
            np.trim_zeros(np.array(self.numerator), "f"),
            np.array((1.0,) + tuple(self.denominator)),
        )

    def continuous_state_space(self):
        """Controllable canonical form (A, B, C) of G_v (D = 0, b3 = 0)."""
        a2, a1, a0 = self.denominator
        b2, b1, b0 = self.numerator
        a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-a0, -a1, -a2]])
        b = np.array([[0.0], [0.0], [1.0]])
        c = np.array([[b0, b1, b2]])
        return a, b, c


#: 6 Hz real pole, 9 Hz / zeta 0.5 complex pair, 20 Hz zero (module docstring)
DEFAULT_FEED_AXIS = FeedAxisModel.from_factors()


def zoh_matrices(model: FeedAxisModel, step_s: float):
    """(Phi (4x4), Gamma (4,)) of the state [canonical (3); position] for a ZOH input."""
    a, b, c = model.continuous_state_space()
    big = np.zeros((5, 5))
    big[:3, :3] = a
    big[3, :3] = c[0]
    big[:3, 4] = b[:, 0]
    e = scipy.linalg.expm(big * step_s)
    return e[:4, :4], e[:4, 4]


class RobotFeedAxis:
    """The feed axis: :meth:`step` advances one period ``step_s`` with the reference held."""

    def __init__(
        self,
        model: FeedAxisModel = DEFAULT_FEED_AXIS,
        step_s: float = 0.004,
        position_mm: float = 0.0,
    ):
        if not step_s > 0.0:
            raise ValueError(f"step_s must be > 0, got {step_s!r}")
        self.model = model
        self.step_s = float(step_s)
        phi, gamma = zoh_matrices(model, self.step_s)
        self._update = matvec(np.hstack([phi, gamma[:, None]]))
        b2, b1, b0 = model.numerator
        self._c = (float(b0), float(b1), float(b2))
        self.state = (0.0, 0.0, 0.0, float(position_mm))
        self.time_s = 0.0

    @property
    def velocity_mm_s(self) -> float:
        s0, s1, s2, _ = self.state
        c0, c1, c2 = self._c
        return c0 * s0 + c1 * s1 + c2 * s2

    @property
    def position_mm(self) -> float:
        return self.state[3]

    def step(self, reference_mm_s: float) -> float:
        """Advance by one step with ``v_r`` held; returns the mean velocity over the step."""
        x_before = self.state[3]
        s0, s1, s2, x = self.state
        self.state = self._update((s0, s1, s2, x, float(reference_mm_s)))
        self.time_s += self.step_s
        return (self.state[3] - x_before) / self.step_s


@dataclass(frozen=True)
class StiffnessField:
    """The arm's stiffness perpendicular to the feed over the pass coordinate z (mm), in N/mm.

    Compliance 1/k(z) = c0 + c1 (z/L)^2 + c2 sin(2 pi z / wavelength): stiffest near
    the base (z = 0), softer as the arm stretches out, with a wrist-configuration
    ripple the grid of a load experiment cannot fully resolve (interpolation
    error). Defaults: k from ~770 N/mm (z = 0) down to ~390 N/mm (z = 600 mm):
    ABB IRB 6600-class figures (about 1 N/um near the base). ``c0``..``c2`` in
    mm/N; the scale is set so that the uncompensated path error's maximum in the
    stiffness experiment (100 N +-10 % normal force, tests/test_machining_stiffness.py)
    is about the source's 273.9 um.
    """

    c0_mm_per_n: float = 1.39e-3
    c1_mm_per_n: float = 1.13e-3
    c2_mm_per_n: float = 0.10e-3
    length_mm: float = 600.0
    wavelength_mm: float = 170.0

    def compliance_mm_per_n(self, z_mm: float) -> float:
        u = z_mm / self.length_mm
        return (
            self.c0_mm_per_n
            + self.c1_mm_per_n * u * u
            + self.c2_mm_per_n * math.sin(2.0 * math.pi * z_mm / self.wavelength_mm)
        )

    def stiffness_n_per_mm(self, z_mm: float) -> float:
        return 1.0 / self.compliance_mm_per_n(z_mm)


@dataclass(frozen=True)
class RobotCompliance:
    """Tool deflection perpendicular to the feed under the normal force (module docstring)."""

    field: StiffnessField = StiffnessField()
    oscillation_mm_per_n: float = 0.12e-3  # 12 um amplitude at 100 N
    oscillation_hz: float = 11.0
    oscillation_phase_rad: float = 0.0

    def deflection_mm(self, normal_force_n: float, z_mm: float, t_s: float) -> float:
        static = normal_force_n * self.field.compliance_mm_per_n(z_mm)
        wobble = (
            self.oscillation_mm_per_n
            * abs(normal_force_n)
            * math.sin(2.0 * math.pi * self.oscillation_hz * t_s + self.oscillation_phase_rad)
        )
        return static + wobble
