"""Virtual JR3-to-CAN bridge: the Mbed firmware of roboticslab-uc3m/jr3-mbed-firmware-can.

The dialect (ids, payloads, scaling) is ``hil.protocols.jr3_can``; the DBC
file (``describe_file``) says the same. The sensor head is
``devices.plants.jr3_sensor``: the world supplies the true wrench through
``wrench_source(t_s) -> [Fx, Fy, Fz (N), Mx, My, Mz (N.m)]`` (None: zero),
called once per head sample, every 125 us (8 kHz) on the device clock's grid
(absolute multiples of 125 us, so stepped runs are exact); a source that also
has ``block(times_s) -> (n, 6)`` is asked for a block's samples at once.

What the firmware does, and how it is modelled here:

- **Power-on**: the bridge initialises the sensor (reads its EEPROM:
  decoupling matrix, full scales), modelled as taking ``init_time_us`` of
  device time (default 100 ms; the real board also sleeps 2 s before it opens
  CAN, not modelled). Then it sends bootup 0x700+id with 0 data bytes. Until
  then the state is "not initialised" (0x01): commands are acknowledged with
  0x01 and have no effect (get full scales replies 0x01 and zeros; the
  EEPROM has not been read), nothing is streamed. (The stored firmware's main
  loop blocks in ``initialize()`` and would answer such commands only
  afterwards; here they are answered at once with 0x01, so that a host can
  poll the state.)
- **Streaming** needs a start: start sync 0x180 (one force and one moment
  frame per SYNC 0x080) or start async 0x200 (a pair every ``period`` us of
  device time, the first one at once, right after the acknowledge, as the
  firmware's async thread sends before it first waits). Both zero the offsets
  (the firmware's ``startSensorThread`` calls ``calibrate()``) and set the
  cut-off. Stop 0x280 stops streaming. Starting from stopped starts the
  bridge's filter afresh (offsets and filter state 0, as the firmware's new
  sensor thread), so the first sample after a start carries the unzeroed
  value through the filter once (one sample of the firmware's transient);
  switching between sync and async keeps the filter running. A start async
  while async streaming only changes the period (and cut-off, offsets): the
  pair already scheduled goes out at its time, the new period counts from
  there (the async thread waits out its current period first).
- **Async in stepped time**: the 8 kHz samples and the async due times are
  run in time order up to each SYNC's time, so every pair carries the filter
  output at its exact due time; the pairs due within a cycle are sent, in
  order, when the device side reaches that cycle (``on_sync``), so their
  frame time stamps are that SYNC's time. Periods below
  :data:`MIN_ASYNC_PERIOD_US` (250 us), including 0 (a short start async
  frame: the period reads 0), stream every 250 us: the firmware then sends
  back to back, limited by the bus (a pair of 8-byte frames takes ~250 us at
  1 Mbit/s). In real time, a lag of more than 20 ms is not replayed (missed
  samples and pairs are skipped, as a late real thread would); an idle head (not
  streaming, no world) samples in runs of up to 64 ms, bounded at 1 s instead.
- **Late and skipped pairs** (real time; :meth:`Jr3Bridge.timing_counts`, printed
  by ``hil up`` when it stops): a pair whose device side runs late is sent late,
  carrying the filter output at its due time, if it is at most 20 ms overdue
  (a catch-up burst); older slots are skipped. Every async slot due since
  power-on is counted once: ``async_slots`` = ``async_sent`` +
  ``async_skipped``; ``async_late`` counts the pairs sent a whole period or more
  after their due time, ``async_max_late_us`` the worst, ``samples_skipped``
  the head samples the 20 ms bound dropped. Nothing is dropped silently: a
  host's received pairs plus ``async_skipped`` equal ``async_slots``.
- **The bridge's filter**: per head sample, on the decoupled counts,
  ``filtered += a (decoupled - offset - filtered)`` with
  ``a = Ts / (Ts + 1/(2 pi fc))``, Ts = 125 us, fc = cut-off (0: a = 1,
  unfiltered); the firmware applies a pending zero after that update:
  ``offset := decoupled`` of that one sample (the firmware takes one sample,
  no averaging: the residual offset is one sample's noise). Set filter 0x380
  changes ``a`` from the next sample. Data frames carry the filter output
  rounded to counts and saturated at int16 (the firmware's fixed point is
  modelled as float64).
- **Frame counter**: one per force+moment pair sent (both carry the same
  value), uint16 wrapping, from 0 at power-on, never reset by stop, start or
  reset: a gap in the host's sequence means lost frames.
- **Full scales**: the 7-byte acknowledges of 0x480/0x500 carry the state
  byte and three uint16: Fx, Fy, Fz in N; Mx, My, Mz in dN.m (0.1 N.m).
- **Reset 0x580**: stops streaming, the state is "not initialised" for
  ``init_time_us`` (commands meanwhile are acknowledged 0x01), then the reset
  is acknowledged with 0x00 (the firmware acks when ``initialize()``
  returns). A reset during an initialisation restarts it; every reset is
  acknowledged when it completes, up to :data:`RESET_ACK_QUEUE` (4): the
  firmware's main loop is blocked in ``initialize()`` meanwhile and the
  frames wait in the CAN controller's few receive buffers, so further resets
  restart the initialisation but their acknowledges are lost (counted in
  ``replies_dropped``); at most 4 acknowledges leave when it completes.
  No bootup after a reset. Every other command gets exactly one reply, at
  once: replies never queue up.
- **Internal software error** (code of this model raised, see
  ``devices.base``; the dialect has no error frame and no error state): the
  board's watchdog resets it, as an Mbed board whose firmware faulted.
  Everything in RAM is lost (streaming stops, filter and offsets zero, the
  frame counter restarts at 0, queued reset acknowledges are gone), the
  sensor is initialised again and the bridge sends its bootup 0x700 when
  done, as at power-on; ``reboots`` counts them. A host sees the bootup (and
  the counter restart) and starts streaming again.
- **SYNC 0x080** is recognised only as exactly 0x080 (any length). Frames
  whose node ID (low 7 bits) is not ours are ignored; op codes the bridge
  does not support (0x000, 0x080+id, 0x100, 0x600, 0x680, 0x700; 0x780, the
  firmware's optional gripper PWM, is not emulated) are dropped without side
  effects.

Faults (``inject``): ``disconnect`` -- the sensor is not connected: the
bridge behaves as a firmware that booted without it: state "not
initialised" for good (acks 0x01), no bootup, nothing streamed; an
initialisation in progress is held. ``reconnect`` -- the cable is back: a held
initialisation starts again (power-on: then bootup; reset: then the ack);
otherwise the state stays "not initialised" until a reset (the firmware
checks the sensor only at power-on and reset). ``freeze`` -- the head's
serial link stalls mid-run without the firmware noticing: the filter stops
updating, streaming goes on with the last values and a running counter
(``reconnect`` ends it).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from devices.base import VirtualDevice
from devices.plants.jr3_sensor import Jr3Sensor, _Jr3SensorReference
from hil.clock import DeviceClock
from hil.params import REQUIRED, SEED, Param, check_params
from hil.protocols import jr3_can as jr3
from hil.protocols.jr3_can import Op, State, saturate

SAMPLE_US = jr3.SAMPLE_PERIOD_US
SAMPLE_S = SAMPLE_US * 1e-6
MIN_ASYNC_PERIOD_US = 250
MAX_CATCH_UP_US = 20_000
RESET_ACK_QUEUE = 4
"""Reset acknowledges that wait for the end of an initialisation; more are dropped (counted)."""
AXES = ("fx_n", "fy_n", "fz_n", "mx_nm", "my_nm", "mz_nm")

DEFAULT_FULL_SCALES_N = tuple(float(v) for v in jr3.DEFAULT_FULL_SCALES_N)
DEFAULT_FULL_SCALES_NM = tuple(v * jr3.MOMENT_FS_UNIT_NM for v in jr3.DEFAULT_FULL_SCALES_DNM)
DEFAULT_NOISE_COUNTS = 2.0
DEFAULT_OFFSET_WRENCH = (2.0, -1.5, 4.0, 0.10, -0.05, 0.02)
"""The unloaded head's reading [N, N.m] (mounting preload, tool weight): what zeroing removes."""

