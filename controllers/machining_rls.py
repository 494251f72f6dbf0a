"""Recursive least squares with forgetting for the process parameter D_f (issue 17).

The milling model df/dt = -(K_f/D_f) f + K_f v rearranges to a regression
linear in the one unknown:

    f = D_f * phi,   phi = v - (df/dt) / K_f.

df/dt from a sampled, noisy force is a poor regressor, so both sides go
through the same first-order low-pass F(s) = 1/(tau s + 1) (the relation is
linear, so it holds for the filtered signals): y = F f, phi = F v - (1/K_f)
(f - F f)/tau, the derivative of the filtered force without differencing
noise. The filter is discretised exactly (ZOH, pole exp(-h/tau)).

Scalar RLS with forgetting factor lambda:
    g = P phi / (lambda + phi P phi);  D += g (y - phi D);  P = (P - g phi P) / lambda

``P`` is the covariance output (scaled by the noise variance it is the
estimate's variance); :attr:`DfEstimator.converged` is ``P < threshold``.
Updates happen only in contact (filtered force above ``min_force_n``): out of
contact f = 0 while v > 0 and the regression does not hold. All per-sample
work is scalar float arithmetic in a fixed order.

Defaults: lambda 0.99 (memory ~100 samples = 0.4 s at 250 Hz: tracks a D_f
step in well under a second), tau 10 ms, P_0 = 10, threshold 1e-3
((N s/mm)^2 per N^2 of noise). Units: N, mm/s, N s/mm.
"""

from __future__ import annotations

import math


class DfEstimator:
    def __init__(
        self,
        stiffness_n_per_mm: float,
        dt_s: float = 0.004,
        initial: float = 1.0,
        forgetting: float = 0.99,
        filter_tau_s: float = 0.01,
        p0: float = 10.0,
        threshold: float = 1e-3,
        min_force_n: float = 1.0,
    ):
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.k_f = float(stiffness_n_per_mm)
        self.lam = float(forgetting)
        self.alpha = math.exp(-dt_s / filter_tau_s)
        self.inv_tau_kf = 1.0 / (filter_tau_s * self.k_f)
        self.threshold = float(threshold)
        self.min_force = float(min_force_n)
        self.estimate = float(initial)
        self.p = float(p0)
        self.f_filt = 0.0
        self.v_filt = 0.0

    @property
    def converged(self) -> bool:
        return self.p < self.threshold

    def update(self, force_n: float, velocity_mm_s: float) -> float:
        """One sample: the filtered force and velocity, then (in contact) the RLS step."""
        a = self.alpha
        f_prev = self.f_filt
        self.f_filt = a * f_prev + (1.0 - a) * force_n
        self.v_filt = a * self.v_filt + (1.0 - a) * velocity_mm_s
        if self.f_filt > self.min_force:
            phi = self.v_filt - (force_n - self.f_filt) * self.inv_tau_kf
            p = self.p
            pphi = p * phi
            gain = pphi / (self.lam + phi * pphi)
            self.estimate += gain * (self.f_filt - phi * self.estimate)
            self.p = (p - gain * pphi) / self.lam
        return self.estimate
