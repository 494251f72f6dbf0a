"""The augmented LQ force controller (issue 17).

Model (host cycle h): the robot's identified innovations form gives
x_{k+1} = A x_k + B u_k, v_k = C x_k (u = v_r); the milling process
df/dt = -(K_f/D_f) f + K_f v, with v held over the cycle, gives
f_{k+1} = phi f_k + (1 - phi) D_f C x_k, phi = exp(-h K_f / D_f). With the
integral of the force error x_i{k+1} = x_i + h (f_r - f_k) the design state is
z = [x; f; x_i] (n + 2) and

    v_r = -L_e z + l_r f_r,

L_e the discrete LQ gain of the cost sum z' Q z + R u^2. l_r is the
feed-forward that holds f = f_r with x_i = 0 on the model (the integral only
takes up model error): l_r = (1 + L_x x_ss/v_ss + L_f D_f) / D_f per N, from
the steady state v_ss = f_r / D_f, x_ss = (I - A)^-1 B u_ss.

Weights (the source gives none; Bryson's rule on the force loop):
Q = diag(0, .., 0 (robot states: their cost is the force they make),
q_f = 1/(1 N)^2 (``force_weight`` 1), q_i = 1/(0.1 N s)^2 (``integral_weight``
100)), R = r_0 D_f^2 with r_0 = 1/(20 mm/s)^2 = 0.0025 (``input_weight``): the
feed-rate change is weighted by the force it makes at steady state (D_f v_r),
so the design is the same in force terms whatever D_f is: the re-designed
loop keeps its slowest pole at 10 1/s (tau 0.1 s) and a minimum damping of
0.41-0.49 (the robot's own 9 Hz mode, which Q leaves alone) for D_f from 0.4 to
2, while the gain designed for D_f = 1 and left there gives 4.5 1/s at
D_f = 0.4 (slow) and 18.9 1/s at 2 (tests/test_machining_force_lq.py).

Re-design: :class:`ForceLQ` re-solves the Riccati equation when the D_f it
designed for and the current estimate differ by more than ``redesign_ratio``
(default 10 %, relative: above the estimate's noise at f_r/K_f of the source's
cases, below the D_f steps). The solution is a fixed-order Riccati iteration
(:func:`riccati_fixed_order`) in Python floats, warm-started from the last P:
the same bits on every CPU (LAPACK's ``solve_discrete_are`` is used only to
check it, in tests), a few ms per re-design (bench/bench_machining.py).
"""

from __future__ import annotations

import math

import numpy as np


