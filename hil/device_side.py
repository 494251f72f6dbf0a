"""The device side of a cell: one bus, one dispatcher, the clock, the devices.

It owns the time model of ARCHITECTURE.md. On every SYNC (0x080) it steps
the clock (stepped time: exactly one cycle period; real time: the wall clock
just counts the cycle) and calls each device's ``on_sync`` in node-ID order,
then the world coupling (plants shared by several devices), then the
observers (telemetry, recorders: they see the state after the step). In real time a
ticker also advances devices between SYNCs so heartbeats, event timers and
physics run on the wall clock.
"""

from __future__ import annotations

import threading
from typing import Callable

import can

from devices.base import VirtualDevice
from hil.clock import DeviceClock
from hil.dispatch import Dispatcher
from hil.protocols import cia301 as c

TICK_S = 0.001  # real-time ticker period


class DeviceSide:
    """Hosts devices on one bus and drives them by SYNC (and, in real time, by a ticker)."""

    def __init__(self, bus: can.BusABC, clock: DeviceClock, devices: list[VirtualDevice],
                 world_step: Callable[[int], None] | None = None):
        ids = [d.node_id for d in devices]
        if len(ids) != len(set(ids)):
            raise ValueError(f"duplicate node IDs in {sorted(ids)}")
        self.bus = bus
        self.clock = clock
        self.devices = sorted(devices, key=lambda d: d.node_id)
        self.world_step = world_step
        #: ``observer(now_us)`` after every step of devices and world (telemetry, recorders)
        self.observers: list[Callable[[int], None]] = []
        self.dispatcher = Dispatcher(bus, clock)
        self.dispatcher.subscribe(c.SYNC_ID, self._on_sync)
        for device in self.devices:
            device.attach(self.dispatcher)
        self.sync_count = 0
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> None:
        """Power on every device (boot-up frames), then start receiving."""
        self.dispatcher.run_locked(lambda: [d.start() for d in self.devices])
        self.dispatcher.start()
        if not self.clock.stepped:
            self._ticker = threading.Thread(target=self._tick_loop, name="hil-ticker",
                                            daemon=True)
            self._ticker.start()

    def _on_sync(self, can_id: int, data: bytes) -> None:
        self.sync_count += 1
        self.clock.step()
        counter = data[0] if data else None
        for device in self.devices:
            device.on_sync(counter)
        if self.world_step is not None:
            self.world_step(self.clock.now_us)
        for observer in self.observers:
            observer(self.clock.now_us)

    def _advance(self) -> None:
        now = self.clock.now_us
        for device in self.devices:
            device.advance_to(now)
        if self.world_step is not None:
            self.world_step(now)
        for observer in self.observers:
            observer(now)

    def _tick_loop(self) -> None:
        while not self._stop.wait(TICK_S):
            self.dispatcher.run_locked(self._advance)

    def stop(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2)
        self.dispatcher.stop()
        self.bus.shutdown()
