"""Two-link manipulator control (issue 18): non-interacting (computed-torque) control
with the nominal no-load model, the LQ optimal servo per joint, integrator-hold
anti-windup. Pure: no bus, no I/O; numpy/scipy only at design time.

Non-interacting control
-----------------------
    tau0 = M0(theta) (lambda u - alpha1 theta' - alpha0 theta) + D0(theta, theta') theta' +
    G0(theta)

with the nominal no-load model M0, D0, G0 (`ArmModel`, the same equations as
``devices/plants/two_link_arm.py``; the import rules keep a copy here and
``tests/test_manipulator_control.py`` checks the two agree).  With the model
exact, each joint becomes  theta'' = -alpha1 theta' - alpha0 theta + lambda u,
decoupled.  Table values alpha0 = 100, alpha1 = 14.14, lambda = 100
(omega_n 10 rad/s, zeta 0.707, unit DC gain since lambda = alpha0).  Without the
servo, u is the joint reference itself.

Optimal servo (per joint)
-------------------------
Reference model x_d' = A_d x_d + B_d r, A_d = [0 1; -a0 -a1], B_d = [0; a0]
(a0 = 100, a1 = 14.14), e = theta_d - theta.  Derivative-augmented system
x* = [x', e, x_d'] (x = [theta, theta'] of the joint's design plant), input u',
cost J = integral(Q e^2 + R u'^2), Q = 1e7, R = 1; continuous LQR
(scipy.linalg.solve_continuous_are), u' = -K x*, integrated to the position form

    u = K_b x + K_i integral(e) + K_f x_d,    (K_b, K_i, K_f) = -(K[0:2], K[2], K[3:5]).

Which design plant? (the decision; docs/manipulator.md has the numbers)
  * Reading A, `design_double_integrator`: theta'' = u (alpha = 0, lambda = 1).
    Gives K_b = [-430.9, -29.36], K_i = 3162, K_f = [343.5, 15.37]: the source's
    printed [433, 28.6, 3160, 343, 15.4] within 1 % (28.6 vs 29.36 is 2.6 %
    off; the other four within 0.5 %).  Closed loop -14.68, -7.34 +- 12.71j
    (plus the reference model's -7.07 +- 7.07j).
  * Reading B, `design_table_loop`: the design plant is the loop the servo
    actually drives, theta'' = -alpha1 theta' - alpha0 theta + lambda u with the
    table's alpha0, alpha1, lambda.  K_b = [-91.84, -1.221], K_i = 3162,
    K_f = [91.84, 1.221]; closed loop -68.12, -34.07 +- 59.00j.
  * The printed gains applied to the lambda = 100 loop (what reading A becomes
    if one implements the table's non-interacting law under it): continuous
    poles -2859, -7.57 +- 7.29j; the -2859 rad/s pole is the velocity gain
    lambda * 28.6 = 2874 1/s, which a 1 ms sampled loop cannot carry (discrete
    pole -1.86, unstable; `discrete_closed_loop_poles`), and the commanded
    torque is 100x the source's.
  Decided: reading B is the implemented default.  The source's printed gains are
  the design of reading A and are right only for a loop with alpha = 0,
  lambda = 1 (tau0 = M0 u + D0 theta' + G0), where they reproduce the design's
  poles; the issue's loop keeps alpha0, alpha1, lambda live (the sensitivity
  analysis varies them), and an LQ design is only optimal, and only guaranteed
  stable, for the plant it was computed on.  Both readings are implemented:
  `ManipulatorController` takes any (alpha0, alpha1, lambda) and gains, so
  reading A can be run consistently (alpha0 = alpha1 = 0, lambda = 1) for the
  comparison the issue asks for.

Anti-windup
-----------
`JointServo.update(..., limit_active)`: while ``limit_active`` is true the
integrator is held (K_sw = 0: the error is not integrated).  The host reads the
flag from the drive's statusword bit 11 "internal limit active" of the cycle;
this module never knows the torque limit.

Discretisation (period T, e.g. 1 ms; per-cycle code is scalar Python floats in a
fixed order, no numpy per cycle)
  * reference model: exact zero-order-hold step x_d[k+1] = Phi x_d[k] + Gamma r[k]
    (Phi, Gamma by scipy.linalg.expm once, at construction);
  * integrator: forward rectangle rule, z[k+1] = z[k] + T e[k] (held when
    limit_active), so u[k] uses z[k], the integral of the errors before cycle k:
    no algebraic loop, and the flag of cycle k (about the torque of cycle k-1)
    decides whether e[k] is integrated;
  * derivative: none is taken.  theta' is the drive's measured velocity (0x606C,
    the drive differentiates its encoder); the design's u' and x* exist only in
    the LQ synthesis, the implementation is the position form above.
  `discrete_closed_loop_poles` gives the poles of exactly this discrete loop
  around the ideal decoupled joint held over T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

ALPHA0 = 100.0
ALPHA1 = 14.14
LAMBDA = 100.0
A0 = 100.0
A1 = 14.14
Q_E = 1.0e7
R_U = 1.0
PERIOD_S = 1e-3

PRINTED_GAINS = (433.0, 28.6, 3160.0, 343.0, 15.4)
"""The source's printed |K| = [K_b (2), K_i, K_f (2)] (signs dropped in the print)."""


