"""Two-link (2R) manipulator in a vertical plane, as a plant (issue 18).

    M(theta) theta'' + D(theta, theta') theta' + G(theta) = tau - c theta'

theta = (theta1, theta2) [rad]: theta1 is link 1 against the horizontal,
theta2 is link 2 *relative to link 1* (theta2 = 0: the arm stretched out).
Positive angles and torques are counter-clockwise seen with gravity pointing
down, so G1 = g (...) cos(theta1) > 0 lifts the arm from the horizontal.

Given by the source: m_c1 = m_c2 = 5.0 kg (link masses), l_c1 = l_c2 = 0.5 m
(joint to centre of mass; the source's table prints "kg" for these lengths,
a typo).  Not given, so assumed here: link lengths l1 = l2 = 1.0 m, each link
a uniform rod with inertia I_i = m_i l_i^2 / 12 about its centre of mass
(kept at that value when l_ci is varied: l_ci moves the centre of mass, not
the rod's own inertia), a payload m_p as a point mass at the tip of link 2
(default 0: the no-load arm), g = 9.81 m/s^2, optional viscous joint friction
c (default 0: the source names none).

With b = l1 (m2 lc2 + mp l2), c2 = I2 + m2 lc2^2 + mp l2^2 and
a = I1 + m1 lc1^2 + (m2 + mp) l1^2:

    M  = [[a + c2 + 2 b cos th2,  c2 + b cos th2],
          [c2 + b cos th2,        c2            ]]
    D  = [[-h th2',  -h (th1' + th2')],
          [ h th1',   0              ]],     h = b sin th2
    G  = g [(m1 lc1 + (m2 + mp) l1) cos th1 + (m2 lc2 + mp l2) cos(th1 + th2),
            (m2 lc2 + mp l2) cos(th1 + th2)]

(D is the Christoffel-symbol Coriolis/centrifugal matrix, so M' - 2 D is
skew-symmetric; ``tests/test_two_link_arm.py`` checks it.)

Integration: `TwoLinkArm.step(dt, tau)` holds tau over dt (zero-order hold,
as a drive's torque set-point is) and integrates with classical RK4 on equal
sub-steps no longer than ``max_substep_s`` (default 0.25 ms: a 1 ms cycle is
4 sub-steps).  Against scipy's solve_ivp (DOP853, rtol 1e-12) the 0.25 ms
RK4 stays within 1e-9 rad over a 2 s swing of the unactuated arm from the
horizontal (test_two_link_arm.py pins the bound), far below any encoder
resolution.  Every operation is a Python float operation in a fixed order
(the 2x2 solve is written out by Cramer's rule), with math.sin/cos from libm:
no numpy, no BLAS, so a run is the same to the bit on every CPU.

Units: SI throughout -- kg, m, rad, rad/s, rad/s^2, N*m, s.
Only the standard library is imported.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, replace

from hil.native import load_kernel

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class TwoLinkArmParameters:
    """Masses [kg], centre-of-mass distances and link lengths [m], payload at the
    tip [kg], gravity [m/s^2], viscous joint friction [N*m*s/rad].  The rod
    inertias about the centres of mass are m_i l_i^2 / 12 unless given."""

    m_c1: float = 5.0
    m_c2: float = 5.0
    l_c1: float = 0.5
    l_c2: float = 0.5
    l1: float = 1.0
    l2: float = 1.0
    payload_kg: float = 0.0
    gravity_m_s2: float = GRAVITY_M_S2
    friction_nms: tuple[float, float] = (0.0, 0.0)
    inertia1_kgm2: float | None = None
    inertia2_kgm2: float | None = None

    def __post_init__(self) -> None:
        for name in ("m_c1", "m_c2", "l1", "l2"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0 (got {getattr(self, name)!r})")
        for name in ("l_c1", "l_c2", "payload_kg", "gravity_m_s2"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0 (got {getattr(self, name)!r})")
        if len(self.friction_nms) != 2 or any(not c >= 0.0 for c in self.friction_nms):
            raise ValueError("friction_nms must be two values >= 0")
        for name in ("inertia1_kgm2", "inertia2_kgm2"):
            value = getattr(self, name)
            if value is not None and not value >= 0.0:
                raise ValueError(f"{name} must be >= 0 or None")

    @property
    def inertia1(self) -> float:
        return (
            self.m_c1 * self.l1 * self.l1 / 12.0
            if self.inertia1_kgm2 is None
            else self.inertia1_kgm2
        )

    @property
    def inertia2(self) -> float:
        return (
            self.m_c2 * self.l2 * self.l2 / 12.0
            if self.inertia2_kgm2 is None
            else self.inertia2_kgm2
        )

    def with_(self, **changes) -> "TwoLinkArmParameters":
        """A copy with some fields changed (e.g. a payload, a perturbed mass)."""
        return replace(self, **changes)


def _lumped(p: TwoLinkArmParameters) -> tuple[float, float, float, float, float]:
    """(a, b, c2, g1, g2): the constants M, D and G are made of (see module docstring);
    g1 = g (m1 lc1 + (m2+mp) l1), g2 = g (m2 lc2 + mp l2)."""
    mp = p.payload_kg
    a = p.inertia1 + p.m_c1 * p.l_c1 * p.l_c1 + (p.m_c2 + mp) * p.l1 * p.l1
    moment2 = p.m_c2 * p.l_c2 + mp * p.l2
    b = p.l1 * moment2
    c2 = p.inertia2 + p.m_c2 * p.l_c2 * p.l_c2 + mp * p.l2 * p.l2
    g1 = p.gravity_m_s2 * (p.m_c1 * p.l_c1 + (p.m_c2 + mp) * p.l1)
    g2 = p.gravity_m_s2 * moment2
    return a, b, c2, g1, g2


def inertia_matrix(
    p: TwoLinkArmParameters, theta
) -> tuple[tuple[float, float], tuple[float, float]]:
    """M(theta) as ((M11, M12), (M21, M22))."""
    a, b, c2, _, _ = _lumped(p)
    bc = b * math.cos(theta[1])
    m12 = c2 + bc
    return ((a + c2 + 2.0 * bc, m12), (m12, c2))


def coriolis_matrix(
    p: TwoLinkArmParameters, theta, omega
) -> tuple[tuple[float, float], tuple[float, float]]:
    """D(theta, theta') (Coriolis/centrifugal), so that D theta' is their torque."""
    _, b, _, _, _ = _lumped(p)
    h = b * math.sin(theta[1])
    return ((-h * omega[1], -h * (omega[0] + omega[1])), (h * omega[0], 0.0))


def gravity_torque(p: TwoLinkArmParameters, theta) -> tuple[float, float]:
    """G(theta): the joint torques gravity needs to be held against."""
    _, _, _, g1, g2 = _lumped(p)
    c12 = g2 * math.cos(theta[0] + theta[1])
    return (g1 * math.cos(theta[0]) + c12, c12)


def energy(p: TwoLinkArmParameters, theta, omega) -> float:
    """Kinetic plus potential energy [J]; potential zero with both links horizontal
    (every centre of mass at the height of joint 1)."""
    (m11, m12), (_, m22) = inertia_matrix(p, theta)
    w1, w2 = omega
    kinetic = 0.5 * (m11 * w1 * w1 + 2.0 * m12 * w1 * w2 + m22 * w2 * w2)
    _, _, _, g1, g2 = _lumped(p)
    return kinetic + g1 * math.sin(theta[0]) + g2 * math.sin(theta[0] + theta[1])


def acceleration(p: TwoLinkArmParameters, theta, omega, tau) -> tuple[float, float]:
    """theta'' = M^-1 (tau - c theta' - D theta' - G), solved by Cramer's rule in a
    fixed order."""
    return _acceleration(
        _lumped(p), p.friction_nms, theta[0], theta[1], omega[0], omega[1], tau[0], tau[1]
    )


def _acceleration(lumped, friction, th1, th2, w1, w2, tau1, tau2) -> tuple[float, float]:
    a, b, c2, g1, g2 = lumped
    cos2 = math.cos(th2)
    h = b * math.sin(th2)
    bc = b * cos2
    m11 = a + c2 + 2.0 * bc
    m12 = c2 + bc
    c12 = g2 * math.cos(th1 + th2)
    r1 = tau1 - friction[0] * w1 + h * (2.0 * w1 + w2) * w2 - (g1 * math.cos(th1) + c12)
    r2 = tau2 - friction[1] * w2 - h * w1 * w1 - c12
    det = m11 * c2 - m12 * m12
    return ((c2 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)


def rk4_reference(lumped, friction, theta, omega, tau, n: int, h: float):
    """The reference form of :meth:`TwoLinkArm.step`'s integration: ``n`` classical RK4
    sub-steps of ``h`` with tau held, one :func:`_acceleration` call per stage (the fast
    form writes the stages out; ``tests/test_two_link_arm.py`` holds them bit-equal).
    Returns ((theta1, theta2), (omega1, omega2))."""
    half = 0.5 * h
    sixth = h / 6.0
    t1, t2 = tau
    x1, x2 = theta
    v1, v2 = omega
    for _ in range(n):
        a1, a2 = _acceleration(lumped, friction, x1, x2, v1, v2, t1, t2)
        b1, b2 = _acceleration(
            lumped,
            friction,
            x1 + half * v1,
            x2 + half * v2,
            v1 + half * a1,
            v2 + half * a2,
            t1,
            t2,
        )
        kv1, kv2 = v1 + half * a1, v2 + half * a2
        c1, c2 = _acceleration(
            lumped,
            friction,
            x1 + half * kv1,
            x2 + half * kv2,
            v1 + half * b1,
            v2 + half * b2,
            t1,
            t2,
        )
        lv1, lv2 = v1 + half * b1, v2 + half * b2
        d1, d2 = _acceleration(
            lumped, friction, x1 + h * lv1, x2 + h * lv2, v1 + h * c1, v2 + h * c2, t1, t2
        )
        mv1, mv2 = v1 + h * c1, v2 + h * c2
        x1 = x1 + sixth * (v1 + 2.0 * kv1 + 2.0 * lv1 + mv1)
        x2 = x2 + sixth * (v2 + 2.0 * kv2 + 2.0 * lv2 + mv2)
        v1 = v1 + sixth * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        v2 = v2 + sixth * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
    return (x1, x2), (v1, v2)


def rk4_steps(a, b, c2, g1, g2, f1, f2, x1, x2, v1, v2, t1, t2, n, h):
    """``n`` RK4 sub-steps of ``h`` with the torques (t1, t2) held: :func:`rk4_reference`
    with each stage's ``_acceleration`` written out (no call, no tuple per stage; the same
    float operations in the same order). ``devices/plants/_two_link_arm.c`` is its compiled
    twin (the same floats); :data:`KERNEL` is the form :meth:`TwoLinkArm.advance` runs.
    Returns (x1, x2, v1, v2)."""
    half = 0.5 * h
    sixth = h / 6.0
    ac2 = a + c2  # m11 = a + c2 + 2 bc is (a + c2) + 2 bc: the same float
    cos, sin = math.cos, math.sin
    for _ in range(n):
        # each stage: _acceleration(lumped, friction, y1, y2, w1, w2, t1, t2) written out
        bc = b * cos(x2)
        hs = b * sin(x2)
        m11 = ac2 + 2.0 * bc
        m12 = c2 + bc
        c12 = g2 * cos(x1 + x2)
        r1 = t1 - f1 * v1 + hs * (2.0 * v1 + v2) * v2 - (g1 * cos(x1) + c12)
        r2 = t2 - f2 * v2 - hs * v1 * v1 - c12
        det = m11 * c2 - m12 * m12
        a1 = (c2 * r1 - m12 * r2) / det
        a2 = (m11 * r2 - m12 * r1) / det
        kv1 = v1 + half * a1
        kv2 = v2 + half * a2
        y1 = x1 + half * v1
        y2 = x2 + half * v2
        bc = b * cos(y2)
        hs = b * sin(y2)
        m11 = ac2 + 2.0 * bc
        m12 = c2 + bc
        c12 = g2 * cos(y1 + y2)
        r1 = t1 - f1 * kv1 + hs * (2.0 * kv1 + kv2) * kv2 - (g1 * cos(y1) + c12)
        r2 = t2 - f2 * kv2 - hs * kv1 * kv1 - c12
        det = m11 * c2 - m12 * m12
        b1 = (c2 * r1 - m12 * r2) / det
        b2 = (m11 * r2 - m12 * r1) / det
        lv1 = v1 + half * b1
        lv2 = v2 + half * b2
        y1 = x1 + half * kv1
        y2 = x2 + half * kv2
        bc = b * cos(y2)
        hs = b * sin(y2)
        m11 = ac2 + 2.0 * bc
        m12 = c2 + bc
        c12 = g2 * cos(y1 + y2)
        r1 = t1 - f1 * lv1 + hs * (2.0 * lv1 + lv2) * lv2 - (g1 * cos(y1) + c12)
        r2 = t2 - f2 * lv2 - hs * lv1 * lv1 - c12
        det = m11 * c2 - m12 * m12
        e1 = (c2 * r1 - m12 * r2) / det
        e2 = (m11 * r2 - m12 * r1) / det
        mv1 = v1 + h * e1
        mv2 = v2 + h * e2
        y1 = x1 + h * lv1
        y2 = x2 + h * lv2
        bc = b * cos(y2)
        hs = b * sin(y2)
        m11 = ac2 + 2.0 * bc
        m12 = c2 + bc
        c12 = g2 * cos(y1 + y2)
        r1 = t1 - f1 * mv1 + hs * (2.0 * mv1 + mv2) * mv2 - (g1 * cos(y1) + c12)
        r2 = t2 - f2 * mv2 - hs * mv1 * mv1 - c12
        det = m11 * c2 - m12 * m12
        d1 = (c2 * r1 - m12 * r2) / det
        d2 = (m11 * r2 - m12 * r1) / det
        x1 = x1 + sixth * (v1 + 2.0 * kv1 + 2.0 * lv1 + mv1)
        x2 = x2 + sixth * (v2 + 2.0 * kv2 + 2.0 * lv2 + mv2)
        v1 = v1 + sixth * (a1 + 2.0 * b1 + 2.0 * e1 + d1)
        v2 = v2 + sixth * (a2 + 2.0 * b2 + 2.0 * e2 + d2)
    return x1, x2, v1, v2


class TwoLinkArm:
    """The arm's state and its fixed-order RK4 integrator (see module docstring).

    :meth:`step` is the per-cycle call: :func:`rk4_steps` (the four stages of each
    sub-step written out, the same float operations in the same order as
    :func:`rk4_reference`, so bit for bit the same state; compiled when
    ``devices.plants._two_link_arm`` is built), the sub-step count of the last ``dt``
    kept, and ``alpha`` evaluated only when asked."""

    __slots__ = (
        "params",
        "max_substep_s",
        "_lumped",
        "_theta",
        "_omega",
        "_tau",
        "_time_s",
        "_split",
    )

    def __init__(
        self,
        params: TwoLinkArmParameters | None = None,
        theta=(0.0, 0.0),
        omega=(0.0, 0.0),
        max_substep_s: float = 2.5e-4,
    ) -> None:
        if not max_substep_s > 0.0:
            raise ValueError("max_substep_s must be > 0")
        self.params = params or TwoLinkArmParameters()
        self.max_substep_s = float(max_substep_s)
        self._lumped = _lumped(self.params)
        self._theta = (float(theta[0]), float(theta[1]))
        self._omega = (float(omega[0]), float(omega[1]))
        self._tau = (0.0, 0.0)
        self._time_s = 0.0
        self._split = (None, None, 1, 0.0)  # (dt, max_substep_s, n, h) of the last step

    def _accel(self, theta, omega, tau):
        return _acceleration(
            self._lumped,
            self.params.friction_nms,
            theta[0],
            theta[1],
            omega[0],
            omega[1],
            tau[0],
            tau[1],
        )

    def substeps(self, dt: float) -> tuple[int, float]:
        """(n, h): the equal RK4 sub-steps of a step of dt (h <= ``max_substep_s``)."""
        n = max(1, math.ceil(dt / self.max_substep_s - 1e-9))
        return n, dt / n

    def step(self, dt: float, tau) -> tuple[float, float]:
        """Advance by dt [s] with the joint torques tau [N*m] held; returns theta."""
        if not dt > 0.0:
            raise ValueError("dt must be > 0")
        t1, t2 = float(tau[0]), float(tau[1])
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise ValueError(f"joint torques must be finite (got {tau!r})")
        return self.advance(dt, t1, t2)

    def advance(self, dt: float, t1: float, t2: float) -> tuple[float, float]:
        """:meth:`step` for a caller whose inputs are checked already: ``dt > 0`` and the
        torques finite floats (a world's drives apply per mille x rating; the
        ``two_link_arm`` world calls this once per SYNC). Returns theta."""
        last_dt, last_max, n, h = self._split
        if dt != last_dt or self.max_substep_s != last_max:
            n, h = self.substeps(dt)
            self._split = (dt, self.max_substep_s, n, h)
        a, b, c2, g1, g2 = self._lumped
        f1, f2 = self.params.friction_nms
        x1, x2 = self._theta
        v1, v2 = self._omega
        x1, x2, v1, v2 = KERNEL.rk4_steps(a, b, c2, g1, g2, f1, f2, x1, x2, v1, v2, t1, t2, n, h)
        self._theta = (x1, x2)
        self._omega = (v1, v2)
        self._tau = (t1, t2)
        self._time_s += dt
        return self._theta

    @property
    def theta(self) -> tuple[float, float]:
        """Joint angles [rad] (theta2 relative to link 1)."""
        return self._theta

    @property
    def omega(self) -> tuple[float, float]:
        """Joint velocities [rad/s]."""
        return self._omega

    @property
    def alpha(self) -> tuple[float, float]:
        """Joint accelerations [rad/s^2] at the current state under the last torque."""
        return self._accel(self._theta, self._omega, self._tau)

    @property
    def time_s(self) -> float:
        return self._time_s

    def energy(self) -> float:
        return energy(self.params, self._theta, self._omega)

    def tip_position(self) -> tuple[float, float]:
        """(x, y) of the tip [m], joint 1 at the origin."""
        p = self.params
        th1, th12 = self._theta[0], self._theta[0] + self._theta[1]
        return (
            p.l1 * math.cos(th1) + p.l2 * math.cos(th12),
            p.l1 * math.sin(th1) + p.l2 * math.sin(th12),
        )


#: the form :meth:`TwoLinkArm.advance` runs: the compiled kernel, or this module's rk4_steps
KERNEL = load_kernel("devices.plants._two_link_arm") or sys.modules[__name__]
