"""Fault-tolerant force/torque sensing from redundant channels: calibration, fault isolation,
compensation.

Follows the fault-tolerant 6-axis force/torque source: a rigid shell-shaped
end-effector rests on three point contacts, each a 3-axis force sensor (m = 3,
n = 9 channels).  The external wrench Gamma = [F^e; M^e] applied at the origin
P^o and the channel forces F^d are related by

    Gamma = T F^d,        T  (p x n),   p = 6 wrench components, n = 9 channels
    F^d   = T^inv Gamma,  T^inv (n x p) (what the device actually does)

so a fault-free F^d lies in the p-dimensional range of T^inv, and its n - p
(= 3) other directions are redundancy.

Sign convention (chosen here): a channel force is the force the body exerts
ON sensor i, along the sensor's axes, which are the world axes.  The supports
push back with -F_i, so equilibrium of the body gives F^e = sum_i F_i and
M^e = sum_i (P_i - P^o) x F_i.  (The source's F^e + sum F_i^s = 0 takes F^s
as the force on the body, F^s = -F; its M^e + sum F_i^s x (P_i^s - P^o) = 0
then needs F^s = +F, since a x b = -b x a: as printed the two mix
conventions.  Calibration absorbs any sign, so only ``contact_matrix``
depends on this choice.)  ``contact_matrix`` builds that textbook T.  The
device's T^inv is not the textbook pinv(T): support stiffnesses decide how a
load shares out over the redundant supports (a stiffness-weighted inverse
W T^T (T W T^T)^-1), and preload and mounting shift it further; that is why
the relation is calibrated, never taken from the drawing.

Steps (source numbering where it has one):

* calibration: n_loads >= p known wrenches Gamma_a (p x N) with their
  readings F_a^d (n x N): T^inv = F_a^d Gamma_a^+ (least squares);
  T = (T^inv)^+, so T T^inv = I; Q = I - T^inv T, the orthogonal projector
  onto the complement of range(T^inv).  Channels are assumed tared (zero
  offset removed).  Load sets that are rank deficient or ill-conditioned are
  refused (``CalibrationError``): they leave T^inv undetermined in some
  direction, and faults along it undetectable.
* residual F^f = Q F^d; a fault f on channel j (F^d = F + f e_j) gives
  F^f = f q_j (q_j = column j of Q), so the detection statistic
  |F^f . q_j| / |q_j| = |f| |q_j| picks the channel (argmax) and, above a
  threshold set from fault-free data (the source: the largest value seen
  there), flags it.
* compensation, eq. (12): the source writes F_j^c = F_j^d - (F^f . q_j)/|q_j|.
  That subtracts f |q_j|, not f: since 0 < |q_j| < 1 for every channel that
  carries load, it leaves the fraction 1 - |q_j| of the fault in the
  estimate (Q_jj averages (n - p)/n = 1/3, so about 40 % on average; 7 % to
  80 % per channel in the tests' arrangement).  The exact least-squares size
  is f = (F^f . q_j) / |q_j|^2 (= / Q_jj for a projector); the compensated
  wrench is then the least-squares fit to the other n - 1 channels.
  ``normalisation="exact"`` (default) uses it; "source" keeps the paper's for
  comparison.  Then Gamma_hat = T F^c.

Beyond the source: a subset test for up to ``max_faults`` simultaneous faults
(generalised likelihood ratio under white noise: for each channel set S the
least-squares f_S = argmin |F^f - Q_S f| and the energy it leaves; the smallest
|S| whose best set leaves noise-sized energy and that a larger set does not
explain significantly better wins; ambiguity is reported when the runner-up
explains the data almost as well), a detection latency / false-alarm report,
and an isolability report per arrangement.

What the isolability report shows for three 3-axis contacts: the residual
space is the 3-dimensional space of internal (squeeze) forces, which lie in
the plane of the three contacts and sum to zero.  Hence (i) a sensor axis
normal to the contact plane is not monitored at all (q_j = 0: with three
contacts at one height the vertical channels are unchecked); (ii) the three
channels of one sensor, and the three channels along one axis, have coplanar
q columns, so a pair of faults within such a triple cannot be told from the
other two pairs of it, at any fault size; (iii) any two pair planes in a
3-dimensional space share a line, so even separable pairs are ambiguous for
the fault ratios whose residual falls near such a line (flagged, not hidden).

The same code serves the planar variant (three 2-axis sensors on a planar
body: Gamma = [F_x, F_y, M_theta], T 3 x 6, Q 6 x 6); nothing assumes 6 or 9.

Units: newtons for forces and channels, metres for positions, newton-metres
for moments; energies are in N^2 (squared channel-force units).  Only numpy
is used.  ``calibrate`` and ``FaultTolerantEstimator.__init__`` do all the
linear algebra; ``FaultTolerantEstimator.step`` is a few small matrix-vector
products per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from controllers._fixed_order import dot, matvec

__all__ = [
    "CalibrationError",
    "Calibration",
    "Estimate",
    "FaultTolerantEstimator",
    "ReferenceFaultTolerantEstimator",
    "calibrate",
    "calibration_from_t_inv",
    "channel_matrix",
    "contact_matrix",
    "contact_matrix_planar",
    "detection_report",
    "energy_threshold",
    "isolability",
    "noise_threshold",
    "residual_energies",
    "single_channel_statistics",
]

NORMALISATIONS = ("exact", "source")


class CalibrationError(ValueError):
    """The calibration loads cannot determine T^inv (rank deficient or ill-conditioned)."""


# ---------------------------------------------------------------------------
# geometry: the textbook T


def channel_matrix(points_m, directions, origin_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """T (6 x n) of single-axis channels: channel k reads the force along ``directions[k]`` at
    ``points_m[k]``.

    Column k is [d_k; (P_k - P^o) x d_k]: the wrench about ``origin_m`` of a
    unit force exerted by the body on the sensor along d_k.  For arrangements
    that ``contact_matrix`` does not cover (tilted or 1-axis sensors).
    """
    points = np.asarray(points_m, dtype=float)
    dirs = np.asarray(directions, dtype=float)
    origin = np.asarray(origin_m, dtype=float)
    if (
        points.ndim != 2
        or points.shape[1] != 3
        or dirs.shape != points.shape
        or origin.shape != (3,)
    ):
        raise ValueError(
            "points_m and directions must be (n, 3) and origin_m (3,), "
            f"got {points.shape}, {dirs.shape}, {origin.shape}"
        )
    return np.vstack([dirs.T, np.cross(points - origin, dirs).T])


def contact_matrix(points_m, origin_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Textbook T (6 x 3m) of m 3-axis sensors with world-aligned axes at ``points_m`` (m x 3).

    Channels are ordered contact-major: [F_1x, F_1y, F_1z, F_2x, ...], each the
    force the body exerts on that sensor; the result maps them to the external
    wrench [F_x, F_y, F_z, M_x, M_y, M_z] about ``origin_m``.
    """
    points = np.asarray(points_m, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points_m must be (m, 3), got {points.shape}")
    m = points.shape[0]
    return channel_matrix(np.repeat(points, 3, axis=0), np.tile(np.eye(3), (m, 1)), origin_m)


def contact_matrix_planar(points_xy_m, origin_xy_m=(0.0, 0.0)) -> np.ndarray:
    """Textbook T (3 x 2m) of m 2-axis sensors on a planar body.

    Maps the channels [F_1x, F_1y, F_2x, ...] to [F_x, F_y, M_theta], same sign
    convention as ``contact_matrix``; M_theta = sum (x_i f_iy - y_i f_ix) about
    ``origin_xy_m``.
    """
    points = np.asarray(points_xy_m, dtype=float)
    origin = np.asarray(origin_xy_m, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or origin.shape != (2,):
        raise ValueError(
            f"points_xy_m must be (m, 2) and origin_xy_m (2,), got {points.shape}, {origin.shape}"
        )
    r = points - origin
    m = points.shape[0]
    t = np.zeros((3, 2 * m))
    t[0, 0::2] = 1.0
    t[1, 1::2] = 1.0
    t[2, 0::2] = -r[:, 1]
    t[2, 1::2] = r[:, 0]
    return t


# ---------------------------------------------------------------------------
# calibration


@dataclass(frozen=True)
class Calibration:
    """Calibrated channel model: F^d = t_inv Gamma, Gamma = t F^d, residual = q F^d.

    ``condition_number`` is that of the calibration loads with each wrench
    component scaled to unit RMS (so it does not depend on N vs N m units);
    callers should report it.  ``loads`` is the number of calibration loads.
    """

    t_inv: np.ndarray
    t: np.ndarray
    q: np.ndarray
    condition_number: float
    loads: int

    @property
    def n_channels(self) -> int:
        return self.t_inv.shape[0]

    @property
    def n_wrench(self) -> int:
        return self.t_inv.shape[1]

    @property
    def redundancy(self) -> int:
        """n - p: the number of residual directions (faults beyond n - p - 1 cannot be isolated)."""
        return self.n_channels - self.n_wrench


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def calibration_from_t_inv(t_inv, *, condition_number: float = 1.0, loads: int = 0) -> Calibration:
    """Calibration of a known T^inv (n x p, rank p): T = pinv, Q = I - T^inv T computed from its
    SVD.

    Q is built as I - U U^T (U: left singular vectors of T^inv), so it is
    symmetric and idempotent to rounding.
    """
    t_inv = np.asarray(t_inv, dtype=float)
    if t_inv.ndim != 2 or t_inv.shape[0] < t_inv.shape[1]:
        raise CalibrationError(f"T^inv must be n x p with n >= p channels, got shape {t_inv.shape}")
    n, p = t_inv.shape
    u, s, vt = np.linalg.svd(t_inv, full_matrices=False)
    rank = int(np.sum(s > s[0] * max(n, p) * np.finfo(float).eps)) if s[0] > 0 else 0
    if rank < p:
        raise CalibrationError(
            f"channel response has rank {rank} < {p} wrench components: some load direction moves "
            "no channel"
        )
    t = (vt.T / s) @ u.T
    q = np.eye(n) - u @ u.T
    q = 0.5 * (q + q.T)
    return Calibration(_frozen(t_inv), _frozen(t), _frozen(q), float(condition_number), int(loads))


def calibrate(channel_forces, wrenches, *, max_condition: float = 1e6) -> Calibration:
    """Least-squares T^inv = F_a^d Gamma_a^+ from N >= p known loads; refuses loads that cannot
    determine it.

    ``channel_forces`` is n x N (tared readings), ``wrenches`` p x N (the
    applied loads).  Raises ``CalibrationError`` naming the rank when the
    loads are linearly dependent (or a wrench component is never loaded), and
    the condition number when it exceeds ``max_condition``: such a T^inv is
    fitted to noise in some direction, and faults along it go unseen.
    """
    fa = np.asarray(channel_forces, dtype=float)
    ga = np.asarray(wrenches, dtype=float)
    if fa.ndim != 2 or ga.ndim != 2 or fa.shape[1] != ga.shape[1]:
        raise ValueError(
            f"channel_forces (n x N) and wrenches (p x N) need one N, got {fa.shape}, {ga.shape}"
        )
    p, n_loads = ga.shape
    if n_loads < p:
        raise CalibrationError(
            f"{n_loads} loads cannot determine {p} wrench components: rank {n_loads} < {p}"
        )
    rms = np.sqrt(np.mean(ga * ga, axis=1))
    never = np.flatnonzero(rms == 0.0)
    if never.size:
        raise CalibrationError(
            f"wrench components {never.tolist()} are never loaded: load matrix rank "
            f"{p - never.size} < {p} "
            f"at most (condition number inf)"
        )
    scaled = ga / rms[:, None]
    s = np.linalg.svd(scaled, compute_uv=False)
    rank = int(np.sum(s > s[0] * max(scaled.shape) * np.finfo(float).eps))
    if rank < p:
        raise CalibrationError(
            f"calibration loads are linearly dependent: rank {rank} < {p} wrench components "
            "(condition number inf)"
        )
    condition = float(s[0] / s[-1])
    if condition > max_condition:
        raise CalibrationError(
            f"calibration loads are ill-conditioned: condition number {condition:.3g} > "
            "max_condition "
            f"{max_condition:.3g} (rank {rank} only numerically)"
        )
    # T^inv^T solves Gamma_a^T X = F_a^T in least squares: X = (Gamma_a^+)^T F_a^T.
    t_inv_t, *_ = np.linalg.lstsq(ga.T, fa.T, rcond=None)
    return calibration_from_t_inv(t_inv_t.T, condition_number=condition, loads=n_loads)


# ---------------------------------------------------------------------------
# noise thresholds (batch, from fault-free data)


def _column_norms(q: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(q * q, axis=0))


def single_channel_statistics(calibration: Calibration, channel_forces) -> np.ndarray:
    """|F^f . q_j| / |q_j| per channel (n x N) for samples ``channel_forces`` (n x N or n,)."""
    fd = np.asarray(channel_forces, dtype=float)
    q = calibration.q
    norms = _column_norms(q)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(norms > 0.0, 1.0 / norms, 0.0)
    g = q.T @ (q @ fd)
    return np.abs(g) * (inv if fd.ndim == 1 else inv[:, None])


def residual_energies(calibration: Calibration, channel_forces) -> np.ndarray:
    """|Q F^d|^2 per sample (N,) in N^2: the energy no wrench can explain."""
    ff = calibration.q @ np.asarray(channel_forces, dtype=float)
    return np.sum(ff * ff, axis=0)


def noise_threshold(calibration: Calibration, fault_free_samples, *, margin: float = 1.0) -> float:
    """The source's rule: largest single-channel statistic over fault-free samples (n x N), x
    ``margin`` (N)."""
    return float(np.max(single_channel_statistics(calibration, fault_free_samples)) * margin)


def energy_threshold(calibration: Calibration, fault_free_samples, *, margin: float = 1.0) -> float:
    """Largest residual energy |Q F^d|^2 over fault-free samples (n x N), times ``margin`` (N^2).

    Fitting the true fault set leaves only the noise part of the residual,
    projected further, so its energy is at most the fault-free one: this bound
    accepts the true set whenever noise is as in the calibration data.  The
    margin multiplies an energy; use margin**2 to match an amplitude margin.
    """
    return float(np.max(residual_energies(calibration, fault_free_samples)) * margin)


# ---------------------------------------------------------------------------
# per-sample estimator


@dataclass
class Estimate:
    """One sample's result.

    ``wrench``: T F^c (compensated); ``raw_wrench``: T F^d (none);
    ``faulty``: channels judged faulty (() if none), ``fault_sizes`` their
    estimated additive errors (N); ``statistic``: max_j |F^f.q_j|/|q_j| (N);
    ``residual_energy``: |Q F^c|^2 left after compensation (N^2);
    ``ambiguous``: the runner-up set of the same size, ``alternative``,
    explains the residual within ``ambiguity_energy`` as well (the faulty
    channels are not isolable at this noise: the wrench is then only as good
    as the guess); ``unexplained``: the chosen set leaves more than the
    energy threshold (more faults than modelled, or not a channel fault;
    never set without an energy threshold).
    """

    wrench: np.ndarray
    raw_wrench: np.ndarray
    faulty: tuple[int, ...]
    fault_sizes: tuple[float, ...]
    statistic: float
    residual_energy: float
    ambiguous: bool
    alternative: tuple[int, ...] = ()
    unexplained: bool = False


class FaultTolerantEstimator:
    """Per-sample wrench estimate with isolation and compensation of up to ``max_faults`` faulty
    channels.

    ``threshold`` (N) is the single-channel statistic limit (``noise_threshold``).
    With ``max_faults`` = 1 this is the source's method: flag the channel of
    largest statistic above ``threshold``, remove its estimated fault.

    With ``max_faults`` >= 2, ``energy_threshold`` (N^2, ``energy_threshold()``)
    is required.  The sample is fault-free when the statistic is within
    ``threshold`` and |F^f|^2 within ``energy_threshold``.  Otherwise the
    size k = 1, 2, ... is the smallest whose best set S leaves
    |F^f - Q_S f_S|^2 <= energy_threshold and which the best set of size
    k + 1 does not explain better by more than ``ambiguity_energy`` (a nested
    likelihood-ratio test; for k = 0 it is the statistic test, since the best
    single channel explains statistic^2).  Without that second condition a
    pair fault whose residual happens to lie near one column is taken for a
    single fault with confidence.  If no size up to ``max_faults`` passes,
    the best ``max_faults`` set is used and ``unexplained`` is set.

    ``normalisation`` selects the single-channel correction: "exact"
    (f = F^f.q_j/|q_j|^2, the least-squares size) or "source"
    (F^f.q_j/|q_j|, eq. (12)); sets of two or more are always least squares.
    ``ambiguity_energy`` (N^2, default threshold**2: the most energy noise
    put along one column in the fault-free data) is how much better the
    chosen set must explain the residual than its runner-up of the same size
    for ``ambiguous`` to stay False.

    No filtering: each step uses its own sample only, so a fault is caught on
    the first sample on which it is large enough.  Needs n - p >=
    max_faults + 1 (with n - p columns every set explains any residual).
    """

    def __init__(
        self,
        calibration: Calibration,
        *,
        threshold: float,
        max_faults: int = 1,
        normalisation: str = "exact",
        energy_threshold: float | None = None,
        ambiguity_energy: float | None = None,
    ) -> None:
        if normalisation not in NORMALISATIONS:
            raise ValueError(
                f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}"
            )
        if not threshold > 0.0:
            raise ValueError(f"threshold must be > 0 N, got {threshold!r}")
        if max_faults < 1:
            raise ValueError(f"max_faults must be >= 1, got {max_faults}")
        if calibration.redundancy < max_faults + 1:
            raise ValueError(
                f"{calibration.n_channels} channels for {calibration.n_wrench} wrench components "
                "give "
                f"{calibration.redundancy} redundant directions: at most "
                f"{calibration.redundancy - 1} "
                f"faults can be isolated, max_faults={max_faults}"
            )
        if max_faults >= 2 and energy_threshold is None:
            raise ValueError("max_faults >= 2 needs energy_threshold (see energy_threshold())")
        if energy_threshold is not None and not energy_threshold > 0.0:
            raise ValueError(f"energy_threshold must be > 0 N^2, got {energy_threshold!r}")
        self.calibration = calibration
        self.threshold = float(threshold)
        self.max_faults = int(max_faults)
        self.normalisation = normalisation
        self.energy_threshold = None if energy_threshold is None else float(energy_threshold)
        self.ambiguity_energy = (
            self.threshold**2 if ambiguity_energy is None else float(ambiguity_energy)
        )

        q = np.array(calibration.q, dtype=float)
        n = q.shape[0]
        self._n = n
        self._q = q
        self._qt = np.ascontiguousarray(q.T)
        self._t = np.array(calibration.t, dtype=float)
        # the per-sample products in a fixed order (no BLAS: the same estimate on every CPU)
        self._project, self._project_t = matvec(q), matvec(q.T)
        self._wrench = matvec(self._t)
        qq = np.sum(q * q, axis=0)  # |q_j|^2 (= Q_jj for a projector)
        usable = qq > 1e-12 * max(float(qq.max()), 1e-300)
        self._qq_inv = np.where(usable, 1.0 / np.where(usable, qq, 1.0), 0.0)
        self._qnorm_inv = np.sqrt(self._qq_inv)
        # single-channel size in each eq. (12) form, per unit of this estimator's size
        qnorm = np.sqrt(np.where(usable, qq, 0.0))
        self._size_in_form = {
            "exact": np.ones(n) if normalisation == "exact" else self._qnorm_inv,
            "source": qnorm if normalisation == "exact" else np.ones(n),
        }
        # Sets of size 2..max_faults: index arrays and the pseudo-inverse of each Gram Q_S^T Q_S.
        gram = q.T @ q
        self._sets: list[tuple[np.ndarray, np.ndarray]] = []
        for k in range(2, self.max_faults + 1):
            idx = np.array(list(combinations(range(n), k)), dtype=np.intp)
            grams = gram[idx[:, :, None], idx[:, None, :]]
            pinvs = np.linalg.pinv(grams, rcond=1e-10, hermitian=True)
            self._sets.append((idx, np.ascontiguousarray(pinvs)))
        # the same numbers as plain floats, for the per-sample form of step()
        self._qnorm_inv_list = self._qnorm_inv.tolist()
        self._size_list = (self._qq_inv if normalisation == "exact" else self._qnorm_inv).tolist()
        self._size_in_form_lists = {form: v.tolist() for form, v in self._size_in_form.items()}
        self._columns = self._qt.tolist()  # q_j, j = 0..n-1
        self._set_lists = [
            [
                (tuple(cols), [tuple(row) for row in pinv])
                for cols, pinv in zip(idx.tolist(), pinvs.tolist())
            ]
            for idx, pinvs in self._sets
        ]

    def _channel_list(self, channel_forces) -> list[float]:
        """The sample as a list of floats, its length checked."""
        if type(channel_forces) is list and len(channel_forces) == self._n:
            return channel_forces
        fd = np.asarray(channel_forces, dtype=float)
        if fd.shape != (self._n,):
            raise ValueError(f"channel_forces must have shape ({self._n},), got {fd.shape}")
        return fd.tolist()

    def _fit_sets(self, k: int, g, e0: float):
        """Least-squares fit of every k-set (k >= 2), in plain floats: (index sets, sizes,
        remaining energies, best, runner-up), lists (``ReferenceFaultTolerantEstimator._level``
        does the same sums in the same order on arrays). Only the energies are computed
        for every set; the sizes for the best one and the runner-up."""
        sets = self._set_lists[k - 2]
        if k == 2:  # the pairs, written out
            remaining = [
                e0 - (g[a] * (p00 * g[a] + p01 * g[b]) + g[b] * (p10 * g[a] + p11 * g[b]))
                for (a, b), ((p00, p01), (p10, p11)) in sets
            ]
        else:
            remaining = [e0 - self._fitted(cols, pinv, g)[1] for cols, pinv in sets]
        best_left = min(remaining)
        best = remaining.index(best_left)
        runner, runner_left = best, math.inf  # the first smallest of the others
        for i, left in enumerate(remaining):
            if left < runner_left and i != best:
                runner, runner_left = i, left
        sizes = {i: self._fitted(*sets[i], g)[0] for i in (best, runner)}
        return [cols for cols, _ in sets], sizes, remaining, best, runner

    @staticmethod
    def _fitted(cols, pinv, g) -> tuple[list[float], float]:
        """One set's least-squares sizes pinv (g_S) and the energy they explain, g_S . sizes,
        each sum from its first term on."""
        gs = [g[c] for c in cols]
        g0, rest = gs[0], gs[1:]
        sizes = []
        for row in pinv:
            acc = row[0] * g0
            for p_ij, g_j in zip(row[1:], rest):
                acc += p_ij * g_j
            sizes.append(acc)
        fitted = g0 * sizes[0]
        for g_j, f_j in zip(rest, sizes[1:]):
            fitted += g_j * f_j
        return sizes, fitted

    def wrench_in_form(self, channel_forces, estimate: Estimate, normalisation: str) -> np.ndarray:
        """The wrench ``estimate`` (this estimator's result for ``channel_forces``) would have
        had with the other eq. (12) form: what an estimator built with ``normalisation``
        returns for the same sample, to rounding (the detection and the choice of channels
        do not depend on the form; only a single channel's size does, by |q_j|).

        For reports that set the two forms side by side on one run: a 6 x n product
        instead of a second ``step``.
        """
        if normalisation not in NORMALISATIONS:
            raise ValueError(
                f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}"
            )
        if len(estimate.faulty) != 1 or normalisation == self.normalisation:
            return estimate.wrench  # none, or a least-squares set: the same in both forms
        j = estimate.faulty[0]
        fc = list(self._channel_list(channel_forces))
        fc[j] -= estimate.fault_sizes[0] * self._size_in_form_lists[normalisation][j]
        return np.array(self._wrench(fc))

    def step(self, channel_forces) -> Estimate:
        """Estimate the wrench from one sample of the n channel forces (N).

        In plain floats with the fixed-order products (no arrays until the Estimate):
        :class:`ReferenceFaultTolerantEstimator` is the same method on numpy arrays, and
        the two agree bit for bit (``tests/test_ft_fast_vs_reference.py``)."""
        fd = self._channel_list(channel_forces)
        ff = self._project(fd)
        g = self._project_t(ff)  # F^f . q_j for every j
        stat_all = [abs(v) * s for v, s in zip(g, self._qnorm_inv_list)]
        statistic = max(stat_all)
        j = stat_all.index(statistic)
        e0 = dot(ff, ff)
        raw = np.array(self._wrench(fd))
        ethr = self.energy_threshold
        if statistic <= self.threshold and (self.max_faults == 1 or e0 <= ethr):
            return Estimate(raw, raw, (), (), statistic, e0, False)

        # Smallest set size whose best set leaves noise-sized energy and that one
        # more channel would not explain significantly better (nested GLR test;
        # for size 0 that test is statistic <= threshold).  The best single
        # channel is j: it explains statistic^2.
        left = e0 - statistic * statistic
        k, level = 1, None
        while k < self.max_faults:
            larger = self._fit_sets(k + 1, g, e0)
            larger_left = larger[2][larger[3]]
            if left <= ethr and left - larger_left <= self.ambiguity_energy:
                break
            k, level, left = k + 1, larger, larger_left

        fc = list(fd)
        if level is None:  # one channel
            explained = [v * v for v in stat_all]
            explained[j] = -1.0
            runner = explained.index(max(explained))
            size = g[j] * self._size_list[j]
            fc[j] -= size
            r = [a - size * b for a, b in zip(ff, self._columns[j])]
            energy = dot(r, r)
            return Estimate(
                np.array(self._wrench(fc)),
                raw,
                (j,),
                (size,),
                statistic,
                energy,
                statistic * statistic - explained[runner] <= self.ambiguity_energy,
                (runner,),
                ethr is not None and energy > ethr,
            )

        sets, sizes, remaining, best, runner = level
        chosen, f_s = sets[best], sizes[best]
        for c, size in zip(chosen, f_s):
            fc[c] -= size
        columns = self._columns
        explained = [v * f_s[0] for v in columns[chosen[0]]]
        for c, size in zip(chosen[1:], f_s[1:]):
            explained = [e + v * size for e, v in zip(explained, columns[c])]
        r = [a - e for a, e in zip(ff, explained)]
        energy = dot(r, r)
        return Estimate(
            np.array(self._wrench(fc)),
            raw,
            chosen,
            tuple(f_s),
            statistic,
            energy,
            remaining[runner] - remaining[best] <= self.ambiguity_energy,
            sets[runner],
            energy > ethr,
        )


