"""Where a cycle goes: per-layer CPU per cycle of a run (``hil run --profile``).

Nothing here runs unless a profile is asked for: :class:`Profiler` patches the
*built* objects of a run (instance attributes that shadow bound methods, a few
lists and dicts replaced by wrapped copies) after set-up and puts every one of
them back after the cycles, so a run without ``--profile`` executes exactly the
code it always did, and a run with it sends the same frames (the wrappers only
read a clock).

Layers (exclusive accounting: a stack of active layers, time is charged to the
innermost one, so the layers add up to the cycle):

``bus``
    the in-process bus's ``send`` and ``send_frame`` (both sides: stamping, handing the
    frame over)
``dispatch``
    the device side's dispatcher: ``feed``, ``send`` (building the ``can.Message``),
    the frame queue, the SYNC fan-out loop and frame taps are under ``observers``
``device base``
    a device's ``on_sync``/``advance_to`` of the CANopen base (timers, heartbeat,
    the ``_application`` guards) and its frame handlers (NMT, SDO, RPDO reception)
``pdo``
    the PDO engine (RPDO latch, synchronous TPDOs, event TPDOs, ``on_rpdo``) and the
    SRDO engine
``<kind> firmware``
    the device kind's ``step`` and ``on_sync_latched`` (devices that are not CANopen
    nodes: their ``on_sync`` and ``advance_to``)
``<kind> plant``
    public methods of the ``devices.plants`` objects a device holds (found by walking
    its attributes), whoever calls them (a world calling a device's motor counts here)
``world``
    the world coupling's step and the truth log's ``truth()`` once per cycle (a
    device-side cycle observer), with the plants only the world holds
``observers``
    device-side observers and frame taps, host-loop observers (recorders, telemetry)
``host loop``
    ``HostLoop.step`` and its barrier
``host canopen``
    the host's receive and send path: ``canopen.Network.send_message``, the in-process
    bus's delivery to the host (the cyclic TPDO table, ``drivers.canopen_master.CyclicPdos``,
    which also counts the barrier down), canopen's listeners and ``notify`` with their
    subscribers (SDO, EMCY, heartbeats)
``driver <Class>``
    the public methods of each driver object of the host program
``program``
    the host program's ``update`` (its controllers; driver calls are their own layer)

Clock: ``time.perf_counter_ns`` (about 80 ns a call against 340 ns for
``process_time_ns``). Each layer's exclusive time is corrected for the
wrappers' own cost, measured by calibration at start (what a wrapped empty call
adds to the layer it enters and to its caller), then scaled by the run's
CPU/wall ratio of the thread running the cycles (at most 1), so time it spent
descheduled on a loaded machine is spread over the layers in proportion instead
of inflating whichever was active. ``total`` is that thread's CPU
(``time.thread_time_ns``; a stepped run is one thread) of the cycles less the
wrappers' cost; ``process`` is the whole process's (helper threads such as
OpenBLAS pools make the difference).
Time outside every layer (the scenario's own loop, the progress bar) is
``unattributed``.
"""

from __future__ import annotations

import inspect
import re
import time
from dataclasses import dataclass, field

from hil import native

OUTSIDE = "(outside)"
BASE_LAYERS = (
    "bus",
    "dispatch",
    "device base",
    "pdo",
    "world",
    "observers",
    "host loop",
    "host canopen",
    "program",
)
_MISSING = object()


def metric_key(layer: str) -> str:
    """The metrics.json key of a layer: ``profile.<layer>_us_per_cycle`` (non-alphanumerics
    as ``_``)."""
    return f"profile.{re.sub(r'[^0-9a-zA-Z]+', '_', layer).strip('_').lower()}_us_per_cycle"


