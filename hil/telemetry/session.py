"""The telemetry publisher: one Zenoh session per process side, fed without blocking the cycle.

Producers (the device side's ``observers``, the host loop's observers) call
:meth:`Telemetry.publish_devices` / :meth:`Telemetry.publish_host`. Each call
first compares the sample time with one precomputed "next due" time (the
earliest due time of the signals it feeds): when no signal is due that is all
it does, no dict is built, ``world_state()`` is not even called. When some are
due, the due samples are appended to a bounded deque; a publisher thread
drains it and puts them on Zenoh. A full deque drops the new sample and counts
it (per signal; total in :attr:`Telemetry.dropped`, in the status reply and
on ``hil/<cell>/telemetry/dropped``). Nothing on the producer side waits for
the network, a lock or the publisher thread.

Decimation is by the sample's own clock, not the wall clock: a signal at
``rate_hz`` is due every ``1/rate_hz`` seconds of device time (devices) or
host-loop time (host), keeping phase, so a 2.5 kHz stepped loop publishes a
100 Hz signal exactly 100 times per simulated second however fast it runs.

Threads and processes: queryables (status, control) use Zenoh channel
handlers served by daemon threads of ours, never Python callbacks inside
Zenoh, so a forgotten :meth:`Telemetry.close` does not hang the interpreter
at exit (and an ``atexit`` hook closes what is still open: a Zenoh session left
to the interpreter's finalisation sometimes aborts it); close explicitly all the
same (a context manager does it), and close every session of your own that has
callback subscribers (those *do* hang exit: Python joins their non-daemon
threads before ``atexit`` runs). A session never crosses ``fork``: in a forked child every open
:class:`Telemetry` is marked dead, its publish calls raise
:class:`TelemetryError` and ``close`` leaves the parent's session alone. Start
second processes with ``multiprocessing`` ``spawn`` or ``subprocess``.

Producer threads: each signal must be fed from one thread (device signals by
the device side, under its dispatcher lock; host signals by the host loop);
the counters are then exact.
"""

from __future__ import annotations

import atexit
import json
import logging
import math
import os
import re
import threading
import time
import weakref
from collections import deque
from typing import Any, Callable, Iterable, Mapping

import zenoh

from hil.telemetry.busload import BusLoadMeter
from hil.telemetry.codec import F64_ENCODING, JSON_ENCODING, MAX_ROWS, encode_f64, encode_json
from hil.telemetry.config import TelemetryConfig, check_chunk, make_zenoh_config
from hil.telemetry.requests import (
    ControlError,
    check_fault,
    input_parser,
    parse_inject,
    parse_pause,
    parse_request,
    parse_step,
)

log = logging.getLogger(__name__)

_EPS_S = 1e-9  # decimation tolerance on float sample times
_INF = math.inf
_DRAIN_BATCH = 4096
_COUNTER_PERIOD_S = 1.0
_LINGER_S = 0.002  # publisher latency added to batch samples (and spare the GIL)
_BAD_CHARS = re.compile(r"[/*$?#\s]")


class TelemetryError(RuntimeError):
    """The telemetry session cannot do what was asked (open, publish after fork, a query)."""


def signal_chunk(name: str) -> str:
    """A signal or node name as one key chunk: ``/ * $ ? #`` and blanks become ``_``."""
    chunk = _BAD_CHARS.sub("_", str(name)) or "_"
    return "_" + chunk[1:] if chunk[0] == "@" else chunk


def _number(value, what: str, name: str) -> float:
    """A sample value as float (ints, bools, numpy scalars); TelemetryError names the signal."""
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TelemetryError(f"{what} {name!r}: {value!r} is not a number") from None