class ReferenceFaultTolerantEstimator(FaultTolerantEstimator):
    """:meth:`FaultTolerantEstimator.step` on numpy arrays (the form before the plain-float
    one): the reference the fast step is compared with, bit for bit."""

    def _level(self, k: int, g: np.ndarray, e0: float):
        """Least-squares fit of every k-set (k >= 2): (index sets, sizes, remaining energies, best,
        runner-up)."""
        idx, pinvs = self._sets[k - 2]
        gs = g[idx]  # (M, k): F^f . q_j over each set
        # sizes = pinvs @ gs and the fitted energy gs . sizes, per set, summed over j in order
        sizes = np.empty(gs.shape)
        for i in range(k):
            acc = pinvs[:, i, 0] * gs[:, 0]
            for j in range(1, k):
                acc += pinvs[:, i, j] * gs[:, j]
            sizes[:, i] = acc
        fitted = gs[:, 0] * sizes[:, 0]
        for j in range(1, k):
            fitted += gs[:, j] * sizes[:, j]
        remaining = e0 - fitted
        best = int(np.argmin(remaining))
        best_left = remaining[best]
        remaining[best] = np.inf
        runner = int(np.argmin(remaining))
        remaining[best] = best_left
        return idx, sizes, remaining, best, runner

    def wrench_in_form(self, channel_forces, estimate: Estimate, normalisation: str) -> np.ndarray:
        if normalisation not in NORMALISATIONS:
            raise ValueError(
                f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}"
            )
        if len(estimate.faulty) != 1 or normalisation == self.normalisation:
            return estimate.wrench  # none, or a least-squares set: the same in both forms
        j = estimate.faulty[0]
        fc = np.asarray(channel_forces, dtype=float).copy()
        fc[j] -= estimate.fault_sizes[0] * float(self._size_in_form[normalisation][j])
        return np.array(self._wrench(fc.tolist()))

    def step(self, channel_forces) -> Estimate:
        fd = np.asarray(channel_forces, dtype=float)
        if fd.shape != (self._n,):
            raise ValueError(f"channel_forces must have shape ({self._n},), got {fd.shape}")
        ff_tuple = self._project(fd.tolist())
        ff = np.array(ff_tuple)
        g = np.array(self._project_t(ff_tuple))  # F^f . q_j for every j
        stat_all = np.abs(g) * self._qnorm_inv
        j = int(np.argmax(stat_all))
        statistic = float(stat_all[j])
        e0 = dot(ff_tuple, ff_tuple)
        raw = np.array(self._wrench(fd.tolist()))
        ethr = self.energy_threshold
        if statistic <= self.threshold and (self.max_faults == 1 or e0 <= ethr):
            return Estimate(raw, raw, (), (), statistic, e0, False)

        # Smallest set size whose best set leaves noise-sized energy and that one
        # more channel would not explain significantly better (nested GLR test;
        # for size 0 that test is statistic <= threshold).  The best single
        # channel is j: it explains statistic^2.
        left = e0 - statistic * statistic
        k, level = 1, None
        while k < self.max_faults:
            larger = self._level(k + 1, g, e0)
            larger_left = larger[2][larger[3]]
            if left <= ethr and left - larger_left <= self.ambiguity_energy:
                break
            k, level, left = k + 1, larger, larger_left

        if level is None:  # one channel
            explained = stat_all * stat_all
            explained[j] = -1.0
            runner = int(np.argmax(explained))
            size = float(
                g[j] * (self._qq_inv[j] if self.normalisation == "exact" else self._qnorm_inv[j])
            )
            fc = fd.copy()
            fc[j] -= size
            r = (ff - size * self._qt[j]).tolist()
            energy = dot(r, r)
            ambiguous = bool(statistic * statistic - explained[runner] <= self.ambiguity_energy)
            unexplained = ethr is not None and energy > ethr
            return Estimate(
                np.array(self._wrench(fc.tolist())),
                raw,
                (j,),
                (size,),
                statistic,
                energy,
                ambiguous,
                (runner,),
                unexplained,
            )

        idx, sizes, remaining, best, runner = level
        chosen = idx[best]
        f_s = sizes[best]
        fc = fd.copy()
        fc[chosen] -= f_s
        explained = self._q[:, chosen[0]] * f_s[0]
        for c, size in zip(chosen[1:], f_s[1:]):
            explained += self._q[:, c] * size
        r = (ff - explained).tolist()
        energy = dot(r, r)
        return Estimate(
            np.array(self._wrench(fc.tolist())),
            raw,
            tuple(chosen.tolist()),
            tuple(f_s.tolist()),
            statistic,
            energy,
            bool(remaining[runner] - remaining[best] <= self.ambiguity_energy),
            tuple(idx[runner].tolist()),
            energy > ethr,
        )


