"""A JR3 6-axis force/torque sensor head, as a plant: wrench in, decoupled counts out.

What one sample does (the device calls :meth:`Jr3Sensor.sample` once per
125 us, the head's 8 kHz rate, on the device clock's grid):

  1. mounting offset: the head reads the true wrench plus a constant
     ``offset_wrench`` (tool weight, preload; what zeroing the offsets removes);
  2. counts: per axis ``16384 * wrench / full_scale`` (N, N.m);
  3. the head's strain-gauge bridges are cross-coupled: ``raw = H . counts +
     noise``, with ``H`` = :data:`DEFAULT_COUPLING` unless given (force/moment
     coupling Fx<->My, Fy<->Mx of a few per cent, as a real head has) and white
     Gaussian noise of ``noise_counts`` RMS per raw channel (one standard normal
     per channel per sample from the numpy Generator, drawn even when the noise
     is 0, so the stream does not depend on it);
  4. the head's words are 16-bit: ``raw`` is rounded and saturated at
     -32768..32767, so a load beyond about twice the full scale clips (and,
     through the decoupling, a clipped word shows as spurious load on the
     coupled axes, as on a real head);
  5. decoupling: ``decoupled = D . raw`` with ``D`` the calibration matrix of
     the sensor's EEPROM (the bridge reads it at initialisation and does this
     product). ``D`` defaults to ``(I + e P) . H^-1`` with ``e`` =
     ``decoupling_error`` and ``P`` all ones off the diagonal: with e = 0 the
     decoupled counts are the true counts (plus noise and the 1-count
     quantisation of raw); each count of any other axis leaks ``e`` counts
     into every axis otherwise (cross-talk).

``filters`` holds what the JR3 DSP would offer on a DSP receiver board
(telemetry only): filter 0 = the decoupled data, filters 1..6 a cascade of
first-order low-passes, filter 1 at 1/16 of the sample rate and each next at
1/4 of the previous one: 500, 125, 31.25, 7.813, 1.953, 0.4883 Hz at 8 kHz,
each section ``y += a (u - y)``, ``a = 1 - exp(-2 pi fc dt)``, all updated at
the sample rate and fed by the previous section's output (the real DSP
updates its slower filters at decimated rates; the cut-offs are the same).
The Mbed bridge never streams these: it streams its own EMA of the decoupled
data minus its offsets (``devices.jr3.bridge``).

Units: N, N.m, s, JR3 counts (16384 = one full scale). numpy only.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from devices.plants._fixed_order import matvec

FULL_SCALE_COUNTS = 16384.0
COUNTS_MIN, COUNTS_MAX = -32768.0, 32767.0
SAMPLE_RATE_HZ = 8000.0
N_FILTERS = 7

DEFAULT_FULL_SCALES = (200.0, 200.0, 400.0, 20.0, 20.0, 20.0)
"""Fx, Fy, Fz [N], Mx, My, Mz [N.m]."""

DEFAULT_NOISE_COUNTS = 2.0
"""White noise per raw channel, counts RMS (about 0.01 % of full scale)."""


def _default_coupling() -> np.ndarray:
    h = np.eye(6)
    h[0, 4], h[4, 0] = 0.06, 0.04  # Fx <-> My
    h[1, 3], h[3, 1] = -0.06, -0.04  # Fy <-> Mx
    h[0, 1], h[1, 0] = 0.02, 0.02  # Fx <-> Fy
    h[2, 5], h[5, 2] = 0.01, 0.01  # Fz <-> Mz
    return h


DEFAULT_COUPLING = _default_coupling()
"""raw = H . counts: the head's cross-coupling (well conditioned, a few per cent)."""


def filter_cutoffs_hz(sample_rate_hz: float = SAMPLE_RATE_HZ) -> tuple[float, ...]:
    """Cut-offs of the JR3 DSP filters 1..6: fs/16, then each a quarter of the previous."""
    return tuple(sample_rate_hz / 16.0 / 4.0 ** k for k in range(N_FILTERS - 1))


