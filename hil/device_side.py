"""The device side of a cell: one bus, one dispatcher, the clock, the devices.

It owns the time model of ARCHITECTURE.md. On every SYNC (0x080) it steps
the clock (stepped time: exactly one cycle period; real time: the wall clock
just counts the cycle) and calls each device's ``on_sync`` in node-ID order,
then the world coupling (plants shared by several devices), then the
observers (telemetry, recorders: they see the state after the step), then the
cycle observers (once per SYNC: the daemon's truth log). In real time a
ticker also advances devices between SYNCs so heartbeats, event timers and
physics run on the wall clock; the ticker accounts every tick and every SYNC handled
in real time (lateness, CPU, overruns: :class:`hil.clock.Ticker`).

Idle devices in real time: after each tick the side asks every device it advanced
when it next has work (``VirtualDevice.next_due_us``); a device is advanced again
at the first tick at or after that time, or at the first tick after it handled a
frame (its port marks it) or after a SYNC (all devices); a due device that only has
its heartbeat to send sends just that (``heartbeat_tick``, CANopen nodes: no firmware
step, the same frames at the same times). The ticker sleeps until
the earliest due time (``Ticker.wait``: at most 100 ms, woken early by any frame a
device handles, for the next grid slot), so an idle cell with no host costs
nothing per millisecond. A cell with a world step or an observer (telemetry,
recorder) ticks every slot, as they run on the tick; devices whose due time has
not come are still left alone then. A device whose ``next_due_us`` raises is
faulted like any handler and ticks every slot from then on. Stepped time is
unchanged: devices step on every SYNC and nothing is asked.

Fault isolation: each device gets its own :class:`DevicePort`, which runs its
frame handlers under a guard; the SYNC loop, the ticker, the world step and
each observer are guarded one by one. A device that raises goes to its error
state (``VirtualDevice.fault``) and the cycle goes on for every other device,
the world and the observers; a failing world step or observer is counted
(node None) and called again next cycle.
"""

from __future__ import annotations

import os
import threading
from typing import Callable

import can

from devices.base import VirtualDevice
from hil.clock import DeviceClock, Ticker, Wake
from hil.dispatch import Dispatcher
from hil.protocols import cia301 as c

TICK_US = 1000  # real-time ticker period
NEVER_US = 1 << 62  # no device has work until a frame arrives (the ticker caps its sleep)


class DevicePort:
    """One device's view of the dispatcher: its handlers run guarded, their faults are its own."""

    def __init__(
        self,
        dispatcher: Dispatcher,
        device: VirtualDevice,
        poke: Callable[[VirtualDevice], None] | None = None,
    ):
        self.dispatcher = dispatcher
        self.device = device
        #: real time: told after each frame this device handled (it is ticked next slot)
        self.poke = poke
        # (can_id, handler) -> its guards, one per subscription (as the dispatcher counts them)
        self._guards: dict[tuple[int, Callable], list[Callable[[int, bytes], None]]] = {}

    def send(self, can_id: int, data: bytes) -> None:
        self.dispatcher.send(can_id, data)

    def subscribe(self, can_id: int, handler: Callable[[int, bytes], None]) -> None:
        device = self.device
        poke = self.poke

        if poke is None:

            def guarded(frame_id: int, data: bytes) -> None:
                try:
                    handler(frame_id, data)
                except Exception as err:  # noqa: BLE001 - one device's bug stays its own
                    device.fault(err, f"frame 0x{frame_id:03X} [{data.hex()}]")
        else:

            def guarded(frame_id: int, data: bytes) -> None:
                try:
                    handler(frame_id, data)
                except Exception as err:  # noqa: BLE001 - one device's bug stays its own
                    device.fault(err, f"frame 0x{frame_id:03X} [{data.hex()}]")
                poke(device)

        self._guards.setdefault((can_id, handler), []).append(guarded)
        self.dispatcher.subscribe(can_id, guarded)

    def unsubscribe(self, can_id: int, handler: Callable[[int, bytes], None]) -> None:
        guards = self._guards.get((can_id, handler))
        if guards:
            self.dispatcher.unsubscribe(can_id, guards.pop())
            if not guards:
                del self._guards[(can_id, handler)]