# --- the nominal model (a copy of devices/plants/two_link_arm.py's equations) -------


@dataclass(frozen=True)
class ArmModel:
    """Nominal arm model for the controller: the same parameters and equations as
    devices.plants.two_link_arm.TwoLinkArmParameters (see its docstring)."""

    m_c1: float = 5.0
    m_c2: float = 5.0
    l_c1: float = 0.5
    l_c2: float = 0.5
    l1: float = 1.0
    l2: float = 1.0
    payload_kg: float = 0.0
    gravity_m_s2: float = 9.81

    def lumped(self) -> tuple[float, float, float, float, float]:
        """(a, b, c2, g1, g2) in the plant's notation."""
        mp = self.payload_kg
        i1 = self.m_c1 * self.l1 * self.l1 / 12.0
        i2 = self.m_c2 * self.l2 * self.l2 / 12.0
        a = i1 + self.m_c1 * self.l_c1 * self.l_c1 + (self.m_c2 + mp) * self.l1 * self.l1
        moment2 = self.m_c2 * self.l_c2 + mp * self.l2
        b = self.l1 * moment2
        c2 = i2 + self.m_c2 * self.l_c2 * self.l_c2 + mp * self.l2 * self.l2
        g1 = self.gravity_m_s2 * (self.m_c1 * self.l_c1 + (self.m_c2 + mp) * self.l1)
        g2 = self.gravity_m_s2 * moment2
        return a, b, c2, g1, g2


def model_terms(lumped, th1: float, th2: float, w1: float, w2: float):
    """(M11, M12, M22, (D w)_1, (D w)_2, G1, G2) of the model at (theta, theta'),
    scalar floats in a fixed order."""
    a, b, c2, g1, g2 = lumped
    bc = b * math.cos(th2)
    h = b * math.sin(th2)
    c12 = g2 * math.cos(th1 + th2)
    return (
        a + c2 + 2.0 * bc,
        c2 + bc,
        c2,
        -h * (2.0 * w1 + w2) * w2,
        h * w1 * w1,
        g1 * math.cos(th1) + c12,
        c12,
    )


def computed_torque(lumped, th1, th2, w1, w2, u1, u2, alpha0=ALPHA0, alpha1=ALPHA1, lam=LAMBDA):
    """The non-interacting law tau0 = M0 (lambda u - alpha1 w - alpha0 theta) + D0 w + G0."""
    m11, m12, m22, d1, d2, g1, g2 = model_terms(lumped, th1, th2, w1, w2)
    v1 = lam * u1 - alpha1 * w1 - alpha0 * th1
    v2 = lam * u2 - alpha1 * w2 - alpha0 * th2
    return (m11 * v1 + m12 * v2 + d1 + g1, m12 * v1 + m22 * v2 + d2 + g2)


# --- the LQ optimal servo design ------------------------------------------------------