@dataclass
class ProfileReport:
    cycles: int
    #: layer -> CPU µs per cycle (exclusive, wrapper cost removed), in first-seen order
    layers: dict[str, float]
    #: CPU µs per cycle of the thread that ran the cycles, wrapper cost removed
    total_us: float
    #: CPU µs per cycle of the loop outside every layer
    unattributed_us: float
    #: wrapped calls per cycle (what the correction was applied to)
    calls_per_cycle: float
    #: estimated wrapper cost per call, ns (calibration)
    wrapper_ns: float
    cpu_per_wall: float = 1.0
    #: process CPU µs per cycle (all threads: BLAS pools too), wrapper cost removed
    process_us: float = 0.0
    extra: dict = field(default_factory=dict)
    #: layer -> wrapped calls per cycle (how often the cycle entered it; not a timing)
    layer_calls: dict[str, float] = field(default_factory=dict)

    @property
    def layers_sum_us(self) -> float:
        return sum(self.layers.values())

    def top(self, n: int = 3) -> list[tuple[str, float]]:
        return sorted(self.layers.items(), key=lambda kv: -kv[1])[:n]

    def metrics(self) -> dict[str, float]:
        """The ``profile.*`` keys of metrics.json (present only with ``--profile``)."""
        out = {metric_key(layer): round(us, 3) for layer, us in self.layers.items()}
        out["profile.total_us_per_cycle"] = round(self.total_us, 3)
        out["profile.unattributed_us_per_cycle"] = round(self.unattributed_us, 3)
        out["profile.process_us_per_cycle"] = round(self.process_us, 3)
        return out

    def table(self) -> str:
        total = self.total_us or 1.0
        rows = sorted(self.layers.items(), key=lambda kv: -kv[1])
        rows.append(("unattributed", self.unattributed_us))
        width = max(len("layer"), *(len(name) for name, _ in rows))
        lines = [
            f"{'layer':<{width}} | us per cycle | % of cycle",
            f"{'-' * width}-|--------------|-----------",
        ]
        for name, us in rows:
            lines.append(f"{name:<{width}} | {us:12.1f} | {100 * us / total:9.1f}")
        lines.append(f"{'total (CPU)':<{width}} | {self.total_us:12.1f} | {100.0:9.1f}")
        lines.append(
            f"(process CPU, all threads: {self.process_us:.1f} us per cycle; "
            f"{self.cycles} cycles; {self.calls_per_cycle:.0f} wrapped calls per "
            f"cycle at {self.wrapper_ns:.0f} ns each, removed)"
        )
        lines.append(f"(compiled kernels, hil.native: {native.summary() or 'none loaded'})")
        return "\n".join(lines)


