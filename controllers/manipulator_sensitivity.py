"""Parameter sensitivity of the two-link manipulator's closed loop (issue 18). Pure,
offline analysis (numpy/scipy; nothing here runs per cycle).

What is under sensitivity (decided): the real arm (the model of
``devices/plants/two_link_arm.py``, repeated in `controllers.manipulator.ArmModel`)
driven by the continuous-time counterpart of `ManipulatorController`: the
non-interacting law with the *nominal* no-load model (M0, D0, G0 at the nominal
masses and lengths, never perturbed) and the optimal servo with its gains fixed
at the nominal design.  The parameters

    p = (m_c1, m_c2, l_c1, l_c2, alpha0, alpha1, lambda)

are perturbed where they physically live: the masses and centre-of-mass
distances in the plant only (a model mismatch the controller does not know
about; a mass change scales that rod's inertia m l^2/12 with it, a l_c change
moves the centre of mass and keeps the rod inertia), alpha0, alpha1, lambda in
the controller's non-interacting law only (the servo gains stay those designed
for the nominal loop).  With all parameters nominal the model is exact and the
loop is the design loop.

State x = [theta1, theta2, theta1', theta2', z1, z2, theta_d1, theta_d1',
theta_d2, theta_d2'] (z = integral of e = theta_d - theta, the reference models'
states).  The forward sensitivity equations

    Z' = (df/dx) Z + df/dp,   Z(0) = 0   (Z = dx/dp, 10 x 7)

are integrated together with x (scipy solve_ivp, DOP853, rtol 1e-9,
atol 1e-11).  df/dx and df/dp are central finite differences of f, step
h_i = 1e-6 max(1, |x_i|) for states and 1e-6 |p_j| for parameters: the
truncation error is O(h^2) ~ 1e-12 relative and the rounding error
~ eps |f| / h ~ 1e-10 relative, far below what the analysis reports.

The reported figure per joint j and parameter p_k is

    S_jk = max_t |Z_{theta_j, p_k}(t)| * |dp_k| / |theta_s|,   dp_k = 5 % of p_k,

the linear prediction of the largest deviation of joint j caused by a 5 %
change of p_k, normalised by the step size theta_s (the commanded joint-1
step, 1.0 rad, for both joints: joint 2's own reference is 0 in the source's
step, so its own steady state cannot normalise).  `finite_difference_check`
re-simulates the loop at p_k +- 5 % (14 runs) and compares.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from controllers.manipulator import (
    ALPHA0,
    ALPHA1,
    LAMBDA,
    ArmModel,
    ServoDesign,
    computed_torque,
    design_table_loop,
    model_terms,
)

PARAMETERS = ("m_c1", "m_c2", "l_c1", "l_c2", "alpha0", "alpha1", "lambda")
NOMINAL = (5.0, 5.0, 0.5, 0.5, ALPHA0, ALPHA1, LAMBDA)
VARIATION = 0.05
N_STATES = 10
RTOL = 1e-9
ATOL = 1e-11


_NOMINAL_MODEL = ArmModel()
_LUMPED_CACHE: dict = {}


def _lumped_of(model: ArmModel):
    lumped = _LUMPED_CACHE.get(model)
    if lumped is None:
        lumped = _LUMPED_CACHE[model] = model.lumped()
    return lumped


def _plant_lumped(nominal: ArmModel, m_c1, m_c2, l_c1, l_c2):
    """ArmModel(...).lumped() of the plant at perturbed masses and l_c (inline: hot)."""
    l1, l2, mp, g = nominal.l1, nominal.l2, nominal.payload_kg, nominal.gravity_m_s2
    a = m_c1 * l1 * l1 / 12.0 + m_c1 * l_c1 * l_c1 + (m_c2 + mp) * l1 * l1
    moment2 = m_c2 * l_c2 + mp * l2
    c2 = m_c2 * l2 * l2 / 12.0 + m_c2 * l_c2 * l_c2 + mp * l2 * l2
    return (a, l1 * moment2, c2, g * (m_c1 * l_c1 + (m_c2 + mp) * l1), g * moment2)


def closed_loop_rhs(
    x,
    p,
    design: ServoDesign,
    reference=(1.0, 0.0),
    servo: bool = True,
    nominal: ArmModel | None = None,
) -> np.ndarray:
    """f(x, p) of the closed loop described in the module docstring."""
    nominal = nominal or _NOMINAL_MODEL
    th1, th2, w1, w2, z1, z2, xd1, wd1, xd2, wd2 = x.tolist() if hasattr(x, "tolist") else x
    m_c1, m_c2, l_c1, l_c2, alpha0, alpha1, lam = p.tolist() if hasattr(p, "tolist") else p
    plant = _plant_lumped(nominal, m_c1, m_c2, l_c1, l_c2)
    kb0, kb1, ki, kf0, kf1 = design.gains
    if servo:
        u1 = kb0 * th1 + kb1 * w1 + ki * z1 + kf0 * xd1 + kf1 * wd1
        u2 = kb0 * th2 + kb1 * w2 + ki * z2 + kf0 * xd2 + kf1 * wd2
    else:
        u1, u2 = float(reference[0]), float(reference[1])
    tau1, tau2 = computed_torque(_lumped_of(nominal), th1, th2, w1, w2, u1, u2, alpha0, alpha1, lam)
    m11, m12, m22, d1, d2, g1, g2 = model_terms(plant, th1, th2, w1, w2)
    r1, r2 = tau1 - d1 - g1, tau2 - d2 - g2
    det = m11 * m22 - m12 * m12
    acc1, acc2 = (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det
    a0, a1 = design.a0, design.a1
    return np.array(
        [
            w1,
            w2,
            acc1,
            acc2,
            xd1 - th1,
            xd2 - th2,
            wd1,
            -a0 * xd1 - a1 * wd1 + a0 * reference[0],
            wd2,
            -a0 * xd2 - a1 * wd2 + a0 * reference[1],
        ]
    )


def initial_state(theta0=(0.0, 0.0)) -> np.ndarray:
    """At rest at theta0, the reference models at rest there too, integrators 0."""
    x = np.zeros(N_STATES)
    x[0], x[1] = theta0
    x[6], x[8] = theta0
    return x


def jacobians(x, p, rhs) -> tuple[np.ndarray, np.ndarray]:
    """(df/dx, df/dp) by central differences (steps in the module docstring)."""
    x = np.asarray(x, dtype=float)
    p = np.asarray(p, dtype=float)
    jx = np.empty((x.size, x.size))
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(x[i]))
        up, dn = x.copy(), x.copy()
        up[i] += h
        dn[i] -= h
        jx[:, i] = (rhs(up, p) - rhs(dn, p)) / (2.0 * h)
    jp = np.empty((x.size, p.size))
    for k in range(p.size):
        h = 1e-6 * abs(p[k]) if p[k] != 0.0 else 1e-6
        up, dn = p.copy(), p.copy()
        up[k] += h
        dn[k] -= h
        jp[:, k] = (rhs(x, up) - rhs(x, dn)) / (2.0 * h)
    return jx, jp


@dataclass(frozen=True)
class SensitivityResult:
    t: np.ndarray  # (n,)
    x: np.ndarray  # (n, 10) nominal trajectory
    z: np.ndarray  # (n, 10, 7) dx/dp
    parameters: tuple[float, ...]
    theta_s: float

    def deviation(self) -> np.ndarray:
        """(n, 2, 7): linear prediction of the joint deviations for dp = 5 % of p."""
        dp = VARIATION * np.abs(np.asarray(self.parameters))
        return self.z[:, 0:2, :] * dp[None, None, :]

    def maxima(self) -> np.ndarray:
        """(2, 7): S_jk = max_t |Z_jk| |dp_k| / |theta_s| per joint and parameter."""
        return np.abs(self.deviation()).max(axis=0) / abs(self.theta_s)

    def table(self) -> dict[str, dict[str, float]]:
        s = self.maxima()
        return {
            f"joint{j + 1}": {name: float(s[j, k]) for k, name in enumerate(PARAMETERS)}
            for j in range(2)
        }


def _rhs_factory(design, reference, servo, nominal):
    return lambda x, p: closed_loop_rhs(x, p, design, reference, servo, nominal)


def sensitivity(
    design: ServoDesign | None = None,
    reference=(1.0, 0.0),
    servo: bool = True,
    parameters=NOMINAL,
    duration_s: float = 3.0,
    dt_s: float = 1e-3,
    nominal: ArmModel | None = None,
) -> SensitivityResult:
    """Integrate x and Z along the step from rest at 0 to `reference`."""
    design = design or design_table_loop()
    rhs = _rhs_factory(design, reference, servo, nominal)
    p = np.asarray(parameters, dtype=float)
    n, m = N_STATES, p.size

    def augmented(_t, y):
        x = y[:n]
        zmat = y[n:].reshape(n, m)
        jx, jp = jacobians(x, p, rhs)
        return np.concatenate([rhs(x, p), (jx @ zmat + jp).ravel()])

    t_eval = np.arange(0.0, duration_s + 0.5 * dt_s, dt_s)
    y0 = np.concatenate([initial_state(), np.zeros(n * m)])
    sol = solve_ivp(
        augmented, (0.0, t_eval[-1]), y0, method="DOP853", t_eval=t_eval, rtol=RTOL, atol=ATOL
    )
    if not sol.success:
        raise RuntimeError(f"sensitivity integration failed: {sol.message}")
    y = sol.y.T
    theta_s = float(reference[0]) if reference[0] != 0.0 else float(max(abs(v) for v in reference))
    return SensitivityResult(sol.t, y[:, :n], y[:, n:].reshape(-1, n, m), tuple(p), theta_s)


def simulate(
    design: ServoDesign | None = None,
    reference=(1.0, 0.0),
    servo: bool = True,
    parameters=NOMINAL,
    duration_s: float = 3.0,
    dt_s: float = 1e-3,
    nominal: ArmModel | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) of the closed loop at the given parameters (solve_ivp, as `sensitivity`)."""
    design = design or design_table_loop()
    rhs = _rhs_factory(design, reference, servo, nominal)
    p = np.asarray(parameters, dtype=float)
    t_eval = np.arange(0.0, duration_s + 0.5 * dt_s, dt_s)
    sol = solve_ivp(
        lambda _t, x: rhs(x, p),
        (0.0, t_eval[-1]),
        initial_state(),
        method="DOP853",
        t_eval=t_eval,
        rtol=RTOL,
        atol=ATOL,
    )
    if not sol.success:
        raise RuntimeError(f"simulation failed: {sol.message}")
    return sol.t, sol.y.T