@dataclass(frozen=True)
class ServoDesign:
    """Gains of u = K_b [theta, theta'] + K_i integral(e) + K_f x_d, the design plant
    they were computed for and the poles of their closed loop on it."""

    reading: str
    k_b: tuple[float, float]
    k_i: float
    k_f: tuple[float, float]
    alpha0: float
    alpha1: float
    lam: float
    a0: float = A0
    a1: float = A1
    poles: tuple[complex, ...] = field(default=())

    @property
    def gains(self) -> tuple[float, float, float, float, float]:
        return (self.k_b[0], self.k_b[1], self.k_i, self.k_f[0], self.k_f[1])


def augmented_system(alpha0, alpha1, lam, a0=A0, a1=A1):
    """(A*, B*) of x* = [x', e, x_d'] for the joint plant theta'' = -alpha1 theta' -
    alpha0 theta + lambda u and the reference model (a0, a1), r constant."""
    a = np.array([[0.0, 1.0], [-alpha0, -alpha1]])
    ad = np.array([[0.0, 1.0], [-a0, -a1]])
    a_star = np.zeros((5, 5))
    a_star[0:2, 0:2] = a
    a_star[2, 0] = -1.0  # e' = theta_d' - theta'
    a_star[2, 3] = 1.0
    a_star[3:5, 3:5] = ad
    b_star = np.zeros((5, 1))
    b_star[1, 0] = lam
    return a_star, b_star


def lq_servo(alpha0, alpha1, lam, a0=A0, a1=A1, q=Q_E, r=R_U, reading="custom") -> ServoDesign:
    """The LQ optimal servo for the design plant (alpha0, alpha1, lam)."""
    a_star, b_star = augmented_system(alpha0, alpha1, lam, a0, a1)
    q_star = np.zeros((5, 5))
    q_star[2, 2] = q
    p = scipy.linalg.solve_continuous_are(a_star, b_star, q_star, np.array([[r]]))
    k = (b_star.T @ p / r).ravel()
    poles = np.linalg.eigvals(a_star - b_star @ k[None, :])
    return ServoDesign(
        reading,
        (-float(k[0]), -float(k[1])),
        -float(k[2]),
        (-float(k[3]), -float(k[4])),
        float(alpha0),
        float(alpha1),
        float(lam),
        float(a0),
        float(a1),
        _sorted(poles),
    )


def design_double_integrator(q=Q_E, r=R_U) -> ServoDesign:
    """Reading A: the design plant is theta'' = u (alpha = 0, lambda = 1); reproduces
    the source's printed gains.  Right for the loop tau0 = M0 u + D0 theta' + G0."""
    return lq_servo(0.0, 0.0, 1.0, q=q, r=r, reading="A: theta''=u")


def design_table_loop(alpha0=ALPHA0, alpha1=ALPHA1, lam=LAMBDA, q=Q_E, r=R_U) -> ServoDesign:
    """Reading B (the implemented default): the design plant is the non-interacting loop
    with the table's alpha0, alpha1, lambda."""
    return lq_servo(alpha0, alpha1, lam, q=q, r=r, reading="B: table loop")


def printed_design() -> ServoDesign:
    """The source's printed gains with reading A's signs, as a design for theta'' = u."""
    k = PRINTED_GAINS
    bare = ServoDesign("printed", (-k[0], -k[1]), k[2], (k[3], k[4]), 0.0, 0.0, 1.0)
    return ServoDesign(
        bare.reading, bare.k_b, bare.k_i, bare.k_f, 0.0, 0.0, 1.0, poles=closed_loop_poles(bare)
    )


def _closed_loop_matrix(gains, alpha0, alpha1, lam, a0, a1):
    """Continuous closed loop of one joint, state [theta, theta', z, theta_d, theta_d'],
    input r: (A_cl, B_cl)."""
    kb0, kb1, ki, kf0, kf1 = gains
    a = np.zeros((5, 5))
    a[0, 1] = 1.0
    a[1, :] = [-alpha0 + lam * kb0, -alpha1 + lam * kb1, lam * ki, lam * kf0, lam * kf1]
    a[2, 0] = -1.0
    a[2, 3] = 1.0
    a[3, 4] = 1.0
    a[4, 3:5] = [-a0, -a1]
    b = np.zeros((5, 1))
    b[4, 0] = a0
    return a, b