class Profiler:
    """Wraps a run's layer entry points; :meth:`begin`/:meth:`end` bracket the cycles."""

    def __init__(self, clock=time.perf_counter_ns):
        self._clock = clock
        self.names: list[str] = [OUTSIDE]
        self._index: dict[str, int] = {OUTSIDE: 0}
        self._acc: list[int] = [0]
        self._calls: list[int] = [0]
        self._children: list[int] = [0]
        self._stack: list[int] = [0]
        self._last: list[int] = [clock()]
        self._restore: list = []  # callables undoing the patches, in order
        self._t0 = self._cpu0 = 0
        self.report: ProfileReport | None = None
        self._inner_bias, self._parent_bias = self._calibrate()
        for name in BASE_LAYERS:  # every named layer is in the table, 0 when unused
            self.layer(name)

    # --- the accumulator --------------------------------------------------------------
    def layer(self, name: str) -> int:
        i = self._index.get(name)
        if i is None:
            i = self._index[name] = len(self.names)
            self.names.append(name)
            self._acc.append(0)
            self._calls.append(0)
            self._children.append(0)
        return i

    def wrap(self, name: str, fn):
        """``fn`` charged to layer ``name`` (exclusive of the layers it enters)."""
        if getattr(fn, "_hil_profiled", False):
            return fn
        idx = self.layer(name)
        clock, acc, calls, children, stack, last = (
            self._clock,
            self._acc,
            self._calls,
            self._children,
            self._stack,
            self._last,
        )

        def profiled(*args, **kwargs):
            now = clock()
            top = stack[-1]
            acc[top] += now - last[0]
            children[top] += 1
            calls[idx] += 1
            stack.append(idx)
            last[0] = now
            try:
                return fn(*args, **kwargs)
            finally:
                now = clock()
                acc[stack.pop()] += now - last[0]
                last[0] = now

        profiled.__wrapped__ = fn
        profiled._hil_profiled = True
        return profiled

    def _calibrate(self, n: int = 20000) -> tuple[float, float]:
        """What one wrapped call adds to the layer it enters and to its caller (ns)."""

        def noop():
            return None

        clock = self._clock
        inner = self.wrap("(calibration inner)", noop)
        best_inner = best_total = None
        for _ in range(5):
            t = clock()
            for _ in range(n):
                noop()
            plain = clock() - t
            self._reset()
            t = clock()
            for _ in range(n):
                inner()
            wrapped = clock() - t
            in_layer = self._acc[self._index["(calibration inner)"]] / n
            per_call = max(0.0, (wrapped - plain) / n)
            best_inner = in_layer if best_inner is None else min(best_inner, in_layer)
            best_total = per_call if best_total is None else min(best_total, per_call)
        # the empty function's own cost stays in the inner layer's share
        noop_ns = plain / n
        inner_bias = max(0.0, best_inner - noop_ns)
        return inner_bias, max(0.0, best_total - inner_bias)

    def _reset(self) -> None:
        for lst in (self._acc, self._calls, self._children):
            lst[:] = [0] * len(lst)
        self._stack[:] = [0]
        self._last[0] = self._clock()

    # --- patching ---------------------------------------------------------------------
    def patch(self, obj, attr: str, name: str) -> None:
        """Shadow ``obj.attr`` (a bound method or callable attribute) by its wrapped self."""
        try:
            current = getattr(obj, attr)
        except AttributeError:
            return
        if current is None or not callable(current):
            return
        before = obj.__dict__.get(attr, _MISSING) if hasattr(obj, "__dict__") else _MISSING
        try:
            setattr(obj, attr, self.wrap(name, current))
        except (AttributeError, TypeError):
            return

        def undo():
            if before is _MISSING:
                try:
                    delattr(obj, attr)
                except AttributeError:
                    pass
            else:
                setattr(obj, attr, before)

        self._restore.append(undo)

    def patch_list(self, lst: list, name: str) -> None:
        """Wrap the callables of a list in place (observers, taps); restored afterwards."""
        original = list(lst)
        lst[:] = [self.wrap(name, fn) for fn in original]

        def undo():
            lst[:] = original

        self._restore.append(undo)

    def patch_public(self, obj, name: str, module_prefix: str) -> None:
        """Wrap the public methods ``obj``'s classes define in modules under ``module_prefix``.

        Objects without a ``__dict__`` (``__slots__`` plants) are patched on their class,
        once per class, for the run (every instance of that class is then charged here)."""
        seen = set()
        slotted = not hasattr(obj, "__dict__")
        for cls in type(obj).__mro__:
            if not (cls.__module__ or "").startswith(module_prefix):
                continue
            for attr, value in list(vars(cls).items()):
                if attr.startswith("_") or attr in seen or not inspect.isfunction(value):
                    continue
                seen.add(attr)
                if slotted:
                    self._patch_class(cls, attr, value, name)
                else:
                    self.patch(obj, attr, name)

    def _patch_class(self, cls, attr: str, function, name: str) -> None:
        if getattr(function, "_hil_profiled", False):
            return  # this class is patched already
        setattr(cls, attr, self.wrap(name, function))
        self._restore.append(lambda: setattr(cls, attr, function))

    def restore(self) -> None:
        while self._restore:
            self._restore.pop()()

    # --- attaching to a run -------------------------------------------------------------
    def attach_device_side(self, side) -> None:
        """The device side after ``start()`` (its dispatcher receives by then)."""
        dispatcher = side.dispatcher
        self.patch(side.bus, "send", "bus")
        self.patch(side.bus, "send_frame", "bus")
        self.patch(side.bus, "on_frame", "dispatch")
        self.patch(side.bus, "on_data", "dispatch")
        self.patch(dispatcher, "send", "dispatch")
        self.patch_list(dispatcher.taps, "observers")
        self.patch_list(side.observers, "observers")
        self.patch_list(side.cycle_observers, "world")  # the truth log: world.truth()
        if side.world_step is not None:
            self.patch(side, "world_step", "world")
        guard_owner: dict[int, object] = {}
        for device in side.devices:
            port = getattr(device, "port", None)
            for guards in getattr(port, "_guards", {}).values():
                for guard in guards:
                    guard_owner[id(guard)] = device
            self._attach_device(device)
        self._wrap_handlers(dispatcher, side, guard_owner)

    def _attach_device(self, device) -> None:
        kind = getattr(device, "kind", "") or type(device).__name__
        firmware = f"{kind} firmware"
        from devices.canopen.node import CanopenDevice

        if isinstance(device, CanopenDevice):
            self.patch(device, "on_sync", "device base")
            self.patch(device, "advance_to", "device base")
            self.patch(device, "step", firmware)
            self.patch(device, "on_sync_latched", firmware)
            for engine_attr in ("pdo", "srdo"):
                engine = getattr(device, engine_attr, None)
                if engine is not None:
                    self.patch_public(engine, "pdo", "devices.canopen")
        else:
            self.patch(device, "on_sync", firmware)
            self.patch(device, "advance_to", firmware)
        self.layer(firmware)
        plants = _plants_of(device)
        if plants:
            for plant in plants:
                self.patch_public(plant, f"{kind} plant", "devices.plants")

    def _wrap_handlers(self, dispatcher, side, guard_owner) -> None:
        """The dispatcher's handler table seen through wrappers: ``get`` (the drain) returns
        wrapped handlers; subscribe/unsubscribe work on the real lists."""
        original = dispatcher.handlers
        profiler = self
        cache: dict[int, object] = {}
        sync = side._on_sync

        def wrapped(handler):
            w = cache.get(id(handler))
            if w is None:
                # the SYNC fan-out loop and handlers of no device are the dispatcher's
                layer = (
                    "device base" if handler != sync and id(handler) in guard_owner else "dispatch"
                )
                w = cache[id(handler)] = (handler, profiler.wrap(layer, handler))
            return w[1]

        class Handlers(type(original)):
            def get(self, key, default=None):
                handlers = dict.get(self, key)
                if handlers is None:
                    return default
                return [wrapped(h) for h in handlers]

        table = Handlers(list)
        table.update(original)
        dispatcher.handlers = table

        def undo():
            original.clear()
            original.update(table)
            dispatcher.handlers = original

        self._restore.append(undo)

    def attach_host(self, loop, program, network) -> None:
        """The host side after the program's set-up."""
        self.patch(loop, "step", "host loop")
        self.patch(loop, "_barrier", "host loop")
        self.patch_list(loop.observers, "observers")
        self.patch(network, "send_message", "host canopen")
        bus = getattr(network, "bus", None)
        if bus is not None:
            self.patch(bus, "send", "bus")
            self.patch(bus, "send_frame", "bus")
            self.patch(bus, "on_frame", "host canopen")
            self.patch(bus, "on_data", "host canopen")
        self.patch(network, "notify", "host canopen")
        for driver in _drivers_of(loop, program):
            self.patch_public(driver, f"driver {type(driver).__name__}", "drivers")
        self.patch(program, "update", "program")

    # --- the measured span ---------------------------------------------------------------
    def begin(self) -> None:
        self._reset()
        self._cpu0 = time.thread_time_ns()
        self._process0 = time.process_time_ns()
        self._t0 = self._clock()
        self._last[0] = self._t0

    def end(self, cycles: int) -> ProfileReport:
        t1 = self._clock()
        cpu1 = time.thread_time_ns()
        process = time.process_time_ns() - self._process0
        self._acc[self._stack[-1]] += t1 - self._last[0]
        wall = max(1, t1 - self._t0)
        cpu = cpu1 - self._cpu0
        scale = min(1.0, cpu / wall) if cpu > 0 else 1.0
        cycles = max(1, cycles)
        corrected = [
            acc - calls * self._inner_bias - children * self._parent_bias
            for acc, calls, children in zip(self._acc, self._calls, self._children)
        ]
        n_calls = sum(self._calls)
        overhead = n_calls * (self._inner_bias + self._parent_bias)
        layers, layer_calls = {}, {}
        for i, name in enumerate(self.names):
            if i == 0 or name.startswith("(calibration"):
                continue
            layers[name] = max(0.0, corrected[i]) * scale / cycles / 1000
            layer_calls[name] = self._calls[i] / cycles
        self.report = ProfileReport(
            cycles=cycles,
            layers=layers,
            total_us=max(0.0, cpu - overhead * scale) / cycles / 1000,
            unattributed_us=max(0.0, corrected[0]) * scale / cycles / 1000,
            calls_per_cycle=n_calls / cycles,
            wrapper_ns=self._inner_bias + self._parent_bias,
            cpu_per_wall=scale,
            process_us=max(0.0, process - overhead * scale) / cycles / 1000,
            layer_calls=layer_calls,
        )
        return self.report


