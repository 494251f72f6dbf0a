"""Kalman filter for the robot feed-axis states, with a constant input disturbance (issue 17).

Model: the identified innovations form (A, B, C, K, lambda = var(e)) of the
feed axis, augmented with a constant disturbance d on its input (what the
velocity reference really does differs from the model by a constant: the
identified static gain is not exactly the robot's, the robot has friction
offsets), so the estimate's static gain is right (v_hat -> v at steady state
whatever the model's DC gain error):

    s = [x; d],  s_{k+1} = [[A, B], [0, 1]] s_k + [B; 0] u_k + w_k,
    v_k = [C, 0] s_k + e_k,  Q = blockdiag(K K' lambda, q_d),  R = lambda.

(The innovations form's correlation between w and e is dropped: the filter
is slightly suboptimal, not biased.)

:func:`build_filter` makes filterpy's ``KalmanFilter`` with these matrices
(construction, validation, and the naive per-cycle baseline of the bench).
filterpy's generic predict/update costs tens of us per cycle (numpy calls on
4x4 arrays), far over the 25 us budget of the whole controller step, so
:class:`SteadyStateKalman` runs the same filter at its steady state: the
prior covariance P_ss and gain K_ss are obtained by iterating filterpy's own
predict/update until P stops changing, and each cycle is then
x = x_prior + K_ss (y - H x_prior) (update) and x_prior = F x + G u (predict),
written out in scalar floats in a fixed order (compiled straight-line code, no
BLAS). Started from P_ss, filterpy gives the same estimates to rounding
(tests/test_machining_kalman.py bounds the difference).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter


def augmented_matrices(model, disturbance_var: float = 1e-4):
    """(F, G, H, Q, R) of the disturbance-augmented model (module docstring)."""
    n = model.order
    f = np.zeros((n + 1, n + 1))
    f[:n, :n] = model.a
    f[:n, n] = model.b
    f[n, n] = 1.0
    g = np.zeros((n + 1, 1))
    g[:n, 0] = model.b
    h = np.zeros((1, n + 1))
    h[0, :n] = model.c
    q = np.zeros((n + 1, n + 1))
    q[:n, :n] = np.outer(model.k, model.k) * model.noise_var
    q[n, n] = float(disturbance_var)
    r = np.array([[model.noise_var]])
    return f, g, h, q, r


def build_filter(model, disturbance_var: float = 1e-4, p0: float = 10.0) -> KalmanFilter:
    """filterpy's KalmanFilter on the augmented model, x = 0, P = p0 I."""
    f, g, h, q, r = augmented_matrices(model, disturbance_var)
    kf = KalmanFilter(dim_x=f.shape[0], dim_z=1, dim_u=1)
    kf.F, kf.B, kf.H, kf.Q, kf.R = f, g, h, q, r
    kf.x = np.zeros((f.shape[0], 1))
    kf.P = np.eye(f.shape[0]) * p0
    return kf


class SteadyStateKalman:
    """The per-cycle fast path: :meth:`update` then :meth:`predict` each cycle, scalar floats."""

    def __init__(
        self, model, disturbance_var: float = 1e-4, tol: float = 1e-13, max_iter: int = 100000
    ):
        self.model = model
        self.filter = build_filter(model, disturbance_var)
        kf = build_filter(model, disturbance_var)
        z0 = np.zeros((1, 1))
        for _ in range(max_iter):
            before = kf.P.copy()
            kf.update(z0)  # covariance recursion does not depend on the data
            kf.predict(u=np.zeros((1, 1)))
            if np.max(np.abs(kf.P - before)) <= tol * np.max(np.abs(kf.P)):
                break
        else:
            raise RuntimeError("Kalman covariance did not converge")
        self.p_prior = kf.P.copy()
        s = kf.H @ self.p_prior @ kf.H.T + kf.R
        self.gain = (self.p_prior @ kf.H.T / s[0, 0])[:, 0]
        self.dim = kf.F.shape[0]
        self._update, self._predict = _compile(self.gain, kf.H[0], kf.F, kf.B[:, 0])
        self.x = (0.0,) * self.dim

    def update(self, y: float):
        self.x = self._update(self.x, y)
        return self.x

    def predict(self, u: float):
        self.x = self._predict(self.x, u)
        return self.x

    def robot_states(self):
        return self.x[:-1]


def _terms(coeffs, names):
    return (
        " + ".join(f"{float(c)!r} * {n}" for c, n in zip(coeffs, names) if float(c) != 0.0) or "0.0"
    )


def _compile(gain, h, f, g):
    """Straight-line update and predict, the constants compiled in (repr is exact)."""
    n = len(gain)
    names = [f"s{i}" for i in range(n)]
    unpack = ", ".join(names) + ","
    upd = ["def update(x, y):", f"    {unpack} = x", f"    r = y - ({_terms(h, names)})"]
    upd.append(
        "    return (" + ", ".join(f"{names[i]} + {float(gain[i])!r} * r" for i in range(n)) + ",)"
    )
    pre = ["def predict(x, u):", f"    {unpack} = x"]
    rows = []
    for i in range(n):
        term = _terms(f[i], names)
        if float(g[i]) != 0.0:
            term += f" + {float(g[i])!r} * u"
        rows.append(term)
    pre.append("    return (" + ", ".join(rows) + ",)")
    scope: dict = {}
    exec(
        compile("\n".join(upd) + "\n\n" + "\n".join(pre) + "\n", "<machining kalman>", "exec"),
        scope,
    )
    return scope["update"], scope["predict"]
