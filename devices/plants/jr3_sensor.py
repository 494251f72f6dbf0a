"""A JR3 6-axis force/torque sensor head, as a plant: wrench in, decoupled counts out.

What one sample does (the head samples every 125 us, its 8 kHz rate, on the
device clock's grid; the bridge hands them over a block at a time,
:meth:`Jr3Sensor.head_block`, see below; :meth:`Jr3Sensor.sample` is one):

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

How it is computed. The device hands over all the head samples up to one of its
events at once (8 per 1 ms cycle) as an (n, 6) array of wrenches:

- :meth:`Jr3Sensor.head_block`, steps 1..4 on the whole block in elementwise numpy on
  flat contiguous arrays (the constants tiled once per block length: numpy's cost per
  call is its overhead, two to three times as much on strided views): one draw of 6 n
  normals (the same stream as n draws of 6), the products with H summed per row left
  to right with its zero entries left out (the order and bits of
  :func:`devices.plants._fixed_order.matvec`; a shorter row adds -0.0, the additive
  identity), then the rounding and saturation: the raw words are bit for bit those of
  n single samples.
- :meth:`Jr3Sensor.decouple_filter`, step 5 the same way (D's products in matvec's
  order), then the bridge's EMA on plain floats, sample by sample, the update as the
  bridge writes it: the decoupled counts and the EMA's states are bit for bit those of
  sample-by-sample code. Without a bridge filter (not streaming) only the last sample
  is decoupled, when it is read.
- The DSP cascade (telemetry, it never reaches a frame) is deferred: it is linear and
  acts on every axis alike, so it commutes with the decoupling and runs on the raw
  words. They wait in a buffer; every whole :data:`CASCADE_CHUNK` (512) samples, counted
  from the first, go through it at once as ``x_n = A^n x_0 + D (sum_k w_k raw_k)``: the
  weights are the section recursion's impulse response (one run of n samples per
  length, in plain floats), the sums over the samples by halving (elementwise adds in a
  fixed order, no BLAS, no numpy reduction), D applied once to the (sections x 6)
  sums. Reading ``filters`` runs the samples still waiting on a copy of the state (in
  runs of powers of two, largest first), so the values do not depend on who reads them
  or when, nor on how the samples were blocked. The cascade differs from the
  section-by-section recursion by rounding only (about 1e-12 counts; the tests bound
  it).

:meth:`Jr3Sensor.sample_run` (the idle head in real time: one held wrench, hundreds of
samples between two reads, no bridge filter) takes the same noise draws and gives the
same raw words bit for bit with H . counts once, and feeds the same deferred cascade.
:class:`_Jr3SensorReference` is the sample-by-sample model the tests compare with.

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

CASCADE_CHUNK = 512
"""The deferred DSP cascade runs every whole this many head samples (64 ms at 8 kHz; a
power of two; see the module docstring)."""


def _default_coupling() -> np.ndarray:
    h = np.eye(6)
    h[0, 4], h[4, 0] = 0.06, 0.04  # Fx <-> My
    h[1, 3], h[3, 1] = -0.06, -0.04  # Fy <-> Mx
    h[0, 1], h[1, 0] = 0.02, 0.02  # Fx <-> Fy
    h[2, 5], h[5, 2] = 0.01, 0.01  # Fz <-> Mz
    return h


DEFAULT_COUPLING = _default_coupling()
"""raw = H . counts: the head's cross-coupling (well conditioned, a few per cent)."""


def _cascade_step(gains):
    def step(state, u):
        out = []
        for y, gain in zip(state, gains):
            u = y + gain * (u - y)
            out.append(u)
        return out

    return step