class DeviceSide:
    """Hosts devices on one bus and drives them by SYNC (and, in real time, by a ticker)."""

    def __init__(
        self, bus: can.BusABC, clock: DeviceClock, devices: list[VirtualDevice], world=None
    ):
        ids = [d.node_id for d in devices]
        if len(ids) != len(set(ids)):
            raise ValueError(f"duplicate node IDs in {sorted(ids)}")
        self.bus = bus
        self.clock = clock
        self.devices = sorted(devices, key=lambda d: d.node_id)
        #: the plants the devices share (a :class:`hil.worlds.base.World`), or None
        self.world = world
        #: called after the devices' step (the world's ``step``; the profiler wraps it)
        self.world_step: Callable[[int], None] | None = None if world is None else world.step
        #: ``observer(now_us)`` after every step of devices and world (telemetry, recorders)
        self.observers: list[Callable[[int], None]] = []
        #: ``observer(now_us)`` after each SYNC's step only: once per cycle (the truth log)
        self.cycle_observers: list[Callable[[int], None]] = []
        self._steps = 0  # steps of devices and world so far (what world_truth's row is of)
        self._truth: tuple[int, dict] | None = None  # (step, the world's truth after it)
        self.dispatcher = Dispatcher(bus, clock)
        self.dispatcher.subscribe(c.SYNC_ID, self._on_sync)
        #: real time: each device's next due time (None: until a frame), by position
        self._due: list[int | None] = [0] * len(self.devices)
        self._poked: set[int] = set(range(len(self.devices)))  # ticked at the next slot
        self._index = {id(d): i for i, d in enumerate(self.devices)}
        self._wake = Wake()  # a frame arrived (or stop): the ticker looks again
        poke = None if clock.stepped else self._poke
        #: HIL_IDLE_TICK_ALL=1: every device every tick (the behaviour before idle
        #: devices; bench/bench_idle.py's baseline)
        self.tick_all = os.environ.get("HIL_IDLE_TICK_ALL") == "1"
        #: a due device whose heartbeat is all its work sends only that (False: the full
        #: advance; tests and bench/bench_idle.py compare the two)
        self.heartbeat_fast = True
        self._heartbeat_tick = [getattr(d, "heartbeat_tick", None) for d in self.devices]
        for device in self.devices:
            device.fault_sink = self._device_fault
            device.attach(DevicePort(self.dispatcher, device, poke))
        self.sync_count = 0
        self._ticker: threading.Thread | None = None
        #: the real-time tick grid and its lateness account (None in stepped time)
        self.ticker: Ticker | None = None
        self._stop = threading.Event()

    def start(self) -> None:
        """Power on every device (boot-up frames, at t = 0), then start receiving."""
        self.clock.start()
        self.dispatcher.run_locked(
            lambda: [self._guarded(d, d.start, "power-on") for d in self.devices]
        )
        if not self.clock.stepped:
            self.ticker = Ticker(self.clock, TICK_US)
            self.ticker.sync_period_us = getattr(self.clock, "period_us", TICK_US)
        self.dispatcher.start()
        if self.ticker is not None:
            self._ticker = threading.Thread(target=self._tick_loop, name="hil-ticker", daemon=True)
            self._ticker.start()

    def _on_sync(self, can_id: int, data: bytes) -> None:
        self.sync_count += 1
        began = self.clock.step()
        counter = data[0] if data else None
        for device in self.devices:  # _guarded, written out: the per-cycle path
            try:
                device.on_sync(counter)
            except Exception as err:  # noqa: BLE001 - one device's bug stays its own
                device.fault(err, "SYNC")
        now = self.clock.now_us
        self._world_and_observers(now)
        if self.cycle_observers:
            self._notify(self.cycle_observers, now)
        if not self.clock.stepped:
            self._poked.update(range(len(self.devices)))
            self._wake.set()
            ticker = self.ticker
            if ticker is not None:  # real time: the SYNC's handling is accounted,
                arrived = ticker.arrival_us()  # from when it was read, if the bus says
                if arrived is not None and arrived < began:
                    began = arrived
                ticker.sync_handled(began, self.clock.now_us)

    def _poke(self, device: VirtualDevice) -> None:
        """Real time: ``device`` handled a frame; tick it at the next slot."""
        self._poked.add(self._index[id(device)])
        if not self._wake.is_set():
            self._wake.set()

    def _advance(self, now: int | None = None) -> int | None:
        """Advance every device that has work at ``now`` (default: the clock's time; all,
        without a ticker's due times); returns the earliest due time of any device (None:
        none until a frame)."""
        if now is None:
            now = self.clock.now_us
        due, poked, tick_all = self._due, self._poked, self.tick_all
        self._poked = set()
        heartbeat_tick = self._heartbeat_tick if self.heartbeat_fast and not tick_all else ()
        earliest = None
        for i, device in enumerate(self.devices):
            when = due[i]
            if i in poked or (when is not None and when <= now) or tick_all:
                if heartbeat_tick and i not in poked and heartbeat_tick[i] is not None:
                    try:
                        sent = heartbeat_tick[i](now)
                    except Exception as err:  # noqa: BLE001 - one device's bug stays its own
                        device.fault(err, "tick")
                        sent = None
                    if sent is not None:  # only its heartbeat was due, and it is sent
                        due[i] = when = sent
                        if earliest is None or when < earliest:
                            earliest = when
                        continue
                try:
                    device.advance_to(now)
                except Exception as err:  # noqa: BLE001 - one device's bug stays its own
                    device.fault(err, "tick")
                try:
                    due[i] = when = device.next_due_us(now)
                except Exception as err:  # noqa: BLE001 - one device's bug stays its own
                    device.fault(err, "next due time")
                    due[i] = when = now
            if when is not None and (earliest is None or when < earliest):
                earliest = when
        self._world_and_observers(now)
        if self.world_step is not None or self.observers or tick_all:
            return now  # they run on every slot
        return earliest

    def world_truth(self, now_us: int) -> dict[str, float]:
        """The world's ``truth(now_us)`` after the latest step, evaluated once however many
        observers ask (the truth log and a recorder's ``/truth`` share the row; a world
        whose truth draws noise draws it once per step). Callers must not mutate it."""
        cached = self._truth
        if cached is not None and cached[0] == self._steps:
            return cached[1]
        values = self.world.truth(now_us)
        self._truth = (self._steps, values)
        return values

    def _world_and_observers(self, now_us: int) -> None:
        self._steps += 1
        if self.world_step is not None:
            try:
                self.world_step(now_us)
            except Exception as err:  # noqa: BLE001 - the devices go on
                self.dispatcher.record_error(None, "world step", err)
        if self.observers:
            self._notify(self.observers, now_us)

    def _notify(self, observers: list[Callable[[int], None]], now_us: int) -> None:
        for observer in observers:
            try:
                observer(now_us)
            except Exception as err:  # noqa: BLE001 - a broken observer must not stop the cycle
                self.dispatcher.record_error(None, "observer", err)

    @staticmethod
    def _guarded(device: VirtualDevice, fn: Callable, where: str, *args) -> None:
        try:
            fn(*args)
        except Exception as err:  # noqa: BLE001 - one device's bug stays its own
            device.fault(err, where)

    def _device_fault(self, node_id: int, where: str, error: BaseException) -> None:
        self.dispatcher.record_error(node_id, where, error)

    def _tick_loop(self) -> None:
        while self.ticker.wait(self._stop, self._next_due_us, self._wake):
            self.dispatcher.run_locked(self._tick)

    _next_due_us: int = 0  # the earliest device due time after the last tick

    def _tick(self) -> None:
        self._wake.clear()  # under the lock: a frame handled after this sets it again
        now = self.ticker.begin()
        due = self._advance(now)
        self._next_due_us = NEVER_US if due is None else due
        # a device poked during the tick (a frame another device sent it) is due at once
        self.ticker.end(now if self._poked else self._next_due_us)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2)
        self.dispatcher.stop()
        self.bus.shutdown()