def augmented_model(a, b, c, stiffness_n_per_mm: float, damping: float, dt_s: float):
    """(A_z, B_z) of z = [x; f; x_i] (module docstring), numpy arrays."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    phi = math.exp(-dt_s * stiffness_n_per_mm / damping)
    az = np.zeros((n + 2, n + 2))
    az[:n, :n] = a
    az[n, :n] = (1.0 - phi) * damping * np.asarray(c, dtype=float)
    az[n, n] = phi
    az[n + 1, n] = -dt_s
    az[n + 1, n + 1] = 1.0
    bz = np.zeros(n + 2)
    bz[:n] = np.asarray(b, dtype=float)
    return az, bz


def riccati_fixed_order(a, b, q_diag, r: float, p0=None, tol: float = 1e-10, max_iter: int = 20000):
    """Single-input discrete Riccati equation by iteration in a fixed order:
    P <- Q + A'PA - (A'PB)(B'PA) / (R + B'PB), to a relative change below ``tol``.
    Returns (P as a list of rows, L as a list, iterations). Plain floats (lists)."""
    a = [[float(v) for v in row] for row in np.asarray(a)]
    b = [float(v) for v in np.asarray(b)]
    n = len(b)
    q = [float(v) for v in q_diag]
    p = (
        [[q[i] if i == j else 0.0 for j in range(n)] for i in range(n)]
        if p0 is None
        else [[float(v) for v in row] for row in p0]
    )
    cols = range(n)
    for it in range(1, max_iter + 1):
        pa = [[sum_fixed(p[i][m] * a[m][j] for m in cols) for j in cols] for i in cols]
        pb = [sum_fixed(p[i][m] * b[m] for m in cols) for i in cols]
        bpb = sum_fixed(b[i] * pb[i] for i in cols)
        bpa = [sum_fixed(b[m] * pa[m][j] for m in cols) for j in cols]  # (B'PA)_j
        denom = r + bpb
        new = [[0.0] * n for _ in cols]
        change = 0.0
        scale = 0.0
        for i in cols:
            for j in cols:
                apa = sum_fixed(a[m][i] * pa[m][j] for m in cols)
                value = apa - bpa[i] * bpa[j] / denom + (q[i] if i == j else 0.0)
                new[i][j] = value
                change = max(change, abs(value - p[i][j]))
                scale = max(scale, abs(value))
        p = new
        if change <= tol * scale:
            break
    pa = [[sum_fixed(p[i][m] * a[m][j] for m in cols) for j in cols] for i in cols]
    pb = [sum_fixed(p[i][m] * b[m] for m in cols) for i in cols]
    denom = r + sum_fixed(b[i] * pb[i] for i in cols)
    gain = [sum_fixed(b[m] * pa[m][j] for m in cols) / denom for j in cols]
    return p, gain, it


def sum_fixed(terms) -> float:
    total = 0.0
    for t in terms:
        total += t
    return total


class ForceLQ:
    """L_e and l_r for the current D_f; :meth:`design` re-solves when D_f moved enough."""

    def __init__(
        self,
        model,
        stiffness_n_per_mm: float,
        damping: float,
        force_weight: float = 1.0,
        integral_weight: float = 100.0,
        input_weight: float = 0.0025,
        redesign_ratio: float = 0.10,
    ):
        self.model = model
        self.k_f = float(stiffness_n_per_mm)
        self.dt = float(model.dt_s)
        n = model.order
        self.q_diag = [0.0] * n + [float(force_weight), float(integral_weight)]
        self.r0 = float(input_weight)
        self.redesign_ratio = float(redesign_ratio)
        self.p = None
        self.designs = 0
        self.design(damping, force=True)

    def design(self, damping: float, force: bool = False) -> bool:
        """Re-solve for ``damping`` if it differs from the designed-for value by more
        than ``redesign_ratio`` (or ``force``); True if it did."""
        if not force and abs(damping - self.damping) <= self.redesign_ratio * self.damping:
            return False
        m = self.model
        az, bz = augmented_model(m.a, m.b, m.c, self.k_f, damping, self.dt)
        self.r = self.r0 * damping * damping
        self.p, gain, self.iterations = riccati_fixed_order(az, bz, self.q_diag, self.r, self.p)
        self.damping = float(damping)
        self.gain = tuple(gain)
        self.feedforward = self._feedforward()
        self.designs += 1
        return True

    def _feedforward(self) -> float:
        """l_r per N of f_r: at f = f_r, v = f_r / D_f, x_i = 0 (plain floats, fixed order)."""
        m = self.model
        n = m.order
        # x_ss for u = 1: (I - A) x = B, with the static gain g = C x_ss
        a = [[(1.0 if i == j else 0.0) - float(m.a[i][j]) for j in range(n)] for i in range(n)]
        x = _solve(a, [float(v) for v in m.b])
        g = sum_fixed(float(m.c[i]) * x[i] for i in range(n))
        u_per_n = 1.0 / (self.damping * g)  # reference that makes v = f/D_f
        lx = sum_fixed(self.gain[i] * x[i] * u_per_n for i in range(n))
        return u_per_n + lx + self.gain[n]

    def control(self, x_hat, force_n: float, integral: float, reference_n: float) -> float:
        g = self.gain
        u = self.feedforward * reference_n
        for i, xi in enumerate(x_hat):
            u -= g[i] * xi
        n = len(x_hat)
        return u - g[n] * force_n - g[n + 1] * integral


def _solve(a, b):
    """Gaussian elimination with partial pivoting, fixed order (small systems)."""
    n = len(b)
    m = [row[:] + [b[i]] for i, row in enumerate(a)]
    for col in range(n):
        piv = max(range(col, n), key=lambda r: abs(m[r][col]))
        m[col], m[piv] = m[piv], m[col]
        for r in range(col + 1, n):
            f = m[r][col] / m[col][col]
            m[r] = [x - f * y for x, y in zip(m[r], m[col])]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        x[i] = (m[i][n] - sum_fixed(m[i][j] * x[j] for j in range(i + 1, n))) / m[i][i]
    return x