def _gather(matrix: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, int, list[int]]:
    """``M . x`` on a block of n samples in matvec's order, as indices into ``[x (6 n),
    -0.0]`` and factors: term t of output k*6+i is ``source[index[t, k*6+i]] *
    factor[t, k*6+i]``, the terms of a row its nonzero entries left to right, a shorter
    row padded with ``-0.0 * 1.0`` (the additive identity: x + -0.0 == x for every x).
    Returns (index (terms*6n,), factor (terms*6n,), terms, rows with no entry)."""
    nonzero = [[j for j in range(6) if matrix[i, j] != 0.0] for i in range(6)]
    terms = max(1, max(len(row) for row in nonzero))
    width = 6 * n
    index = np.full((terms, n, 6), width, dtype=np.intp)
    factor = np.ones((terms, n, 6))
    for i, row in enumerate(nonzero):
        for t, j in enumerate(row):
            index[t, :, i] = np.arange(n) * 6 + j
            factor[t, :, i] = matrix[i, j]
    return (
        index.reshape(-1),
        factor.reshape(-1),
        terms,
        [i for i, row in enumerate(nonzero) if not row],
    )


class _HeadPlan:
    """The flat buffers and tiled constants of a block of ``n`` samples (built once per
    block length): contiguous 1-D arrays, where numpy's per-call cost is least."""

    __slots__ = (
        "width",
        "work",
        "values",
        "offset",
        "scale",
        "couple",
        "decouple",
        "half",
        "low",
        "high",
    )

    def __init__(self, sensor: Jr3Sensor, n: int):
        width = self.width = 6 * n
        #: [counts or raw words (6 n), -0.0]: the source of the H and D products
        self.work = np.zeros(width + 1)
        self.work[width] = -0.0
        self.values = self.work[:width]
        self.offset = np.tile(sensor.offset_wrench, n)
        self.scale = np.tile(sensor._counts_per_si, n)
        self.couple = _gather(sensor.coupling, n)
        self.decouple = _gather(sensor.decoupling, n)
        self.half = np.full(width, 0.5)
        self.low = np.full(width, COUNTS_MIN)
        self.high = np.full(width, COUNTS_MAX)


def _products(source: np.ndarray, gathered, width: int) -> np.ndarray:
    """``M . x`` per sample (flat, a new array): the gathered terms summed left to right."""
    index, factor, terms, empty = gathered
    products = source.take(index)
    products *= factor
    if terms == 1:
        out = products
    else:
        out = products[:width] + products[width : 2 * width]
        for t in range(2, terms):
            out += products[t * width : (t + 1) * width]
    for i in empty:  # matvec's 0.0 for a row with no entry
        out[i:width:6] = 0.0
    return out


def _ema_states(values: list, a: float, f, o) -> list[tuple]:
    """The bridge's EMA on decoupled counts (a flat list, 6 per sample): per sample and
    axis ``f = f + a * ((d - o) - f)`` (the update ``filtered += alpha * (decoupled -
    offset - filtered)`` on plain floats); the state after each sample."""
    f0, f1, f2, f3, f4, f5 = f
    o0, o1, o2, o3, o4, o5 = o
    states = []
    append = states.append
    it = iter(values)
    if a == 1.0:  # the filter off (cut-off 0): 1.0 * x is x for every float, so left out
        for d0, d1, d2, d3, d4, d5 in zip(it, it, it, it, it, it):
            f0 = f0 + ((d0 - o0) - f0)
            f1 = f1 + ((d1 - o1) - f1)
            f2 = f2 + ((d2 - o2) - f2)
            f3 = f3 + ((d3 - o3) - f3)
            f4 = f4 + ((d4 - o4) - f4)
            f5 = f5 + ((d5 - o5) - f5)
            append((f0, f1, f2, f3, f4, f5))
        return states
    for d0, d1, d2, d3, d4, d5 in zip(it, it, it, it, it, it):
        f0 = f0 + a * ((d0 - o0) - f0)
        f1 = f1 + a * ((d1 - o1) - f1)
        f2 = f2 + a * ((d2 - o2) - f2)
        f3 = f3 + a * ((d3 - o3) - f3)
        f4 = f4 + a * ((d4 - o4) - f4)
        f5 = f5 + a * ((d5 - o5) - f5)
        append((f0, f1, f2, f3, f4, f5))
    return states