def closed_loop_poles(
    design: ServoDesign, alpha0=None, alpha1=None, lam=None
) -> tuple[complex, ...]:
    """Poles of design's gains applied to the joint loop (alpha0, alpha1, lam) (default:
    the loop it was designed for); includes the reference model's two poles."""
    alpha0 = design.alpha0 if alpha0 is None else alpha0
    alpha1 = design.alpha1 if alpha1 is None else alpha1
    lam = design.lam if lam is None else lam
    a, _ = _closed_loop_matrix(design.gains, alpha0, alpha1, lam, design.a0, design.a1)
    return _sorted(np.linalg.eigvals(a))


def discrete_closed_loop_poles(
    design: ServoDesign, period_s=PERIOD_S, alpha0=None, alpha1=None, lam=None
) -> tuple[complex, ...]:
    """z-plane poles of the sampled loop as `JointServo` implements it: the decoupled
    joint theta'' = -alpha1 theta' - alpha0 theta + lambda u with u held over the period
    (exact ZOH), u[k] = K_b x[k] + K_i z[k] + K_f x_d[k], z[k+1] = z[k] + T e[k],
    the reference model stepped exactly.  Stable iff every |pole| < 1."""
    alpha0 = design.alpha0 if alpha0 is None else alpha0
    alpha1 = design.alpha1 if alpha1 is None else alpha1
    lam = design.lam if lam is None else lam
    t = float(period_s)
    ap = np.array([[0.0, 1.0], [-alpha0, -alpha1]])
    bp = np.array([[0.0], [lam]])
    phi_p, gam_p = _zoh(ap, bp, t)
    ad = np.array([[0.0, 1.0], [-design.a0, -design.a1]])
    phi_d, _ = _zoh(ad, np.array([[0.0], [design.a0]]), t)
    kb0, kb1, ki, kf0, kf1 = design.gains
    k = np.array([[kb0, kb1, ki, kf0, kf1]])
    a = np.zeros((5, 5))
    a[0:2, :] = np.hstack([phi_p, np.zeros((2, 3))]) + gam_p @ k
    a[2, :] = [-t, 0.0, 1.0, t, 0.0]
    a[3:5, 3:5] = phi_d
    return _sorted(np.linalg.eigvals(a))


def _zoh(a, b, t):
    n, m = a.shape[0], b.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    e = scipy.linalg.expm(aug * t)
    return e[:n, :n], e[:n, n:]


def _sorted(poles) -> tuple[complex, ...]:
    return tuple(
        complex(round(p.real, 12), round(p.imag, 12))
        for p in sorted(np.asarray(poles, dtype=complex), key=lambda z: (z.real, z.imag))
    )


# --- per-cycle code --------------------------------------------------------------------