#: the world's wrench at a time [s]: Fx, Fy, Fz [N], Mx, My, Mz [N.m]
WrenchSource = Callable[[float], Sequence[float]]

_NEVER = 1 << 62
_ZERO6 = (0.0,) * 6
_PACK_DATA = struct.Struct("<3hH").pack  # jr3_can.encode_data's layout
_floor = math.floor


def _eeprom_integers(values: Sequence[float], unit: float, what: str) -> tuple[int, int, int]:
    """Full scales as the EEPROM's uint16 integers in ``unit`` (N or 0.1 N.m)."""
    out = []
    for v in values:
        n = round(float(v) / unit)
        if abs(n * unit - float(v)) > 1e-9 * max(1.0, abs(float(v))) or not 1 <= n <= 0xFFFF:
            raise ValueError(f"{what} full scale {v} is not a whole 1..65535 of {unit}")
        out.append(n)
    if len(out) != 3:
        raise ValueError(f"three {what} full scales expected, got {values}")
    return tuple(out)


class Jr3Bridge(VirtualDevice):
    kind = jr3.KIND
    protocol = "JR3-CAN bridge dialect"
    DEFAULT_NODE_IDS = (32,)

    #: the cell parameters (``[[device]]`` keys) and what each accepts; also the
    #: constructor's keyword arguments (besides the test hooks offset_wrench, coupling,
    #: connected)
    PARAMS = {
        "full_scales_n": Param(
            list,
            list(DEFAULT_FULL_SCALES_N),
            length=3,
            item=Param(float, REQUIRED, 1, 0xFFFF, unit="N", step=1.0),
            doc="Fx, Fy, Fz (EEPROM: whole N)",
        ),
        "full_scales_nm": Param(
            list,
            [round(v * jr3.MOMENT_FS_UNIT_NM, 9) for v in jr3.DEFAULT_FULL_SCALES_DNM],
            length=3,
            item=Param(
                float,
                REQUIRED,
                jr3.MOMENT_FS_UNIT_NM,
                0xFFFF * jr3.MOMENT_FS_UNIT_NM,
                unit="N*m",
                step=jr3.MOMENT_FS_UNIT_NM,
            ),
            doc="Mx, My, Mz (EEPROM: 0.1 N*m)",
        ),
        "noise_counts": Param(float, DEFAULT_NOISE_COUNTS, 0.0, unit="counts", doc="RMS per axis"),
        "decoupling_error": Param(
            float, 0.0, 0.0, 0.2, doc="relative error of the decoupling matrix"
        ),
        "init_time_us": Param(
            int, 100_000, 0, 10_000_000, unit="us", doc="power-on / reset initialisation"
        ),
        "seed": SEED,
    }

    def __init__(
        self,
        node_id: int,
        clock: DeviceClock,
        *,
        offset_wrench: Sequence[float] = DEFAULT_OFFSET_WRENCH,
        coupling: np.ndarray | None = None,
        connected: bool = True,
        **params,
    ):
        """``params``: :attr:`PARAMS` (a bad one raises a ValueError naming it)."""
        params = check_params(self.PARAMS, params)
        super().__init__(jr3.check_node_id(node_id), clock)
        self._forces_id = jr3.cob_id(Op.FORCES, self.node_id)
        self._moments_id = jr3.cob_id(Op.MOMENTS, self.node_id)
        self.full_scales_n = _eeprom_integers(params["full_scales_n"], 1.0, "force")
        self.full_scales_dnm = _eeprom_integers(
            params["full_scales_nm"], jr3.MOMENT_FS_UNIT_NM, "moment"
        )
        self.init_time_us = params["init_time_us"]
        fs_si = [float(f) for f in self.full_scales_n] + [
            m * jr3.MOMENT_FS_UNIT_NM for m in self.full_scales_dnm
        ]
        self.sensor = Jr3Sensor(
            fs_si,
            noise_counts=params["noise_counts"],
            rng=np.random.default_rng(params["seed"]),
            offset_wrench=offset_wrench,
            coupling=coupling,
            decoupling_error=params["decoupling_error"],
        )
        self.wrench_source: WrenchSource | None = None
        self.connected = bool(connected)
        self.frozen = False
        self._power_on_state()
        self.true_wrench = np.zeros(6)
        self._next_sample_us = 0
        self._started = False
        self.replies_dropped = 0  # reset acknowledges beyond RESET_ACK_QUEUE
        self.reboots = 0  # watchdog resets after an internal software error
        self._commands = {
            Op.START_SYNC: self._start_sync,
            Op.START_ASYNC: self._start_async,
            Op.STOP: self._stop,
            Op.ZERO_OFFSETS: self._zero,
            Op.SET_FILTER: self._set_filter,
            Op.GET_STATE: self._get_state,
            Op.GET_FS_FORCES: self._get_fs_forces,
            Op.GET_FS_MOMENTS: self._get_fs_moments,
            Op.RESET: self._reset,
        }

    def _power_on_state(self) -> None:
        """The firmware's RAM at power-on (and after a watchdog reset)."""
        self.initialised = False
        self._fs_read = False  # the EEPROM's full scales are known after the first init
        self.mode: str | None = None  # None (stopped), "sync", "async"
        self.cutoff_raw = 0
        self.alpha = 1.0
        self.period_us = 0
        # the filter (6 floats each): offsets, state, and the output the next pair carries
        self.offset = _ZERO6
        self.filtered = _ZERO6
        self.shared = _ZERO6
        self._zero_pending = False
        self.frame_counter = 0
        self.async_slots = 0  # async pairs due since power-on (the first one at the start)
        self.async_sent = 0
        self.async_late = 0  # sent a whole period or more after their due time (real time)
        self.async_skipped = 0  # due but never sent (over 20 ms overdue, real time)
        self.async_max_late_us = 0
        self.samples_skipped = 0  # head samples over 20 ms overdue (real time)
        self._next_due_us = _NEVER
        self._init_since_us: int | None = None
        self._init_power_on = False
        self._reset_acks = 0

    # --- VirtualDevice ---------------------------------------------------------------------
    def attach(self, port) -> None:
        super().attach(port)
        for op in range(0, 0x800, 0x80):
            if op not in jr3.OUTPUT_OPS:  # our own frames must not loop back into us
                port.subscribe(op | self.node_id, self._on_frame)

    def start(self) -> None:
        self._started = True
        self._boot(self.clock.now_us)
        self._run_until(self.clock.now_us)

    def _boot(self, now: int) -> None:
        self._next_sample_us = -(-now // SAMPLE_US) * SAMPLE_US
        if self.connected:
            self._begin_init(now, power_on=True)

    def enter_error_state(self, where: str) -> None:
        """Internal software error: the watchdog resets the board (see the module docstring)."""
        self.reboots += 1
        self._power_on_state()
        if self._started:
            self._boot(self.clock.now_us)

    def on_sync(self, counter: int | None) -> None:
        self._run_until(self.clock.now_us)
        if self.mode == "sync":
            self._send_pair()

    def advance_to(self, now_us: int) -> None:
        self._run_until(now_us)

    #: real time, no world: the head's samples are taken in runs at most this long (64 ms:
    #: 512 samples, ``Jr3Sensor.sample_run``'s block) when nothing else is due sooner
    IDLE_BLOCK_US = 64_000
    #: real time, no world: the catch-up bound of the head's samples (a head whose run
    #: waits for the next event is not late; see ``_catch_up_bounds``)
    IDLE_CATCH_UP_US = 1_000_000

    def next_due_us(self, now_us: int) -> int | None:
        """Real time: every tick when fed by a world (``wrench_source``: its wrench moves
        with the world's time). Without one the head's input cannot change between events,
        so the head still samples at 8 kHz (its noise stream and filters are what a later
        reading carries; no sample is left out) but in one run per event: a frame (a SYNC
        for a synchronous pair, a command, a read), the next async slot, the end of an
        initialisation (the bootup, reset acknowledges), or at the latest every
        :attr:`IDLE_BLOCK_US`. A streaming bridge's run is :meth:`_run_samples` (the
        filter state at each pair's time), an idle one's ``Jr3Sensor.sample_run``; the
        catch-up bound of such a head is :attr:`IDLE_CATCH_UP_US`, so waiting for the next
        event skips no sample, while an async pair still counts as late or skipped against
        its own slot. Disconnected or frozen, samples only keep the true wrench: the same
        rule."""
        if self.wrench_source is not None or not self._started:
            return now_us
        due = self._next_sample_us + self.IDLE_BLOCK_US - SAMPLE_US
        if self.mode is not None:
            due = min(due, self._next_due_us)  # _NEVER unless streaming async
        if self._init_since_us is not None and self.connected:
            due = min(due, self._init_since_us + self.init_time_us)
        return due

    def describe_file(self) -> Path:
        return jr3.dbc_path(self.kind)

    def inject(self, fault: str, **params) -> None:
        if self._started:
            self._run_until(self.clock.now_us)
        if fault == "disconnect":
            self.connected = False
            self.initialised = False
            self._stop_streaming()
        elif fault == "reconnect":
            if not self.connected and self._init_since_us is not None:
                self._init_since_us = self.clock.now_us  # a held initialisation starts again
            self.connected = True
            self.frozen = False
            if self._started:
                self._run_until(self.clock.now_us)
        elif fault == "freeze":
            self.frozen = True
        else:
            super().inject(fault, **params)

    def world_state(self) -> dict[str, float]:
        state: dict[str, float] = {}
        bridge = self.sensor.si_of(self.shared)
        for i, axis in enumerate(AXES):
            state[f"true.{axis}"] = float(self.true_wrench[i])
            state[f"bridge.{axis}"] = float(bridge[i])
        for k in range(len(self.sensor.filters)):
            values = self.sensor.filter_si(k)
            for i, axis in enumerate(AXES):
                state[f"jr3.filter{k}.{axis}"] = float(values[i])
        state["state"] = float(self.state)
        state["streaming"] = {None: 0.0, "sync": 1.0, "async": 2.0}[self.mode]
        state["frame_counter"] = float(self.frame_counter)
        return state

    # --- state ------------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return State.READY if self.initialised else State.NOT_INITIALISED

    @property
    def effective_period_us(self) -> int:
        """The async period the bridge streams at (periods below 250 us stream every 250 us)."""
        return max(self.period_us, MIN_ASYNC_PERIOD_US)

    def filtered_si(self) -> np.ndarray:
        """The bridge's filter output [N, N.m] (what the next pair carries)."""
        return self.sensor.si_of(self.shared)

    # --- time ---------------------------------------------------------------------------------
    def _catch_up_bounds(self, now_us: int) -> bool:
        """Real time: skip what is more than the catch-up bound overdue (head samples, async
        slots; counted). A head without a world waits for the next event (see
        :meth:`next_due_us`), so its samples' bound is :attr:`IDLE_CATCH_UP_US`; with a world
        and for async slots it is ``MAX_CATCH_UP_US``. Returns whether the head is idle (not
        streaming, no world)."""
        idle = self.mode is None and self.wrench_source is None
        bound = self.IDLE_CATCH_UP_US if self.wrench_source is None else MAX_CATCH_UP_US
        lag = now_us - self._next_sample_us
        if lag > bound:
            skipped = (lag - bound) // SAMPLE_US
            self._next_sample_us += skipped * SAMPLE_US
            self.samples_skipped += skipped
        if self._next_due_us != _NEVER and now_us - self._next_due_us > MAX_CATCH_UP_US:
            period = self.effective_period_us
            skipped = (now_us - self._next_due_us) // period
            self._next_due_us += skipped * period
            self.async_slots += skipped
            self.async_skipped += skipped
        return idle

    def _run_until(self, now_us: int) -> None:
        """The head samples, the end of an initialisation and the async due times up to
        ``now_us``, in time order. Nothing between them changes the head's sampling or the
        bridge's filter (commands and faults first run the bridge up to their time), so
        the samples go as one block (:meth:`_run_samples`), then the events in time order,
        each after the samples at or before its time: a pair carries the filter's state
        after the last of them."""
        if not self._started:
            return
        idle = False if self.clock.stepped else self._catch_up_bounds(now_us)
        first = self._next_sample_us
        states = None
        error: Exception | None = None
        if first <= now_us:
            n = (now_us - first) // SAMPLE_US + 1
            if idle:
                self._run_idle_samples(n)
            else:
                states, error = self._run_sample_chunks(first, n)
        taken_until = self._next_sample_us  # samples before it are taken
        t_init = self._init_end_us()  # changes only when the initialisation completes
        while True:
            t = self._next_due_us
            if t_init <= t:
                t = t_init
            if t > now_us or (error is not None and t >= taken_until):
                break
            if t == t_init:
                self._complete_init()
                t_init = self._init_end_us()
            else:
                if states is not None:  # the state after the samples up to t
                    k = (t - first) // SAMPLE_US + 1
                    last = len(states) - 1
                    self.shared = states[k if 0 <= k <= last else (0 if k < 0 else last)]
                self._send_async_pair(t, now_us)
                period = self.period_us
                self._next_due_us = t + (
                    period if period > MIN_ASYNC_PERIOD_US else MIN_ASYNC_PERIOD_US
                )
        if states is not None:
            self.shared = states[-1]
        if error is not None:
            raise error

    def _init_end_us(self) -> int:
        """When the initialisation under way completes (``_NEVER``: none, or held)."""
        if self._init_since_us is not None and self.connected:
            return self._init_since_us + self.init_time_us
        return _NEVER

    def _run_idle_samples(self, n: int) -> None:
        """Real time, idle (not streaming, no world): ``n`` head samples of the zero wrench
        in one run (``Jr3Sensor.sample_run``: the raw words and noise stream of one by
        one); disconnected or frozen, none are taken."""
        self.true_wrench = np.zeros(6)
        if self.connected and not self.frozen:
            self.sensor.sample_run(n, SAMPLE_S)
        self._next_sample_us += n * SAMPLE_US

    def _run_sample_chunks(self, t_us: int, n: int) -> tuple[list | None, Exception | None]:
        """:meth:`_run_samples` in blocks of at most ``Jr3Sensor.RUN_BLOCK`` samples (a
        long catch-up: the same samples, noise stream and filter states as one block, in
        bounded memory); the states of the blocks joined, as one block's."""
        limit = self.sensor.RUN_BLOCK
        if n <= limit:
            return self._run_samples(t_us, n)
        joined: list | None = None
        while n > 0:
            k = min(n, limit)
            states, error = self._run_samples(t_us, k)
            if states is not None:
                joined = states if joined is None else joined + states[1:]
            if error is not None:
                return joined, error
            t_us, n = t_us + k * SAMPLE_US, n - k
        return joined, None

    def _run_samples(self, t_us: int, n: int) -> tuple[list | None, Exception | None]:
        """The head samples at ``t_us`` + k 125 us, k < n: the world's wrench at each
        (:meth:`_wrenches`), the head over the block (``Jr3Sensor.head_block``) and, while
        streaming, the decoupling and the bridge's filter sample by sample
        (``Jr3Sensor.decouple_filter``). Returns (the filter's states: before the block,
        then after each sample; None when it did not run) and the source's error (the
        samples before the failing one are taken, as one by one)."""
        wrenches, error = self._wrenches(t_us, n)
        taken = len(wrenches)
        self._next_sample_us = t_us + taken * SAMPLE_US
        if not taken:
            return None, error
        self.true_wrench = wrenches[-1].copy()
        if not self.connected or self.frozen:
            return None, error
        sensor = self.sensor
        raw = sensor.head_block(wrenches, SAMPLE_S)
        if self.mode is None:  # the bridge's sensor thread is not running
            return None, error
        states = [self.shared]
        if self._zero_pending:  # one sample, then the zero takes that sample's counts
            states += sensor.decouple_filter(raw[:1], self.alpha, self.filtered, self.offset)
            self.filtered = states[-1]
            self.offset = tuple(sensor.decoupled.tolist())
            self._zero_pending = False
            raw = raw[1:]
        if len(raw):
            states += sensor.decouple_filter(raw, self.alpha, self.filtered, self.offset)
            self.filtered = states[-1]
        return states, error

    def _wrenches(self, t_us: int, n: int) -> tuple[np.ndarray, Exception | None]:
        """The world's wrenches ``(m, 6)`` at ``t_us`` + k 125 us, k < n, and the error
        that stopped them at sample m < n (None: m = n). A source with a
        ``block(times_s) -> (n, 6)`` method (e.g. ``hil.worlds.jr3_payload.PayloadSchedule``)
        is asked for the block's rows at once; they must equal its one-by-one values (a
        block that raises or is not (n, 6) is retried one by one, which finds the failing
        sample). No source: zero."""
        source = self.wrench_source
        if source is None:
            return np.zeros((n, 6)), None
        times = [(t_us + k * SAMPLE_US) * 1e-6 for k in range(n)]
        block = getattr(source, "block", None)
        if block is not None:  # the world offers the block at once (same rows as one by one)
            try:
                wrenches = np.asarray(block(times), dtype=float)
            except Exception:  # noqa: BLE001 - one by one below finds the failing sample
                wrenches = None
            if wrenches is not None and wrenches.shape == (n, 6):
                return wrenches, None
        rows: list = []
        error: Exception | None = None
        try:
            for t_s in times:
                rows.append(source(t_s))
        except Exception as exc:  # noqa: BLE001 - re-raised by the caller, after the samples
            error = exc
        try:
            wrenches = np.array(rows, dtype=float).reshape(len(rows), 6)
        except (TypeError, ValueError):  # some row is not six numbers: take the rows before it
            good = []
            for row in rows:
                try:
                    good.append(np.asarray(row, dtype=float).reshape(6))
                except (TypeError, ValueError) as exc:
                    error = exc
                    break
            wrenches = np.array(good).reshape(len(good), 6)
        return wrenches, error

    def _begin_init(self, now_us: int, power_on: bool) -> None:
        self.initialised = False
        self._stop_streaming()
        self._init_since_us = now_us
        self._init_power_on = self._init_power_on or power_on

    def _complete_init(self) -> None:
        self._init_since_us = None
        self.initialised = True
        self._fs_read = True
        if self._init_power_on:
            self._init_power_on = False
            self._send(Op.BOOTUP, b"")
        acks, self._reset_acks = self._reset_acks, 0
        for _ in range(acks):
            self._ack()

    # --- frames --------------------------------------------------------------------------------
    def _send(self, op: Op, data: bytes) -> None:
        if self.port is not None:
            self.port.send(jr3.cob_id(op, self.node_id), data)

    def _ack(self, full_scales: Sequence[int] | None = None) -> None:
        self._send(Op.ACK, jr3.encode_ack(self.state, full_scales))

    def _send_pair(self) -> None:
        """The force and moment frames of the filter output (``jr3_can.encode_data``'s
        bytes: counts rounded and saturated, the counter). The rounding is ``saturate``'s
        ``floor(x + 0.5)``; a word beyond int16 makes the pack fail, and only then are the
        six saturated (the same bytes as saturating each first)."""
        counter = self.frame_counter
        fx, fy, fz, mx, my, mz = self.shared
        try:
            forces = _PACK_DATA(_floor(fx + 0.5), _floor(fy + 0.5), _floor(fz + 0.5), counter)
            moments = _PACK_DATA(_floor(mx + 0.5), _floor(my + 0.5), _floor(mz + 0.5), counter)
        except struct.error:  # a word beyond int16: saturated
            fx, fy, fz, mx, my, mz = map(saturate, self.shared)
            forces = _PACK_DATA(fx, fy, fz, counter)
            moments = _PACK_DATA(mx, my, mz, counter)
        port = self.port
        if port is not None:
            send = port.send
            send(self._forces_id, forces)
            send(self._moments_id, moments)
        self.frame_counter = (counter + 1) & 0xFFFF

    def _send_async_pair(self, due_us: int, now_us: int) -> None:
        """An async slot's pair, sent at ``now_us``: count it, and how late it went out."""
        self._send_pair()
        self.async_slots += 1
        self.async_sent += 1
        if not self.clock.stepped:  # stepped: pairs go out at their cycle's SYNC, by design
            late = now_us - due_us
            self.async_max_late_us = max(self.async_max_late_us, late)
            if late >= self.effective_period_us:
                self.async_late += 1

    def timing_counts(self) -> dict[str, int]:
        return {
            "async_slots": self.async_slots,
            "async_sent": self.async_sent,
            "async_skipped": self.async_skipped,
            "async_late": self.async_late,
            "async_max_late_us": self.async_max_late_us,
            "samples_skipped": self.samples_skipped,
        }

    def _on_frame(self, can_id: int, data: bytes) -> None:
        op, node = jr3.split_id(can_id)
        if node != self.node_id:
            return
        command = self._commands.get(op)
        if command is None:
            return  # unsupported op code: the firmware prints it and drops it
        self._run_until(self.clock.now_us)
        command(bytes(data))

    # --- commands ---------------------------------------------------------------------------
    def _stop_streaming(self) -> None:
        self.mode = None
        self._next_due_us = _NEVER

    def _start_filter(self, data: bytes) -> None:
        """startSensorThread: calibrate(); a stopped filter starts afresh; the cut-off."""
        if self.mode is None:
            self.offset = _ZERO6
            self.filtered = _ZERO6
        self._zero_pending = True
        self._set_cutoff(jr3.parse_cutoff(data))

    def _set_cutoff(self, cutoff_raw: int) -> None:
        self.cutoff_raw = cutoff_raw
        self.alpha = jr3.smoothing_factor(cutoff_raw, SAMPLE_S)

    def _start_sync(self, data: bytes) -> None:
        if self.initialised:
            self._start_filter(data)
            self.mode = "sync"
            self._next_due_us = _NEVER
        self._ack()

    def _start_async(self, data: bytes) -> None:
        if not self.initialised:
            self._ack()
            return
        self._start_filter(data)
        self.period_us = jr3.parse_period(data)
        already = self.mode == "async"
        self.mode = "async"
        self._ack()
        if not already:
            now = self.clock.now_us
            self._send_async_pair(now, now)  # the async thread sends first, then waits
            self._next_due_us = now + self.effective_period_us

    def _stop(self, data: bytes) -> None:
        if self.initialised:
            self._stop_streaming()
        self._ack()

    def _zero(self, data: bytes) -> None:
        if self.initialised:
            self._zero_pending = True
        self._ack()

    def _set_filter(self, data: bytes) -> None:
        if self.initialised:
            self._set_cutoff(jr3.parse_cutoff(data))
        self._ack()

    def _get_state(self, data: bytes) -> None:
        self._ack()

    def _full_scales(self, values: tuple[int, int, int]) -> tuple[int, int, int]:
        return values if self._fs_read else (0, 0, 0)

    def _get_fs_forces(self, data: bytes) -> None:
        self._ack(self._full_scales(self.full_scales_n))

    def _get_fs_moments(self, data: bytes) -> None:
        self._ack(self._full_scales(self.full_scales_dnm))

    def _reset(self, data: bytes) -> None:
        self._begin_init(self.clock.now_us, power_on=False)
        if self._reset_acks < RESET_ACK_QUEUE:
            self._reset_acks += 1
        else:
            self.replies_dropped += 1
        self._run_until(self.clock.now_us)  # init_time_us = 0: done (and acknowledged) at once


class _Jr3BridgeReference(Jr3Bridge):
    """The bridge as first written: every head sample one by one through the
    sample-by-sample head (``_Jr3SensorReference``) and the filter update per sample.
    The tests and ``bench/bench_jr3.py`` compare :class:`Jr3Bridge` with it."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        head = self.sensor
        self.sensor = _Jr3SensorReference(
            head.full_scales,
            head.decoupling,
            noise_counts=head.noise_counts,
            rng=head.rng,
            offset_wrench=head.offset_wrench,
            coupling=head.coupling,
        )

    def _run_until(self, now_us: int) -> None:
        """Every head sample one by one, each event after the samples at or before it."""
        if not self._started:
            return
        if not self.clock.stepped:
            self._catch_up_bounds(now_us)
        while True:
            t_sample = self._next_sample_us
            t_init = (
                self._init_since_us + self.init_time_us
                if self._init_since_us is not None and self.connected
                else _NEVER
            )
            t_due = self._next_due_us
            t = min(t_sample, t_init, t_due)
            if t > now_us:
                return
            if t == t_sample:
                self._sample(t)
                self._next_sample_us = t + SAMPLE_US
            elif t == t_init:
                self._complete_init()
            else:
                self._send_async_pair(t, now_us)
                self._next_due_us = t + self.effective_period_us

    def _sample(self, t_us: int) -> None:
        source = self.wrench_source
        if source is not None:
            self.true_wrench = np.asarray(source(t_us * 1e-6), dtype=float).reshape(6)
        else:
            self.true_wrench = np.zeros(6)
        if not self.connected or self.frozen:
            return
        decoupled = self.sensor.sample(self.true_wrench, SAMPLE_S)
        if self.mode is None:
            return
        filtered = np.array(self.filtered, dtype=float)
        filtered += self.alpha * (decoupled - np.asarray(self.offset) - filtered)
        self.filtered = filtered
        if self._zero_pending:
            self.offset = decoupled.copy()
            self._zero_pending = False
        self.shared = self.filtered.copy()