class Jr3Sensor:
    """The sensor head and its EEPROM calibration: :meth:`sample` gives decoupled counts."""

    def __init__(
        self,
        full_scales: Sequence[float] = DEFAULT_FULL_SCALES,
        decoupling: np.ndarray | None = None,
        *,
        noise_counts: float = DEFAULT_NOISE_COUNTS,
        rng: np.random.Generator | None = None,
        offset_wrench: Sequence[float] | None = None,
        coupling: np.ndarray | None = None,
        decoupling_error: float = 0.0,
    ):
        self.full_scales = np.asarray(full_scales, dtype=float).reshape(6)
        if not np.all(self.full_scales > 0.0):
            raise ValueError(f"full scales must be > 0, got {full_scales}")
        if noise_counts < 0.0:
            raise ValueError("noise_counts must be >= 0")
        self.noise_counts = float(noise_counts)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.offset_wrench = (
            np.zeros(6)
            if offset_wrench is None
            else np.asarray(offset_wrench, dtype=float).reshape(6)
        )
        self.coupling = (
            DEFAULT_COUPLING
            if coupling is None
            else np.asarray(coupling, dtype=float).reshape(6, 6)
        ).copy()
        self.decoupling_error = float(decoupling_error)
        if decoupling is None:
            cross = np.ones((6, 6)) - np.eye(6)
            decoupling = (np.eye(6) + self.decoupling_error * cross) @ np.linalg.inv(self.coupling)
        self.decoupling = np.asarray(decoupling, dtype=float).reshape(6, 6).copy()
        # per sample in a fixed order (no BLAS: same counts on every CPU); H and D are
        # taken here, at construction
        self._couple = matvec(self.coupling)
        self._decouple = matvec(self.decoupling)
        self._counts_per_si = FULL_SCALE_COUNTS / self.full_scales
        self._plans: dict[int, _HeadPlan] = {}
        self.raw = np.zeros(6)
        self._decoupled: np.ndarray | None = np.zeros(6)
        self.cutoffs_hz = filter_cutoffs_hz()
        self._dt_s = -1.0
        self._products_buffer: np.ndarray | None = None  # _run_cascade's, see _set_dt
        self._gains: list[float] = []
        # the deferred cascade: its state after the samples it has run, the raw words
        # waiting, the weights per run length, and the last read's value
        self._cascade = np.zeros((N_FILTERS - 1, 6))
        self._waiting: list[np.ndarray] = []
        self._waiting_n = 0
        self._read: np.ndarray | None = None
        # the head's own rate prepared here, at set-up: its weights take ~15 ms once per
        # process, which in the first real-time tick would be an overrun
        self._set_dt(1.0 / SAMPLE_RATE_HZ)

    def counts_of(self, wrench: Sequence[float]) -> np.ndarray:
        """Ideal decoupled counts of a wrench (N, N.m), unsaturated."""
        return np.asarray(wrench, dtype=float) * self._counts_per_si

    def si_of(self, counts: Sequence[float]) -> np.ndarray:
        """N and N.m of six counts."""
        return np.asarray(counts, dtype=float) / self._counts_per_si

    @property
    def decoupled(self) -> np.ndarray:
        """The last sample's decoupled counts (6,) (D . raw, computed when first read)."""
        if self._decoupled is None:
            self._decoupled = np.array(self._decouple(self.raw.tolist()))
        return self._decoupled

    @decoupled.setter
    def decoupled(self, value) -> None:
        self._decoupled = np.asarray(value, dtype=float)

    def sample(self, wrench: Sequence[float] | None, dt_s: float) -> np.ndarray:
        """One head sample of the wrench (None: zero), ``dt_s`` after the previous one;
        returns the decoupled counts (6,) and advances the DSP filter cascade."""
        true = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float).reshape(6)
        self.sample_block(true.reshape(1, 6), dt_s)
        return self.decoupled

    def sample_block(
        self,
        wrenches: np.ndarray,
        dt_s: float,
        ema: tuple[float, Sequence[float], Sequence[float]] | None = None,
    ):
        """``n`` head samples, ``dt_s`` apart (the first ``dt_s`` after the previous
        one), of the wrenches ``(n, 6)`` [N, N.m]; leaves ``raw``, ``decoupled`` and
        ``filters`` at the last sample. ``ema = (alpha, filtered, offset)``: a
        first-order low-pass ``filtered += alpha (decoupled - offset - filtered)``
        run on every sample of the block (the bridge's); returns its state after the
        block (6,), or None without one."""
        raw = self.head_block(wrenches, dt_s)
        if ema is None:
            return None
        alpha, filtered, offset = ema
        states = self.decouple_filter(raw, float(alpha), filtered, offset)
        return np.array(states[-1])

    def head_block(self, wrenches, dt_s: float) -> np.ndarray:
        """Steps 1..4 of ``n`` head samples ``dt_s`` apart (the first ``dt_s`` after the
        previous one) of the wrenches ``(n, 6)`` [N, N.m]: the raw words ``(n, 6)``
        (a new array). Leaves ``raw`` at the last sample's (``decoupled`` follows it
        when read) and hands the words to the DSP cascade."""
        wrenches = np.asarray(wrenches, dtype=float)
        n = len(wrenches)
        if wrenches.shape != (n, 6) or n == 0:
            raise ValueError(f"head samples need (n >= 1, 6) wrenches, got {wrenches.shape}")
        plan = self._plans.get(n) or self._new_plan(n)
        width = plan.width
        counts = plan.values
        np.add(wrenches.reshape(width), plan.offset, out=counts)
        counts *= plan.scale
        # = n draws of 6 standard normals, times noise_counts (0.0 + that: only the sign of
        # a zero noise can differ, and coupled + noise + 0.5 is the same for either)
        noise = self.rng.normal(0.0, self.noise_counts, width)
        raw = _products(plan.work, plan.couple, width)
        raw += noise
        raw += plan.half
        np.floor(raw, out=raw)
        np.maximum(raw, plan.low, out=raw)
        np.minimum(raw, plan.high, out=raw)
        self.raw = raw[width - 6 :]
        self._decoupled = None
        self._feed_cascade(raw, dt_s)
        return raw.reshape(n, 6)

    def decouple_filter(self, raw, alpha: float, filtered, offset) -> list[tuple]:
        """Step 5 and the bridge's EMA on raw words ``(n, 6)`` (see the module
        docstring): the EMA's state after each sample, a list of n 6-tuples; leaves
        ``decoupled`` at the last sample's."""
        raw = np.asarray(raw, dtype=float)
        n = len(raw)
        plan = self._plans.get(n) or self._new_plan(n)
        width = plan.width
        plan.values[:] = raw.reshape(width)
        decoupled = _products(plan.work, plan.decouple, width)
        self._decoupled = decoupled[width - 6 :]
        return _ema_states(decoupled.tolist(), alpha, filtered, offset)

    #: sample_run: the longest noise draw (samples); head_block and decouple_filter keep
    #: plans for blocks up to this long (the bridge runs a longer catch-up in such chunks)
    RUN_BLOCK = 512
    #: block plans kept per sensor (a cycle's lengths repeat: 8 a ms, 80 a 10 ms slot);
    #: the oldest goes first, so untrusted timing cannot grow the memory without bound
    MAX_PLANS = 8

    def _new_plan(self, n: int) -> _HeadPlan:
        if n > self.RUN_BLOCK:  # a long block (a caller's own): built for it, not kept
            return _HeadPlan(self, n)
        plans = self._plans
        if len(plans) >= self.MAX_PLANS:
            del plans[next(iter(plans))]
        plan = plans[n] = _HeadPlan(self, n)
        return plan

    def sample_run(self, n: int, dt_s: float, wrench: Sequence[float] | None = None) -> None:
        """``n`` head samples of one held wrench (None: zero) with no bridge filter (the
        idle head; see the module docstring): the raw words and the noise stream as
        ``head_block``'s on ``n`` equal rows, bit for bit, with H . counts once; the
        cascade as for any block."""
        if n < 1:
            raise ValueError(f"sample_run needs n >= 1 samples, got {n}")
        true = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float).reshape(6)
        counts = (true + self.offset_wrench) * self._counts_per_si
        coupled = np.array(self._couple(counts.tolist()))  # H . counts, as one sample's
        while n:
            k = min(self.RUN_BLOCK, n)
            raw = self.rng.standard_normal((k, 6))  # = k draws of 6
            raw *= self.noise_counts
            np.add(coupled, raw, out=raw)  # as head_block: coupled + noise, then + 0.5
            raw += 0.5
            np.floor(raw, out=raw)
            np.maximum(raw, COUNTS_MIN, out=raw)
            np.minimum(raw, COUNTS_MAX, out=raw)
            self.raw = raw[-1]
            self._feed_cascade(raw.reshape(-1), dt_s)
            n -= k
        self._decoupled = None

    # --- the deferred DSP cascade -------------------------------------------------------------
    def _feed_cascade(self, raw: np.ndarray, dt_s: float) -> None:
        """Raw words (flat, 6 per sample) for the cascade: every whole
        :data:`CASCADE_CHUNK` samples waiting run now (a new ``dt_s`` first runs all that
        wait, at the old one)."""
        if dt_s != self._dt_s:
            self._set_dt(dt_s)
        self._waiting.append(raw)
        self._waiting_n += len(raw)
        self._read = None
        if self._waiting_n >= 6 * CASCADE_CHUNK:
            waiting = np.concatenate(self._waiting)
            whole = self._waiting_n - self._waiting_n % (6 * CASCADE_CHUNK)
            self._cascade = self._run_cascade(self._cascade, waiting[:whole])
            rest = waiting[whole:]
            self._waiting = [rest] if len(rest) else []
            self._waiting_n = len(rest)

    def _set_dt(self, dt_s: float) -> None:
        if not dt_s >= 0.0:
            raise ValueError("dt_s must be >= 0")
        if self._waiting:  # the samples taken at the old sample period run at it
            self._cascade = self._run_cascade(self._cascade, np.concatenate(self._waiting))
            self._waiting, self._waiting_n = [], 0
        self._dt_s = dt_s
        self._gains = tuple(-math.expm1(-2.0 * math.pi * fc * dt_s) for fc in self.cutoffs_hz)
        self._read = None
        for j in range(CASCADE_CHUNK.bit_length()):  # every run length, once per process:
            _cascade_weights(self._gains, 1 << j)  # set-up's memory, not the first read's
        if self._products_buffer is None:  # the cascade's working set, allocated once
            self._products_buffer = np.empty((len(self._gains), 6 * CASCADE_CHUNK))

    def _run_cascade(self, state: np.ndarray, raw: np.ndarray) -> np.ndarray:
        """The cascade's state (sections, 6) after the raw words (flat, 6 per sample), in
        runs of powers of two up to :data:`CASCADE_CHUNK` samples, largest first (one
        weight set per length): each ``A^n state`` (left to right over the sections)
        plus D applied to each section's weighted sum of the words (by halving over the
        samples: elementwise adds in a fixed order)."""
        start, n = 0, len(raw) // 6
        decouple = self._decouple
        while start < n:
            k = min(CASCADE_CHUNK, 1 << ((n - start).bit_length() - 1))
            from_state, from_inputs = _cascade_weights(self._gains, k)
            size = 6 * k
            products = self._products_buffer[:, :size]  # (section, 6 k), reused
            np.multiply(from_inputs, raw[6 * start : 6 * (start + k)], out=products)
            while size > 6:  # halving over the samples, in place (the same adds)
                size //= 2
                np.add(products[:, :size], products[:, size:], out=products[:, :size])
                products = products[:, :size]
            carried = from_state[:, :, None] * state[None, :, :]  # (section, from, axis)
            total = carried[:, 0]
            for m in range(1, len(self._gains)):  # A^n x0, left to right
                total = total + carried[:, m]
            state = total + np.array([decouple(row) for row in products.tolist()])
            start += k
        return state

    @property
    def filters(self) -> list:
        """Filter 0 (the decoupled counts) and filters 1..6, six counts each."""
        cascade = self._read
        if cascade is None:
            cascade = self._cascade
            if self._waiting:  # the samples still waiting, on a copy of the state
                cascade = self._run_cascade(cascade, np.concatenate(self._waiting))
            self._read = cascade
        return [self.decoupled] + list(cascade)

    def filter_si(self, n: int) -> np.ndarray:
        """DSP filter ``n`` (0..6) in N and N.m."""
        return self.si_of(self.filters[n])