class _Signal:
    """One key: its decimation state, encoding, Zenoh publisher and counters."""

    __slots__ = (
        "key",
        "period_s",
        "next_due",
        "binary",
        "labels",
        "publisher",
        "published",
        "dropped",
        "failed",
    )

    def __init__(self, key: str, period_s: float, binary: bool):
        self.key = key
        self.period_s = period_s
        self.next_due = -_INF
        self.binary = binary
        self.labels: dict[int, str] | None = None
        self.publisher = None  # declared by the publisher thread on first use
        self.published = 0  # written by the publisher thread only
        self.dropped = 0  # written by the producer thread only
        self.failed = 0  # puts Zenoh refused (publisher thread)


class _DeviceStreams:
    __slots__ = ("node", "gate", "signals", "nmt")

    def __init__(self, node: str):
        self.node = node
        self.gate = -_INF
        self.signals: dict[str, _Signal] = {}
        self.nmt: _Signal | None = None


_live: "weakref.WeakSet[Telemetry]" = weakref.WeakSet()


def _after_fork_in_child() -> None:
    for tel in list(_live):
        tel._forked = True
        tel._host_gate = tel._devices_gate = -_INF  # every publish takes the path that raises


os.register_at_fork(after_in_child=_after_fork_in_child)


def _close_live_at_exit() -> None:
    """Close every session still open when the interpreter exits: a Zenoh session left to
    the interpreter's finalisation sometimes aborts the process ("FATAL: exception not
    rethrown") while Python tears its threads down."""
    for tel in list(_live):
        if not tel._forked:
            try:
                tel.close(timeout_s=1.0)
            except Exception:  # noqa: BLE001 - exit goes on; one session's close is not fatal
                log.debug("closing a forgotten telemetry session at exit failed", exc_info=True)


atexit.register(_close_live_at_exit)