def _plants_of(device, depth: int = 4) -> list:
    """The ``devices.plants`` objects reachable from a device's attributes (through lists,
    tuples, dicts and other ``devices.*`` objects), each once."""
    found, seen = [], {id(device)}

    def walk(value, level):
        if level > depth or id(value) in seen:
            return
        if isinstance(value, (list, tuple)):
            seen.add(id(value))
            for item in value[:64]:
                walk(item, level + 1)
            return
        if isinstance(value, dict):
            seen.add(id(value))
            if len(value) <= 64:
                for item in value.values():
                    walk(item, level + 1)
            return
        module = getattr(type(value), "__module__", "") or ""
        if not module.startswith("devices."):
            return
        seen.add(id(value))
        if module.startswith("devices.plants"):
            found.append(value)
        for item in getattr(value, "__dict__", {}).values():
            walk(item, level + 1)

    for item in device.__dict__.values():
        walk(item, 1)
    return found


def _drivers_of(loop, program) -> list:
    """Driver objects (classes from ``drivers.*``) of the loop and the program, each once."""
    found, seen = [], set()

    def add(value):
        if id(value) in seen:
            return
        seen.add(id(value))
        if (getattr(type(value), "__module__", "") or "").startswith("drivers."):
            found.append(value)

    for driver in loop.drivers:
        add(driver)
    for value in getattr(program, "__dict__", {}).values():
        if isinstance(value, (list, tuple)):
            for item in value:
                add(item)
        elif isinstance(value, dict):
            for item in value.values():
                add(item)
        else:
            add(value)
    return found