_WEIGHTS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
#: cascade weights kept per process (the oldest goes first: read lengths vary with timing)
MAX_WEIGHTS = 32  # lengths are powers of two up to CASCADE_CHUNK: 10 per sample period


def _cascade_weights(gains: tuple[float, ...], n: int) -> tuple[np.ndarray, np.ndarray]:
    """The cascade's state after ``n`` samples as weights (computed once per process for
    each gain set and length; read-only): of its state before ((sections, sections):
    [s, m] the weight of section m's state in section s, A^n; column m is the unit
    state m run n samples) and of the n inputs ((sections, 6 n): input k, the raw words
    at 6k..6k+5, acts as an impulse n - 1 - k samples before the end, each weight
    repeated for the six axes), from the section recursion in plain floats (7 runs of
    n samples)."""
    weights = _WEIGHTS.get((gains, n))
    if weights is not None:
        return weights
    sections = len(gains)
    step = _cascade_step(gains)
    from_state = []
    for m in range(sections):
        state = [1.0 if i == m else 0.0 for i in range(sections)]
        for _ in range(n):
            state = step(state, 0.0)
        from_state.append(state)
    impulse = []
    state = step([0.0] * sections, 1.0)
    for _ in range(n):
        impulse.append(state)
        state = step(state, 0.0)
    from_state_array = np.array(from_state).T.copy()
    from_inputs = np.repeat(np.array(impulse[::-1]).T, 6, axis=1)
    for array in (from_state_array, from_inputs):
        array.flags.writeable = False
    if len(_WEIGHTS) >= MAX_WEIGHTS:
        del _WEIGHTS[next(iter(_WEIGHTS))]
    weights = _WEIGHTS[(gains, n)] = (from_state_array, from_inputs)
    return weights