class Telemetry:
    """A cell's telemetry session: ``with Telemetry(TelemetryConfig(), "tentacle") as tel: ...``.

    ``start=False`` opens the session but not the publisher thread (samples
    queue up, then drop and count, until :meth:`start`).
    """

    def __init__(
        self, config: TelemetryConfig | None = None, cell_name: str = "cell", *, start: bool = True
    ):
        self.config = config if config is not None else TelemetryConfig()
        self.cell = check_chunk(cell_name, "cell")
        self.prefix = f"hil/{self.cell}/"
        self._rules = [
            (
                zenoh.KeyExpr(self.prefix + r.pattern),
                0.0 if r.rate_hz is None else 1.0 / r.rate_hz,
                r.encoding == "f64",
            )
            for r in self.config.signals
        ]
        d = self.config.default_rate_hz
        self._default = (0.0 if d is None else 1.0 / d, self.config.default_encoding == "f64")
        try:
            self.session = zenoh.open(make_zenoh_config(self.config, self.cell))
        except zenoh.ZError as err:
            raise TelemetryError(
                f"cannot open the telemetry session (listen "
                f"{list(self.config.listen)}, connect "
                f"{list(self.config.connect)}): {err}"
            ) from None
        self.zid = str(self.session.zid())
        self.control_session = None
        if self.config.control:
            try:
                self.control_session = zenoh.open(
                    make_zenoh_config(self.config, self.cell, control=True)
                )
            except zenoh.ZError as err:
                self.session.close()
                raise TelemetryError(
                    f"cannot open the control session (control_listen "
                    f"{list(self.config.control_listen)}, credentials "
                    f"{self.config.credentials}): {err}"
                ) from None
        self.bus_load = BusLoadMeter()
        self._queue: deque = deque()
        self._capacity = self.config.queue_size
        self._all: list[_Signal] = []  # append-only: safe to snapshot from other threads
        self._host: dict[str, _Signal] = {}
        self._host_gate = -_INF
        self._devices: dict[int, _DeviceStreams] = {}
        self._devices_gate = -_INF
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._busy = False
        self._thread: threading.Thread | None = None
        self._serving: list[threading.Thread] = []
        self._status_sources: list[Callable[[], Mapping[str, Any]]] = []
        #: (relative key, value()) published with the counters, once a second (None: skip)
        self._counter_sources: list[tuple[str, Callable[[], Any]]] = []
        self._control_keys: list[str] = []
        self._closed = False
        self._forked = False
        self._opened = time.monotonic()
        _live.add(self)
        self.status_key = f"{self.prefix}@status"
        try:
            self._serve(self.status_key, lambda query: self.status_reply())
        except zenoh.ZError as err:  # pragma: no cover - a fresh session refusing a queryable
            self.close()
            raise TelemetryError(f"cannot declare {self.status_key}: {err}") from None
        if start:
            self.start()

    # --- lifecycle -----------------------------------------------------------------
    def start(self) -> None:
        """Start the publisher thread (idempotent)."""
        self._check_usable()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="hil-telemetry-pub", daemon=True)
            self._thread.start()

    def close(self, timeout_s: float = 2.0) -> None:
        """Flush what is queued (up to ``timeout_s``; what is left counts as dropped),
        undeclare everything, close the session.

        Idempotent. Publish calls after close do nothing.
        """
        if self._closed:
            return
        self._closed = True
        self._host_gate = self._devices_gate = _INF
        _live.discard(self)
        if self._forked:
            return  # the session belongs to the parent process
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        while self._queue:  # not flushed in time (or never started): counted, not lost silently
            try:
                sig, _, _ = self._queue.popleft()
            except IndexError:
                break
            sig.failed += 1
        for session in (self.control_session, self.session):
            if session is None:
                continue
            try:
                session.close()
            except zenoh.ZError as err:  # pragma: no cover - closing a broken session
                log.warning("closing the telemetry session: %s", err)
        for thread in self._serving:
            thread.join(timeout_s)

    def __enter__(self) -> "Telemetry":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_usable(self) -> None:
        if self._forked:
            raise TelemetryError(
                "this telemetry session was opened in the parent process; a "
                "Zenoh session does not survive fork (open a new one in the "
                "child, start children with the spawn method)"
            )
        if self._closed:
            raise TelemetryError("the telemetry session is closed")

    # --- producers -------------------------------------------------------------------
    def publish_host(self, values: Mapping[str, float], t_s: float) -> None:
        """Host-loop values at host time ``t_s`` -> ``hil/<cell>/host/<name>``, decimated."""
        if t_s < self._host_gate:
            return
        self._publish_host(values, t_s)

    def host_observer(self, values: Callable[[], Mapping[str, float]]):
        """An observer ``(cycle, t_s)`` for ``HostLoop.observers``: calls ``values()`` only
        when a host signal is due, then publishes what it returns."""

        def observe(cycle: int, t_s: float) -> None:
            if t_s >= self._host_gate:
                self._publish_host(values(), t_s)

        return observe

    def host_due(self, t_s: float) -> bool:
        """True when some host signal is due at ``t_s`` (build the values dict only then)."""
        return t_s >= self._host_gate

    def publish_devices(self, devices: Iterable, now_us: int) -> None:
        """``world_state()`` and NMT state of each device at device time ``now_us`` ->
        ``hil/<cell>/<node>/<signal>`` and ``hil/<cell>/<node>/nmt``, decimated per signal."""
        t_s = now_us / 1e6
        if t_s < self._devices_gate:
            return
        self._publish_devices(devices, t_s)

    def device_observer(self, devices: Iterable):
        """A device-side observer ``(now_us)`` publishing ``devices``."""
        devices = list(devices)

        def observe(now_us: int) -> None:
            t_s = now_us / 1e6
            if t_s >= self._devices_gate:
                self._publish_devices(devices, t_s)

        return observe

    def _signal(self, relative_key: str) -> _Signal:
        key = self.prefix + relative_key
        try:
            ke = zenoh.KeyExpr(key)
        except zenoh.ZError as err:
            raise TelemetryError(
                f"signal key {key!r} is not a valid key expression: {err}"
            ) from None
        period, binary = self._default
        for rule_ke, rule_period, rule_binary in self._rules:
            if rule_ke.includes(ke):
                period, binary = rule_period, rule_binary
                break
        sig = _Signal(key, period, binary)
        self._all.append(sig)
        return sig

    # The two slow paths below run when some signal is due. They are the cost of a due
    # call, so the due check (keep phase: next = due + period, or t + period after a gap)
    # and the bounded append are written out inline rather than as method calls.

    def _publish_host(self, values: Mapping[str, float], t_s: float) -> None:
        if self._forked or self._closed:
            if self._forked:
                self._check_usable()
            return
        signals = self._host
        queue = self._queue
        capacity = self._capacity
        late = t_s + _EPS_S
        gate = _INF
        queued = False
        for name, value in values.items():
            sig = signals.get(name)
            if sig is None:
                sig = signals[name] = self._signal(f"host/{signal_chunk(name)}")
            due = sig.next_due
            if late >= due:
                due = due + sig.period_s
                if due <= late:
                    due = t_s + sig.period_s
                sig.next_due = due
                if value.__class__ is not float:
                    value = _number(value, "host signal", name)
                if len(queue) < capacity:
                    queue.append((sig, t_s, value))
                    queued = True
                else:
                    sig.dropped += 1
            if due < gate:
                gate = due
        self._host_gate = gate - _EPS_S if gate != _INF else t_s
        if queued and not self._wake.is_set():
            self._wake.set()

    def _publish_devices(self, devices: Iterable, t_s: float) -> None:
        if self._forked or self._closed:
            if self._forked:
                self._check_usable()
            return
        queue = self._queue
        capacity = self._capacity
        late = t_s + _EPS_S
        queued = False
        streams = self._devices
        for device in devices:
            ds = streams.get(device.node_id)
            if ds is None:
                ds = streams[device.node_id] = _DeviceStreams(signal_chunk(device.node_id))
            if t_s < ds.gate:
                continue
            gate = _INF
            signals = ds.signals
            for name, value in device.world_state().items():
                sig = signals.get(name)
                if sig is None:
                    sig = signals[name] = self._signal(f"{ds.node}/{signal_chunk(name)}")
                due = sig.next_due
                if late >= due:
                    due = due + sig.period_s
                    if due <= late:
                        due = t_s + sig.period_s
                    sig.next_due = due
                    if value.__class__ is not float:
                        value = _number(value, f"node {device.node_id} world_state", name)
                    if len(queue) < capacity:
                        queue.append((sig, t_s, value))
                        queued = True
                    else:
                        sig.dropped += 1
                if due < gate:
                    gate = due
            state = getattr(device, "nmt_state", None)
            if state is not None:
                sig = ds.nmt
                if sig is None:
                    sig = ds.nmt = self._signal(f"{ds.node}/nmt")
                    members = getattr(type(state), "__members__", None)
                    if members:
                        sig.labels = {int(m): n for n, m in members.items()}
                due = sig.next_due
                if late >= due:
                    due = due + sig.period_s
                    if due <= late:
                        due = t_s + sig.period_s
                    sig.next_due = due
                    if len(queue) < capacity:
                        queue.append((sig, t_s, float(int(state))))
                        queued = True
                    else:
                        sig.dropped += 1
                if due < gate:
                    gate = due
            ds.gate = gate - _EPS_S if gate != _INF else t_s + self._default[0]
        self._devices_gate = min((ds.gate for ds in streams.values()), default=-_INF)
        if queued and not self._wake.is_set():
            self._wake.set()

    # --- the publisher thread ------------------------------------------------------------
    def _run(self) -> None:
        next_counters = time.monotonic()
        while True:
            if self._wake.wait(0.05) and not self._stop.is_set():
                time.sleep(_LINGER_S)  # let samples gather: fewer, larger messages
            self._wake.clear()
            stopping = self._stop.is_set()
            self._busy = True
            try:
                while self._queue:
                    self._drain()
                now = time.monotonic()
                if now >= next_counters:
                    next_counters = now + _COUNTER_PERIOD_S
                    self._put_counters(now)
            except Exception:  # noqa: BLE001 - telemetry must never take the cell down
                log.exception("telemetry publisher")
            finally:
                self._busy = False
            if stopping:
                return

    def _drain(self) -> None:
        queue = self._queue
        pop = queue.popleft
        batches: dict[_Signal, list[float]] = {}
        for _ in range(_DRAIN_BATCH):
            try:
                sig, t_s, value = pop()
            except IndexError:
                break
            if sig.binary:
                flat = batches.get(sig)
                if flat is None:
                    flat = batches[sig] = []
                flat.append(t_s)
                flat.append(value)
                if len(flat) >= 2 * MAX_ROWS:
                    self._put(sig, encode_f64(flat), len(flat) // 2)
                    flat.clear()
            else:
                label = sig.labels.get(int(value)) if sig.labels else None
                self._put(sig, encode_json(t_s, value, label), 1)
        for sig, flat in batches.items():
            if flat:
                self._put(sig, encode_f64(flat), len(flat) // 2)

    def _put(self, sig: _Signal, payload: bytes, samples: int) -> None:
        try:
            if sig.publisher is None:
                sig.publisher = self.session.declare_publisher(
                    sig.key,
                    encoding=zenoh.Encoding(F64_ENCODING if sig.binary else JSON_ENCODING),
                    congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.DATA_LOW,
                )
            sig.publisher.put(payload)
            sig.published += samples
        except zenoh.ZError as err:
            sig.failed += samples
            log.debug("telemetry put on %s refused: %s", sig.key, err)

    def _put_counters(self, now: float) -> None:
        t_s = round(now - self._opened, 6)
        for name, value in (("published", self.published), ("dropped", self.dropped)):
            self.session.put(
                f"{self.prefix}telemetry/{name}",
                encode_json(t_s, value),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
            )
        for key, source in list(self._counter_sources):
            value = source()
            if value is not None:
                self.session.put(
                    f"{self.prefix}{key}",
                    encode_json(t_s, value),
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.DROP,
                )

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until the queue is empty and handed to Zenoh; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while self._queue or self._busy:
            if time.monotonic() > deadline or self._thread is None or not self._thread.is_alive():
                return not self._queue and not self._busy
            self._wake.set()
            time.sleep(0.001)
        return True

    def wait_for_subscriber(self, relative_key: str, timeout_s: float = 5.0) -> bool:
        """Wait until some subscriber matches ``hil/<cell>/<relative_key>``; False on timeout."""
        self._check_usable()
        publisher = self.session.declare_publisher(self.prefix + relative_key)
        try:
            deadline = time.monotonic() + timeout_s
            while not _matching(publisher):
                if time.monotonic() > deadline:
                    return False
                time.sleep(0.01)
            return True
        finally:
            publisher.undeclare()

    # --- counters ---------------------------------------------------------------------
    @property
    def published(self) -> int:
        """Samples handed to Zenoh so far."""
        return sum(s.published for s in tuple(self._all))

    @property
    def dropped(self) -> int:
        """Samples dropped so far: queue full (producer side) or refused by Zenoh."""
        return sum(s.dropped + s.failed for s in tuple(self._all))

    @property
    def queued(self) -> int:
        return len(self._queue)

    def counters(self) -> dict[str, Any]:
        signals = tuple(self._all)
        return {
            "zid": self.zid,
            "published": sum(s.published for s in signals),
            "dropped": sum(s.dropped + s.failed for s in signals),
            "queued": len(self._queue),
            "queue_size": self._capacity,
            "signals": len(signals),
            "dropped_by_signal": {
                s.key: s.dropped + s.failed for s in signals if s.dropped or s.failed
            },
            "control": list(self._control_keys),
            "control_listen": list(self.config.control_listen) if self.config.control else [],
        }

    # --- queryables ---------------------------------------------------------------------
    def serve_status(self, callback: Callable[[], Mapping[str, Any]]) -> str:
        """Add a source of fields to the ``hil/<cell>/@status`` reply (JSON).

        Every session answers ``@status`` from the moment it opens, with ``cell``,
        ``bus`` (this session's :attr:`bus_load` unless a source gives one) and
        ``telemetry`` (counters); ``callback()`` adds fields (nodes, mode, cycle, ...:
        see :func:`device_status`). Several calls add several sources, merged in order;
        a source that raises makes the reply an error reply naming the exception.
        """
        self._check_usable()
        self._status_sources.append(callback)
        return self.status_key

    def status_reply(self) -> dict[str, Any]:
        reply: dict[str, Any] = {"cell": self.cell}
        for source in list(self._status_sources):
            reply.update(source())
        reply.setdefault("bus", self.bus_load.snapshot())
        reply["telemetry"] = self.counters()
        return reply

    def serve_control(
        self,
        *,
        inject: Callable[[int, str, dict], Any] | None = None,
        pause: Callable[[bool], Any] | None = None,
        step: Callable[[int], Any] | None = None,
        set_input: Callable[[str, float], Any] | None = None,
        inputs=None,
    ) -> list[str]:
        """Declare the control queryables under ``hil/<cell>/@control/`` for the given
        callbacks, **only** if the config enables control (else nothing is declared and
        ``[]`` is returned), on the authenticated control session: only the control
        users of the credentials file reach them (:mod:`hil.telemetry.config`).

        Requests and replies are JSON (see the package docstring); every request is
        checked first (:mod:`hil.telemetry.requests`; ``inputs``: the host program's
        declared ``INPUTS``, names or name -> (low, high)), a bad one gets an error reply
        and reaches no callback. A callback may return a dict of extra reply fields; an
        exception it raises becomes an error reply and serving goes on. Callbacks run on
        a telemetry thread: take the cell's lock (``device_injector`` does) before
        touching devices.
        """
        self._check_usable()
        if not self.config.control:
            return []
        declared = []
        for action, fn, parse in (
            ("inject", inject, parse_inject),
            ("pause", pause, parse_pause),
            ("step", step, parse_step),
            ("input", set_input, input_parser(inputs)),
        ):
            if fn is None:
                continue
            key = f"{self.prefix}@control/{action}"

            def handle(query, fn=fn, parse=parse, action=action):
                extra = fn(*parse(_request(query)))
                return {"ok": True, "action": action, **(extra or {})}

            self._serve(key, handle, self.control_session)
            declared.append(key)
        self._control_keys.extend(declared)
        return declared

    def _serve(self, key: str, handler: Callable[[Any], dict], session=None) -> None:
        session = self.session if session is None else session
        queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(64))
        thread = threading.Thread(
            target=_serve_loop,
            args=(queryable, key, handler),
            name=f"hil-telemetry {key}",
            daemon=True,
        )
        thread.start()
        self._serving.append(thread)

    # --- wiring helpers ----------------------------------------------------------------
    def attach_device_side(self, side) -> None:
        """Wire a ``hil.device_side.DeviceSide``: publish its devices after each
        step (a ``side.observers`` entry), meter its frames for the bus
        load (a dispatcher tap, on the device clock), and serve ``@status`` with its
        nodes, NMT states, cycle and mode, and in real time its ``timing`` account;
        publish ``device_side/overruns`` with the counters (real time, once a second)."""
        self.bus_load.clock = side.clock
        side.dispatcher.taps.append(self.bus_load.tap)
        side.observers.append(self.device_observer(side.devices))
        self.serve_status(
            lambda: device_status(
                side.devices, side.clock, syncs=side.sync_count, **device_timing(side)
            )
        )
        self._counter_sources.append(("device_side/overruns", lambda: device_overruns(side)))


def device_timing(side) -> dict[str, Any]:
    """``{"timing": ...}``: a real-time side's account (:meth:`hil.clock.Ticker.counts`);
    empty in stepped time (and before the side starts)."""
    ticker = getattr(side, "ticker", None)
    return {} if ticker is None else {"timing": ticker.counts()}


def device_overruns(side) -> int | None:
    """A real-time side's overruns so far, ticks and SYNCs (None: stepped, not started)."""
    ticker = getattr(side, "ticker", None)
    return None if ticker is None else ticker.overruns + ticker.sync_overruns


def _matching(entity) -> bool:
    """``matching_status`` of a publisher or querier (a ``MatchingStatus`` in zenoh 1.10)."""
    status = entity.matching_status
    return bool(getattr(status, "matching", status))


def device_status(devices: Iterable, clock=None, **extra) -> dict[str, Any]:
    """Status fields of a device side: nodes (ID, kind, protocol, NMT state), and with
    ``clock`` the mode (``stepped``/``realtime``), the cycle count and device time."""
    nodes = []
    for d in sorted(devices, key=lambda d: d.node_id):
        state = getattr(d, "nmt_state", None)
        nodes.append(
            {
                "node_id": d.node_id,
                "kind": d.kind,
                "protocol": d.protocol,
                "nmt": getattr(state, "name", state),
            }
        )
    out: dict[str, Any] = {"nodes": nodes}
    if clock is not None:
        out["mode"] = "stepped" if clock.stepped else "realtime"
        out["cycle"] = int(getattr(clock, "cycle", 0))
        out["t_s"] = clock.now_us / 1e6
    out.update(extra)
    return out


def device_injector(
    devices: Iterable, run_locked: Callable[[Callable[[], None]], None] | None = None
) -> Callable[[int, str, dict], None]:
    """An ``inject`` callback for :meth:`Telemetry.serve_control`: ``VirtualDevice.inject(
    fault, **params)`` on the named node, once the fault and its parameters are ones its
    device kind declares (:data:`hil.telemetry.requests.LIVE_FAULTS`), inside ``run_locked``
    (e.g. the device side's ``dispatcher.run_locked``) so it never races the bus; the
    device's own errors reach the caller."""
    by_id = {d.node_id: d for d in devices}

    def inject(node: int, fault: str, params: dict) -> None:
        device = by_id.get(node)
        if device is None:
            raise ControlError(
                f"node {node} is not in the cell (nodes {', '.join(str(n) for n in sorted(by_id))})"
            )
        params = check_fault(getattr(device, "kind", ""), node, fault, params)
        if run_locked is None:
            device.inject(fault, **params)
            return
        errors: list[BaseException] = []

        def work() -> None:
            try:
                device.inject(fault, **params)
            except Exception as err:  # noqa: BLE001 - handed back to the requester
                errors.append(err)

        run_locked(work)
        if errors:
            raise errors[0]

    return inject


# --- control requests (JSON payloads; checked in hil.telemetry.requests) -------------------
def _request(query) -> dict:
    payload = query.payload
    return parse_request(None if payload is None else payload.to_bytes())


def _serve_loop(queryable, key: str, handler: Callable[[Any], dict]) -> None:
    """Answer queries from a channel until the session closes (recv then raises)."""
    while True:
        try:
            query = queryable.recv()
        except Exception:  # noqa: BLE001 - the channel is closed: the session is gone
            return
        try:
            with query:
                try:
                    reply = handler(query)
                except (ValueError, KeyError, TypeError) as err:
                    query.reply_err(
                        json.dumps({"error": str(err)}), encoding=zenoh.Encoding.APPLICATION_JSON
                    )
                    continue
                except Exception as err:  # noqa: BLE001 - a bad callback must not stop serving
                    log.exception("telemetry queryable %s", key)
                    query.reply_err(
                        json.dumps({"error": f"{type(err).__name__}: {err}"}),
                        encoding=zenoh.Encoding.APPLICATION_JSON,
                    )
                    continue
                query.reply(key, json.dumps(reply), encoding=zenoh.Encoding.APPLICATION_JSON)
        except zenoh.ZError as err:
            log.debug("telemetry queryable %s: reply failed: %s", key, err)