# ---------------------------------------------------------------------------
# reports


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a boolean array (stop exclusive)."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2])]


def detection_report(fault_active, flagged) -> dict:
    """Detection latency per fault window, misses and false alarms of per-sample flags.

    A window is a run of ``fault_active``; its latency is the index of the
    first flag at or after its onset, within the window, minus the onset (0 =
    caught on the first faulty sample); a window without a flag is missed
    (latency None).  Flags outside every window are false alarms, counted as
    samples and as events (runs).  ``coverage`` is the flagged fraction of
    each window (a gain fault is invisible while its channel carries no load).
    """
    active = np.asarray(fault_active, dtype=bool)
    flags = np.asarray(flagged, dtype=bool)
    if active.shape != flags.shape or active.ndim != 1:
        raise ValueError(
            f"fault_active and flagged must be equal-length 1-D, got {active.shape}, {flags.shape}"
        )
    windows = _runs(active)
    latency: list[int | None] = []
    coverage: list[float] = []
    for start, stop in windows:
        hits = np.flatnonzero(flags[start:stop])
        latency.append(int(hits[0]) if hits.size else None)
        coverage.append(float(hits.size / (stop - start)))
    false_flags = flags & ~active
    return {
        "windows": windows,
        "latency_samples": latency,
        "coverage": coverage,
        "first_sample_detections": sum(1 for lat in latency if lat == 0),
        "missed_windows": sum(1 for lat in latency if lat is None),
        "false_alarms": int(np.count_nonzero(false_flags)),
        "false_alarm_events": len(_runs(false_flags)),
    }