def finite_difference_check(
    result: SensitivityResult,
    design: ServoDesign | None = None,
    reference=(1.0, 0.0),
    servo: bool = True,
    duration_s: float = 3.0,
    dt_s: float = 1e-3,
    nominal: ArmModel | None = None,
) -> np.ndarray:
    """(2, 7): max_t |(theta(p_k + dp_k) - theta(p_k - dp_k)) / 2| / |theta_s| from 14
    re-simulations at +-5 %, to set against `result.maxima()`."""
    p0 = np.asarray(result.parameters, dtype=float)
    out = np.empty((2, p0.size))
    for k in range(p0.size):
        runs = []
        for sign in (1.0, -1.0):
            p = p0.copy()
            p[k] += sign * VARIATION * abs(p0[k])
            runs.append(simulate(design, reference, servo, p, duration_s, dt_s, nominal)[1])
        half = 0.5 * (runs[0][:, 0:2] - runs[1][:, 0:2])
        out[:, k] = np.abs(half).max(axis=0) / abs(result.theta_s)
    return out


def format_table(maxima: np.ndarray) -> str:
    lines = ["joint  " + "  ".join(f"{name:>9}" for name in PARAMETERS)]
    for j in range(2):
        lines.append(
            f"  {j + 1}    " + "  ".join(f"{maxima[j, k]:9.3e}" for k in range(len(PARAMETERS)))
        )
    return "\n".join(lines)


if __name__ == "__main__":  # python -m controllers.manipulator_sensitivity
    import sys

    servo = "--no-servo" not in sys.argv
    both = "--both-joints" in sys.argv
    reference = (1.0, 1.0) if both else (1.0, 0.0)
    result = sensitivity(reference=reference, servo=servo)
    print(f"servo={servo} reference={reference} (normalised maxima, dp = 5 %):")
    print(format_table(result.maxima()))
    if "--check" in sys.argv:
        print("finite-difference re-simulation (+-5 %, central):")
        print(format_table(finite_difference_check(result, reference=reference, servo=servo)))
