"""Nitta PD3-32-10-15 3-axis force sensor channels, as a plant: force in, bridge mV out.

Source: the fault-tolerant 6-axis force/torque sensing system (a shell-shaped
end-effector on three 3-axis sensors, 9 channels).  Datasheet values of one
PD3 axis: rated force 15 N, sensing bandwidth 100 Hz, linearity and
hysteresis each <= 2 % of full scale (FS), sensitivity 500-900 mV per FS.

One channel, per sample (input: the true force on the axis [N], held over the
step; output: the amplified bridge voltage [mV] at the end of the step, what
the DAQ digitises):

  1. bandwidth: first-order low-pass, time constant tau = 1/(2*pi*100 Hz)
     = 1.59 ms (-3 dB at 100 Hz), discretised exactly for a force held over
     the step: y' = a*y + (1 - a)*F, a = exp(-dt/tau) (cached per dt).  First
     order rather than 2nd: the datasheet gives only a bandwidth.
  2. linearity: odd cubic, zero at 0 and at +-FS (terminal-based):
     g(x) = x + n*(3*sqrt(3)/2)*(x - x^3), x = y/FS, so the largest deviation
     from the ideal line over +-FS is |n|*FS, at x = +-1/sqrt(3).  n is drawn
     per channel uniformly in [-linearity_fs, +linearity_fs] unless given.
     x is clipped at +-rail_fs first (beyond the rail the amplifier clips
     anyway; the clip keeps the cubic monotone).
  3. hysteresis: a play (backlash) operator of total width h on g, in FS
     units: the output follows g with a dead band of +-h/2, so the up and down
     branches are g - h/2 and g + h/2 (gap exactly h*FS, mid-line exactly g).
     h is drawn per channel uniformly in [0, hysteresis_fs] unless given.
  4. noise: white, Gaussian, noise_n RMS (N-equivalent), from the numpy
     Generator passed in (one standard normal per channel per sample).
  5. gain: mV = sensitivity_mv_per_fs * reading/FS; sensitivity drawn per
     channel uniformly in 500..900 mV/FS unless given.
  6. rail: the bridge amplifier clips at +-rail_fs*FS equivalent
     (+-1.2 FS = +-18 N by default): beyond that the reading saturates.

Draw order at construction is fixed (sensitivity, nonlinearity, hysteresis),
and all three are drawn even when given, so overriding one does not shift the
others or the noise stream.

Faults (`Pd3Channel.inject(fault, t_s, **params)`; one fault per channel at a
time, a new injection replaces the old one; `clear_fault()` restores the
healthy channel, whose filter kept running underneath):

  disconnected  reads="zero"|"rail", polarity=+1   wire cut: 0 mV or the rail
  peeling       gain=0.6, drift_mv_per_s=5.0       strain-gauge peeling: signal
                                                   gain loss, plus a drift
                                                   growing from t_s
  stuck         (none)                             holds the last output
  offset        offset_n=... or offset_mv=...      constant step (exactly one)
  noise_burst   rms_n=0.5                          extra white noise, N RMS
  saturated     polarity=+1                        output at the rail

What a DAQ can detect, reported by the channel: `open_circuit` (bridge
excitation current missing: true only for `disconnected`) and `over_range`
(output at the rail, whatever the cause, including a large true force).
Peeling, stuck, offset and noise bursts set neither; only the host's
redundancy check across the 9 channels finds them.

Units: N, mV, s, fractions of full scale (FS).  Only numpy/stdlib are imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SENSITIVITY_RANGE_MV_PER_FS = (500.0, 900.0)
"""Datasheet sensitivity range of the PD3 bridge output per full scale."""

FAULT_PARAMS: dict[str, dict[str, object]] = {
    "disconnected": {"reads": "zero", "polarity": 1},
    "peeling": {"gain": 0.6, "drift_mv_per_s": 5.0},
    "stuck": {},
    "offset": {"offset_n": None, "offset_mv": None},
    "noise_burst": {"rms_n": 0.5},
    "saturated": {"polarity": 1},
}
"""Accepted faults and their parameters with defaults (None: see the docstring)."""

_CUBIC_SCALE = 1.5 * math.sqrt(3.0)  # makes max |x - x^3| over [-1, 1] equal to 1


@dataclass(frozen=True)
class Pd3Spec:
    """Datasheet of one PD3 axis: rated force [N], bandwidth [Hz], linearity and
    hysteresis bounds [fraction of FS], noise [N RMS], amplifier rail [FS]."""

    full_scale_n: float = 15.0
    bandwidth_hz: float = 100.0
    linearity_fs: float = 0.02
    hysteresis_fs: float = 0.02
    noise_n: float = 0.01
    rail_fs: float = 1.2

    def __post_init__(self) -> None:
        if self.full_scale_n <= 0.0 or self.bandwidth_hz <= 0.0:
            raise ValueError("full scale and bandwidth must be > 0")
        if not 0.0 <= self.linearity_fs <= 0.1:
            raise ValueError("linearity_fs must be in [0, 0.1] (the cubic stays monotone)")
        if self.hysteresis_fs < 0.0 or self.noise_n < 0.0:
            raise ValueError("hysteresis and noise must be >= 0")
        if self.rail_fs < 1.0:
            raise ValueError("rail_fs must be >= 1 (the rated force must be readable)")

    @property
    def time_constant_s(self) -> float:
        """First-order time constant of the 100 Hz bandwidth: 1/(2*pi*f)."""
        return 1.0 / (2.0 * math.pi * self.bandwidth_hz)


class _ChannelBank:
    """The per-sample state of n channels as parallel lists (struct of arrays): what
    :meth:`Pd3Array.step_list` reads and writes in one loop over lists, not nine objects'
    attributes. A channel reads and writes its own slot through properties; a lone
    channel has a bank of one. The step replaces the state lists whole (nothing keeps
    one across a step), and :attr:`open_circuit` is replaced, never changed in place, when
    a fault starts or ends: a caller may keep the list it was given."""

    __slots__ = ("filtered_n", "play_fs", "last_mv", "over_range", "fault", "open_circuit")

    def __init__(self, n: int):
        self.filtered_n = [0.0] * n  # low-pass state: the force the sensing element reports
        self.play_fs = [0.0] * n  # play-operator output
        self.last_mv = [0.0] * n
        self.over_range = [False] * n
        self.fault: list[str | None] = [None] * n
        self.open_circuit = [False] * n


class Pd3Channel:
    """One axis of a PD3: `step` turns the true force [N] into the bridge mV."""

    def __init__(
        self,
        spec: Pd3Spec = Pd3Spec(),
        *,
        sensitivity_mv_per_fs: float | None = None,
        rng: np.random.Generator,
        nonlinearity: float | None = None,
        hysteresis_width_fs: float | None = None,
    ):
        drawn_mv = float(rng.uniform(*SENSITIVITY_RANGE_MV_PER_FS))
        drawn_n = float(rng.uniform(-spec.linearity_fs, spec.linearity_fs))
        drawn_h = float(rng.uniform(0.0, spec.hysteresis_fs))
        self.spec = spec
        self._sensitivity_mv_per_fs = (
            drawn_mv if sensitivity_mv_per_fs is None else float(sensitivity_mv_per_fs)
        )
        if self.sensitivity_mv_per_fs <= 0.0:
            raise ValueError("sensitivity_mv_per_fs must be > 0")
        self.nonlinearity = drawn_n if nonlinearity is None else float(nonlinearity)
        if abs(self.nonlinearity) > spec.linearity_fs:
            raise ValueError(f"|nonlinearity| must be <= spec.linearity_fs = {spec.linearity_fs}")
        self.hysteresis_width_fs = (
            drawn_h if hysteresis_width_fs is None else float(hysteresis_width_fs)
        )
        if not 0.0 <= self.hysteresis_width_fs <= spec.hysteresis_fs:
            raise ValueError(
                f"hysteresis_width_fs must be in [0, spec.hysteresis_fs = {spec.hysteresis_fs}]"
            )
        self._rng = rng
        self.rail_mv = spec.rail_fs * self.sensitivity_mv_per_fs
        self._inv_fs = 1.0 / spec.full_scale_n
        self._cubic = self.nonlinearity * _CUBIC_SCALE
        self._half_play_fs = 0.5 * self.hysteresis_width_fs
        self._noise_fs = spec.noise_n * self._inv_fs
        self._dt_s = -1.0
        self._gain = 0.0
        self._bank, self._slot = _ChannelBank(1), 0  # the state (Pd3Array gives its own bank)
        self.fault_params: dict[str, object] = {}
        self._fault_t_s = 0.0
        self._held_mv = 0.0

    @property
    def sensitivity_mv_per_fs(self) -> float:
        """Bridge output per full scale [mV/FS] (fixed at construction: an array reads it once)."""
        return self._sensitivity_mv_per_fs

    # the state, in the bank's slot of this channel
    @property
    def filtered_n(self) -> float:
        """The low-pass state: the force the sensing element reports [N]."""
        return self._bank.filtered_n[self._slot]

    @filtered_n.setter
    def filtered_n(self, value: float) -> None:
        self._bank.filtered_n[self._slot] = value

    @property
    def _play_fs(self) -> float:
        return self._bank.play_fs[self._slot]

    @_play_fs.setter
    def _play_fs(self, value: float) -> None:
        self._bank.play_fs[self._slot] = value

    @property
    def _last_mv(self) -> float:
        return self._bank.last_mv[self._slot]

    @_last_mv.setter
    def _last_mv(self, value: float) -> None:
        self._bank.last_mv[self._slot] = value

    @property
    def over_range(self) -> bool:
        """The last output was at the amplifier rail."""
        return self._bank.over_range[self._slot]

    @over_range.setter
    def over_range(self, value: bool) -> None:
        self._bank.over_range[self._slot] = value

    @property
    def fault(self) -> str | None:
        """The present fault's name (None: healthy); set by :meth:`inject`, :meth:`clear_fault`."""
        return self._bank.fault[self._slot]

    @property
    def open_circuit(self) -> bool:
        """The DAQ sees no bridge excitation current (wire cut)."""
        return self._bank.open_circuit[self._slot]

    def _set_fault(self, fault: str | None) -> None:
        bank, slot = self._bank, self._slot
        bank.fault[slot] = fault
        open_circuit = fault == "disconnected"
        if bank.open_circuit[slot] != open_circuit:
            bank.open_circuit = bank.open_circuit.copy()  # a new list: see _ChannelBank
            bank.open_circuit[slot] = open_circuit

    def to_newtons(self, mv: float) -> float:
        """The ideal-line force of a reading [mV -> N] (nominal sensitivity, no error model)."""
        return mv / self.sensitivity_mv_per_fs * self.spec.full_scale_n

    def step(self, force_n: float, dt_s: float, t_s: float) -> float:
        """Advance by dt_s with force_n held; the bridge output [mV] at t_s (the step's end).

        dt_s = 0 reads the sensing element as it is (a first sample, or a re-read)."""
        return self._advance(force_n, dt_s, t_s, float(self._rng.standard_normal()))

    def _advance(self, force_n: float, dt_s: float, t_s: float, unit_normal: float) -> float:
        """`step` with the standard normal of this sample given (Pd3Array draws 9 at once)."""
        if dt_s != self._dt_s:
            if not dt_s >= 0.0:
                raise ValueError("dt_s must be >= 0 (0: sample without advancing the filter)")
            self._dt_s = dt_s
            self._gain = -math.expm1(-dt_s / self.spec.time_constant_s)  # 1 - a
        y = self.filtered_n = self.filtered_n + self._gain * (force_n - self.filtered_n)
        rail_fs = self.spec.rail_fs
        x = y * self._inv_fs
        x = rail_fs if x > rail_fs else -rail_fs if x < -rail_fs else x
        g = x + self._cubic * (x - x * x * x)
        p, h = self._play_fs, self._half_play_fs
        if g - h > p:
            p = g - h
        elif g + h < p:
            p = g + h
        self._play_fs = p
        noise_fs = self._noise_fs
        fault = self.fault
        if fault is None:
            mv = self.sensitivity_mv_per_fs * (p + noise_fs * unit_normal)
        else:
            mv = self._faulted_mv(fault, p, noise_fs * unit_normal, unit_normal, t_s)
        rail = self.rail_mv
        if mv >= rail:
            mv, self.over_range = rail, True
        elif mv <= -rail:
            mv, self.over_range = -rail, True
        else:
            self.over_range = False
        self._last_mv = mv
        return mv

    def _faulted_mv(
        self, fault: str, signal_fs: float, noise_fs: float, unit_normal: float, t_s: float
    ) -> float:
        params, sens = self.fault_params, self.sensitivity_mv_per_fs
        if fault == "disconnected":
            return 0.0 if params["reads"] == "zero" else params["polarity"] * self.rail_mv
        if fault == "peeling":
            drift_mv = params["drift_mv_per_s"] * max(0.0, t_s - self._fault_t_s)
            return sens * (params["gain"] * signal_fs + noise_fs) + drift_mv
        if fault == "stuck":
            return self._held_mv
        if fault == "offset":
            return sens * (signal_fs + noise_fs) + params["offset_total_mv"]
        if fault == "noise_burst":
            total_fs = math.hypot(self.spec.noise_n, params["rms_n"]) * self._inv_fs
            return sens * (signal_fs + total_fs * unit_normal)
        return params["polarity"] * self.rail_mv  # saturated

    def inject(self, fault: str, t_s: float, **params) -> None:
        """Start `fault` at t_s (replacing any present one); ValueError on a bad name/param."""
        if fault not in FAULT_PARAMS:
            raise ValueError(f"unknown fault {fault!r}; accepted faults: {', '.join(FAULT_PARAMS)}")
        accepted = FAULT_PARAMS[fault]
        unknown = sorted(set(params) - set(accepted))
        if unknown:
            names = ", ".join(accepted) or "no parameters"
            raise ValueError(
                f"fault {fault!r} got unknown parameter(s) {', '.join(unknown)}; accepted: {names}"
            )
        merged = {**accepted, **params}
        if "polarity" in merged and merged["polarity"] not in (1, -1):
            raise ValueError(f"polarity must be +1 or -1, got {merged['polarity']!r}")
        if fault == "disconnected" and merged["reads"] not in ("zero", "rail"):
            raise ValueError(f"reads must be 'zero' or 'rail', got {merged['reads']!r}")
        if fault == "peeling":
            if not 0.0 <= merged["gain"] <= 1.0:
                raise ValueError(f"peeling gain must be in [0, 1], got {merged['gain']!r}")
            merged["drift_mv_per_s"] = float(merged["drift_mv_per_s"])
        if fault == "offset":
            if (merged["offset_n"] is None) == (merged["offset_mv"] is None):
                raise ValueError("offset takes exactly one of offset_n, offset_mv")
            merged["offset_total_mv"] = (
                float(merged["offset_mv"])
                if merged["offset_n"] is None
                else merged["offset_n"] * self._inv_fs * self.sensitivity_mv_per_fs
            )
        if fault == "noise_burst" and not merged["rms_n"] >= 0.0:
            raise ValueError(f"noise_burst rms_n must be >= 0, got {merged['rms_n']!r}")
        self.fault_params, self._fault_t_s = merged, float(t_s)
        self._set_fault(fault)
        self._held_mv = self._last_mv

    def clear_fault(self) -> None:
        """Back to the healthy channel (the sensing element's state was kept)."""
        self.fault_params = {}
        self._set_fault(None)