class JointServo:
    """One joint's optimal servo at period T: the reference model, the error integrator
    with hold (anti-windup), and u (see module docstring for the discretisation)."""

    __slots__ = (
        "k_b0",
        "k_b1",
        "k_i",
        "k_f0",
        "k_f1",
        "period_s",
        "_phi",
        "_gam",
        "integral",
        "theta_d",
        "omega_d",
        "held_cycles",
        "last_error",
    )

    def __init__(self, design: ServoDesign, period_s: float = PERIOD_S) -> None:
        if not period_s > 0.0:
            raise ValueError("period_s must be > 0")
        self.k_b0, self.k_b1, self.k_i, self.k_f0, self.k_f1 = (float(g) for g in design.gains)
        self.period_s = float(period_s)
        ad = np.array([[0.0, 1.0], [-design.a0, -design.a1]])
        phi, gam = _zoh(ad, np.array([[0.0], [design.a0]]), self.period_s)
        self._phi = tuple(float(v) for v in phi.ravel())
        self._gam = (float(gam[0, 0]), float(gam[1, 0]))
        self.reset()

    def reset(self, theta_d: float = 0.0) -> None:
        """Integrator to 0, the reference model at rest at theta_d."""
        self.integral = 0.0
        self.theta_d = float(theta_d)
        self.omega_d = 0.0
        self.held_cycles = 0
        self.last_error = 0.0

    def update(self, theta: float, omega: float, reference: float, limit_active: bool) -> float:
        """u of this cycle from the joint's measured angle and velocity, the reference r
        and the drive's "internal limit active" flag; then advances the states."""
        e = self.theta_d - theta
        u = (
            self.k_b0 * theta
            + self.k_b1 * omega
            + self.k_i * self.integral
            + self.k_f0 * self.theta_d
            + self.k_f1 * self.omega_d
        )
        if limit_active:
            self.held_cycles += 1
        else:
            self.integral = self.integral + self.period_s * e
        p00, p01, p10, p11 = self._phi
        xd, wd = self.theta_d, self.omega_d
        self.theta_d = p00 * xd + p01 * wd + self._gam[0] * reference
        self.omega_d = p10 * xd + p11 * wd + self._gam[1] * reference
        self.last_error = e
        return u

    def advance_reference(self, reference: float) -> None:
        """The reference model's step alone (what ``update`` does to theta_d, omega_d,
        the same floats): a host that only needs theta_d steps it so, without the servo."""
        p00, p01, p10, p11 = self._phi
        xd, wd = self.theta_d, self.omega_d
        self.theta_d = p00 * xd + p01 * wd + self._gam[0] * reference
        self.omega_d = p10 * xd + p11 * wd + self._gam[1] * reference


class ManipulatorController:
    """Non-interacting control with the nominal no-load model, with (or without, servo
    None) the optimal servo per joint.  `update` is the per-cycle call: scalar floats."""

    def __init__(
        self,
        model: ArmModel | None = None,
        design: ServoDesign | None = None,
        period_s: float = PERIOD_S,
        alpha0: float | None = None,
        alpha1: float | None = None,
        lam: float | None = None,
        servo: bool = True,
    ) -> None:
        self.model = model or ArmModel()
        self.design = design or design_table_loop()
        self.alpha0 = float(self.design.alpha0 if alpha0 is None else alpha0)
        self.alpha1 = float(self.design.alpha1 if alpha1 is None else alpha1)
        self.lam = float(self.design.lam if lam is None else lam)
        self.servo_on = bool(servo)
        self.period_s = float(period_s)
        self._lumped = self.model.lumped()
        self.joints = (JointServo(self.design, period_s), JointServo(self.design, period_s))
        self.last_u = (0.0, 0.0)

    def reset(self, theta=(0.0, 0.0)) -> None:
        """The arm at rest at ``theta``: each reference model at rest there, and each
        integrator preset so that u holds the decoupled joint still (lambda u = alpha0
        theta; the position form's bumpless start, 0 at theta = 0): a start away from
        zero is no step for the servo."""
        for joint, th in zip(self.joints, theta):
            joint.reset(th)
            th = float(th)
            if joint.k_i:
                hold = self.alpha0 * th / self.lam
                joint.integral = (hold - (joint.k_b0 + joint.k_f0) * th) / joint.k_i

    def update(self, theta, omega, reference, limit_active=(False, False)) -> tuple[float, float]:
        """Joint torques tau0 [N*m] from measured theta, theta' (2 each), the references
        (2, rad) and the drives' limit flags (2 booleans)."""
        if self.servo_on:
            u1 = self.joints[0].update(theta[0], omega[0], reference[0], bool(limit_active[0]))
            u2 = self.joints[1].update(theta[1], omega[1], reference[1], bool(limit_active[1]))
        else:
            u1, u2 = float(reference[0]), float(reference[1])
        self.last_u = (u1, u2)
        return computed_torque(
            self._lumped,
            theta[0],
            theta[1],
            omega[0],
            omega[1],
            u1,
            u2,
            self.alpha0,
            self.alpha1,
            self.lam,
        )