class Jr3Sensor:
    """The sensor head and its EEPROM calibration: :meth:`sample` gives decoupled counts."""

    def __init__(self, full_scales: Sequence[float] = DEFAULT_FULL_SCALES,
                 decoupling: np.ndarray | None = None, *,
                 noise_counts: float = DEFAULT_NOISE_COUNTS,
                 rng: np.random.Generator | None = None,
                 offset_wrench: Sequence[float] | None = None,
                 coupling: np.ndarray | None = None, decoupling_error: float = 0.0):
        self.full_scales = np.asarray(full_scales, dtype=float).reshape(6)
        if not np.all(self.full_scales > 0.0):
            raise ValueError(f"full scales must be > 0, got {full_scales}")
        if noise_counts < 0.0:
            raise ValueError("noise_counts must be >= 0")
        self.noise_counts = float(noise_counts)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.offset_wrench = (np.zeros(6) if offset_wrench is None
                              else np.asarray(offset_wrench, dtype=float).reshape(6))
        self.coupling = (DEFAULT_COUPLING if coupling is None
                         else np.asarray(coupling, dtype=float).reshape(6, 6)).copy()
        self.decoupling_error = float(decoupling_error)
        if decoupling is None:
            cross = np.ones((6, 6)) - np.eye(6)
            decoupling = (np.eye(6) + self.decoupling_error * cross) @ np.linalg.inv(
                self.coupling)
        self.decoupling = np.asarray(decoupling, dtype=float).reshape(6, 6).copy()
        # per sample in a fixed order (no BLAS: same counts on every CPU); H and D are
        # taken here, at construction
        self._couple = matvec(self.coupling)
        self._decouple = matvec(self.decoupling)
        self._counts_per_si = FULL_SCALE_COUNTS / self.full_scales
        self.raw = np.zeros(6)
        self.decoupled = np.zeros(6)
        #: filter 0 (the decoupled array) and filters 1..6 (six floats each), counts
        self.filters: list = [np.zeros(6)] + [[0.0] * 6 for _ in range(N_FILTERS - 1)]
        self.cutoffs_hz = filter_cutoffs_hz()
        self._dt_s = -1.0
        self._gains: list[float] = []

    def counts_of(self, wrench: Sequence[float]) -> np.ndarray:
        """Ideal decoupled counts of a wrench (N, N.m), unsaturated."""
        return np.asarray(wrench, dtype=float) * self._counts_per_si

    def si_of(self, counts: Sequence[float]) -> np.ndarray:
        """N and N.m of six counts."""
        return np.asarray(counts, dtype=float) / self._counts_per_si

    def sample(self, wrench: Sequence[float] | None, dt_s: float) -> np.ndarray:
        """One head sample of the wrench (None: zero), ``dt_s`` after the previous one;
        returns the decoupled counts (6,) and advances the DSP filter cascade."""
        true = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float).reshape(6)
        counts = (true + self.offset_wrench) * self._counts_per_si
        noise = self.rng.standard_normal(6) * self.noise_counts
        coupled = np.array(self._couple(counts.tolist()))
        raw = np.minimum(np.maximum(np.floor(coupled + noise + 0.5), COUNTS_MIN), COUNTS_MAX)
        self.raw = raw
        decoupled = self._decouple(raw.tolist())
        self.decoupled = np.array(decoupled)
        self._filter(decoupled, dt_s)
        return self.decoupled

    def _filter(self, decoupled: tuple[float, ...], dt_s: float) -> None:
        """The cascade on plain floats: numpy's operations, cheaper on six values."""
        if dt_s != self._dt_s:
            if not dt_s >= 0.0:
                raise ValueError("dt_s must be >= 0")
            self._dt_s = dt_s
            self._gains = [-math.expm1(-2.0 * math.pi * fc * dt_s) for fc in self.cutoffs_hz]
        filters = self.filters
        filters[0] = self.decoupled
        u = decoupled
        for k, gain in enumerate(self._gains, start=1):
            u = filters[k] = [y + gain * (x - y) for x, y in zip(u, filters[k])]

    def filter_si(self, n: int) -> np.ndarray:
        """DSP filter ``n`` (0..6) in N and N.m."""
        return self.si_of(self.filters[n])