def filter_cutoffs_hz(sample_rate_hz: float = SAMPLE_RATE_HZ) -> tuple[float, ...]:
    """Cut-offs of the JR3 DSP filters 1..6: fs/16, then each a quarter of the previous."""
    return tuple(sample_rate_hz / 16.0 / 4.0**k for k in range(N_FILTERS - 1))


class _Jr3SensorReference(Jr3Sensor):
    """The sample-by-sample head (the model as first written): every step on one sample,
    the cascade section by section. The tests and ``bench/bench_jr3.py`` compare
    :class:`Jr3Sensor` with it; nothing else uses it."""

    filters: list = None  # plain lists, section by section (set in __init__)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.filters = [np.zeros(6)] + [[0.0] * 6 for _ in range(N_FILTERS - 1)]

    def sample(self, wrench: Sequence[float] | None, dt_s: float) -> np.ndarray:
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

    def sample_block(
        self,
        wrenches: np.ndarray,
        dt_s: float,
        ema: tuple[float, np.ndarray, np.ndarray] | None = None,
    ):
        filtered = None if ema is None else np.array(ema[1], dtype=float)
        for wrench in np.asarray(wrenches, dtype=float):
            decoupled = self.sample(wrench, dt_s)
            if ema is not None:
                filtered += ema[0] * (decoupled - ema[2] - filtered)
        return filtered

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