NORMALS_AHEAD = 64
"""Samples of noise an array draws from its generator at once (``Pd3Array._normals``)."""


class Pd3Array:
    """n_sensors PD3 sensors x `axes` axes; channel 3*s + a is sensor s, axis a (x, y, z)."""

    def __init__(
        self,
        n_sensors: int = 3,
        axes: int = 3,
        spec: Pd3Spec = Pd3Spec(),
        *,
        rng: np.random.Generator,
        sensitivities=None,
    ):
        n = n_sensors * axes
        if n_sensors < 1 or not 1 <= axes <= 3:
            raise ValueError("n_sensors must be >= 1 and axes in 1..3")
        if sensitivities is not None and len(sensitivities) != n:
            raise ValueError(f"sensitivities must have {n} entries (one per channel)")
        self.n_sensors, self.axes, self.spec = n_sensors, axes, spec
        self._rng = rng
        self._gains: dict[float, float] = {}  # step length -> the low-pass's 1 - a
        self._ahead: list[float] = []  # standard normals drawn; used up to _ahead_at
        self._ahead_at = 0
        self.channels = [
            Pd3Channel(
                spec,
                rng=rng,
                sensitivity_mv_per_fs=None if sensitivities is None else sensitivities[i],
            )
            for i in range(n)
        ]
        self._n = n
        self._bank = _ChannelBank(n)  # the channels' state, in parallel lists
        for slot, ch in enumerate(self.channels):
            ch._bank, ch._slot = self._bank, slot  # (new channels: the same zero state)
        #: per channel what a sample reads of it (fixed at construction): 1/FS, the cubic's
        #: coefficient, the half play, the sensitivity, the noise in FS, the rail in mV
        self._constants = [
            (
                ch._inv_fs,
                ch._cubic,
                ch._half_play_fs,
                ch.sensitivity_mv_per_fs,
                ch._noise_fs,
                ch.rail_mv,
            )
            for ch in self.channels
        ]

    def channel(self, sensor: int, axis: int) -> Pd3Channel:
        return self.channels[sensor * self.axes + axis]

    def step(self, forces_n, dt_s: float, t_s: float) -> np.ndarray:
        """Advance all channels (true forces [N], shape (n,)); bridge outputs [mV], shape (n,)."""
        return np.array(self.step_list(forces_n, dt_s, t_s))

    def step_list(self, forces_n, dt_s: float, t_s: float) -> list[float]:
        """:meth:`step` as a list of floats: the per-sample form (the world calls it every
        ADC sample). Each channel's ``Pd3Channel._advance`` written out in one loop over the
        bank's parallel lists (state) and the constants' tuples, the same operations in the
        same order (``ReferencePd3Array`` calls the method; the two agree bit for bit,
        ``tests/test_ft_fast_vs_reference.py``)."""
        forces = forces_n.tolist() if isinstance(forces_n, np.ndarray) else list(forces_n)
        if len(forces) != self._n:
            raise ValueError(f"forces_n must have {self._n} entries, got {len(forces)}")
        normals = self._normals(self._n)
        gain = self._gains.get(dt_s)
        if gain is None:
            if not dt_s >= 0.0:
                raise ValueError("dt_s must be >= 0 (0: sample without advancing the filter)")
            gain = self._gains[dt_s] = -math.expm1(-dt_s / self.spec.time_constant_s)
        rail_fs = self.spec.rail_fs
        bank = self._bank
        filtered, play, out, over = [], [], [], []
        for force_n, y, p, unit_normal, (inv_fs, cubic, h, sens, noise_fs, rail), fault in zip(
            forces, bank.filtered_n, bank.play_fs, normals, self._constants, bank.fault
        ):
            y += gain * (force_n - y)
            filtered.append(y)
            x = y * inv_fs
            x = rail_fs if x > rail_fs else -rail_fs if x < -rail_fs else x
            g = x + cubic * (x - x * x * x)
            if g - h > p:
                p = g - h
            elif g + h < p:
                p = g + h
            play.append(p)
            if fault is None:
                mv = sens * (p + noise_fs * unit_normal)
            else:
                mv = self.channels[len(out)]._faulted_mv(
                    fault, p, noise_fs * unit_normal, unit_normal, t_s
                )
            if mv >= rail:
                mv = rail
                over.append(True)
            elif mv <= -rail:
                mv = -rail
                over.append(True)
            else:
                over.append(False)
            out.append(mv)
        bank.filtered_n, bank.play_fs, bank.over_range = filtered, play, over
        bank.last_mv = out.copy()  # the caller may write its list (the world's reads_n)
        return out

    def _normals(self, n: int) -> list[float]:
        """The next n standard normals of the generator, drawn ``NORMALS_AHEAD`` samples at a
        time: numpy's Generator gives the same stream however it is split into calls, so
        these are the values n at a time would give (the array owns the generator's stream
        from its construction on: its channels are stepped only through it)."""
        block, at = self._ahead, self._ahead_at
        if at + n > len(block):
            block = self._ahead = block[at:] + self._rng.standard_normal(n * NORMALS_AHEAD).tolist()
            at = 0
        self._ahead_at = at + n
        return block[at : at + n]

    def open_circuit_list(self) -> list[bool]:
        """:attr:`open_circuit` as a list (per sample): the bank's own list, replaced when a
        fault starts or ends, so the same object while none does (do not write to it)."""
        return self._bank.open_circuit

    @property
    def open_circuit(self) -> np.ndarray:
        """Per channel: the DAQ sees no bridge excitation current (wire cut)."""
        return np.array([ch.open_circuit for ch in self.channels])

    @property
    def over_range(self) -> np.ndarray:
        """Per channel: the last output was at the amplifier rail."""
        return np.array([ch.over_range for ch in self.channels])

    @property
    def sensitivities_mv_per_fs(self) -> np.ndarray:
        return np.array([ch.sensitivity_mv_per_fs for ch in self.channels])


class ReferencePd3Array(Pd3Array):
    """The array stepped channel by channel through ``Pd3Channel._advance``: the form
    :meth:`Pd3Array.step_list` is checked against (bit for bit)."""

    def step_list(self, forces_n, dt_s: float, t_s: float) -> list[float]:
        forces = forces_n.tolist() if isinstance(forces_n, np.ndarray) else list(forces_n)
        channels = self.channels
        if len(forces) != len(channels):
            raise ValueError(f"forces_n must have {len(channels)} entries, got {len(forces)}")
        normals = self._rng.standard_normal(len(channels)).tolist()
        return [ch._advance(f, dt_s, t_s, z) for ch, f, z in zip(channels, forces, normals)]