def isolability(
    calibration: Calibration,
    *,
    cos_limit: float = 0.95,
    threshold: float | None = None,
    dependence_tol: float = 1e-2,
) -> dict:
    """How well an arrangement separates channel faults, from Q alone.

    Returns a dict:

    * ``cos``: n x n |cos| between columns q_j, q_k (1 on the diagonal);
    * ``confusable_pairs``: (j, k, cos) with j < k and cos > ``cos_limit``: a
      fault on j may be taken for k (a single fault cannot be located
      between them);
    * ``pair_condition``: {(j, k): condition number of [q_j/|q_j|, q_k/|q_k|]}
      (normalised columns, since fault sizes are free; inf when parallel):
      near-singular pairs cannot be sized apart;
    * ``pair_plane_overlap``: {(j, k): max over other pairs S' of the cosine
      of the largest principal angle between span(q_j, q_k) and span(Q_S')}:
      1 when another pair spans the same plane, so a fault pair (j, k) is
      explained exactly as well by S' (inseparable at any size); the nearer
      1, the larger the faults must be to be told apart;
    * ``dependent_triples``: channel triples whose unit columns span only a
      plane (smallest singular value <= ``dependence_tol``, which leaves room
      for calibration noise); every pair of such a triple has overlap ~1.
      With three 3-axis sensors these are structural: the three channels of
      one sensor (the internal forces at one contact lie in a plane) and the
      three channels of one axis (internal forces sum to zero);
    * ``separable_pairs``: pairs with cos <= ``cos_limit`` and overlap <=
      ``cos_limit`` (what max_faults=2 can isolate, up to the fault ratios
      whose residual falls near the line a plane shares with another);
    * ``column_norms``: |q_j|; ``undetectable_channels``: channels with
      |q_j| ~ 0 (no redundancy covers them);
    * ``min_detectable_fault_n``: threshold / |q_j| per channel (a fault f on
      j gives statistic |f| |q_j|), when ``threshold`` (N) is given;
    * ``min_isolable_fault_n``: the single fault on j that the best other
      channel k explains less well by threshold^2 (the estimator's default
      ambiguity energy): f^2 |q_j|^2 (1 - cos_jk^2) = threshold^2, so
      threshold / (|q_j| sqrt(1 - max_k cos_jk^2)); inf when confusable
      with an exactly parallel column.
    """
    q = np.asarray(calibration.q, dtype=float)
    n = q.shape[0]
    norms = _column_norms(q)
    usable = norms > 1e-9 * max(float(norms.max()), 1e-300)
    unit = np.where(usable, q / np.where(usable, norms, 1.0), 0.0)
    cos = np.abs(unit.T @ unit)
    np.fill_diagonal(cos, 1.0)
    pairs = list(combinations(range(n), 2))
    confusable = [(j, k, float(cos[j, k])) for j, k in pairs if cos[j, k] > cos_limit]

    rank_tol = 1e-9
    pair_condition: dict[tuple[int, int], float] = {}
    planes: dict[tuple[int, int], np.ndarray] = {}
    for pair in pairs:
        u, s, _ = np.linalg.svd(unit[:, pair], full_matrices=False)
        pair_condition[pair] = (
            float(s[0] / s[1]) if s[1] > rank_tol * max(s[0], 1e-300) else float("inf")
        )
        if np.isfinite(pair_condition[pair]):  # a plane to compare; parallel columns span none
            planes[pair] = u
    pair_plane_overlap: dict[tuple[int, int], float] = {}
    for pair in pairs:
        if pair not in planes:
            pair_plane_overlap[pair] = 1.0
            continue
        worst = 0.0
        for other, basis in planes.items():
            if other != pair:
                worst = max(
                    worst, float(np.linalg.svd(planes[pair].T @ basis, compute_uv=False)[-1])
                )
        pair_plane_overlap[pair] = min(worst, 1.0)
    dependent = []
    if calibration.redundancy >= 3:
        for triple in combinations(np.flatnonzero(usable).tolist(), 3):
            s = np.linalg.svd(unit[:, triple], compute_uv=False)
            if s[-1] <= dependence_tol:
                dependent.append(tuple(int(c) for c in triple))
    separable = [
        pair
        for pair in pairs
        if usable[pair[0]]
        and usable[pair[1]]
        and cos[pair] <= cos_limit
        and pair_plane_overlap[pair] <= cos_limit
    ]
    report = {
        "cos": cos,
        "confusable_pairs": confusable,
        "pair_condition": pair_condition,
        "pair_plane_overlap": pair_plane_overlap,
        "dependent_triples": dependent,
        "separable_pairs": separable,
        "column_norms": norms,
        "undetectable_channels": [int(j) for j in np.flatnonzero(~usable)],
    }
    if threshold is not None:
        detectable = np.where(usable, threshold / np.where(usable, norms, 1.0), np.inf)
        others = cos - np.eye(n)
        sine = np.sqrt(np.clip(1.0 - np.max(others * others, axis=1), 0.0, 1.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            isolable = np.where(sine > 1e-12, detectable / sine, np.inf)
        report["min_detectable_fault_n"] = detectable
        report["min_isolable_fault_n"] = isolable
    return report
