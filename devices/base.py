"""What every virtual device is to the daemon, whatever protocol it speaks.

The daemon attaches a device to its side of the bus through a :class:`BusPort`
(send a frame, subscribe a handler to a CAN-ID: the one dispatcher of that
side), gives it the device-side clock, and calls it at three moments:
``start`` (power on), ``on_sync`` (a SYNC arrived, the clock already stands
at this cycle's time) and ``advance_to`` (time moved on without a SYNC, only
in real time). Devices never read the wall clock.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Protocol

from hil.clock import DeviceClock

FrameHandler = Callable[[int, bytes], None]


class BusPort(Protocol):
    def send(self, can_id: int, data: bytes) -> None: ...

    def subscribe(self, can_id: int, handler: FrameHandler) -> None: ...

    def unsubscribe(self, can_id: int, handler: FrameHandler) -> None: ...


class VirtualDevice:
    """Base of all virtual devices: identity, port and clock."""

    kind: str = ""  # EDS/DBC stem and cell-file name of the device kind
    protocol: str = ""

    def __init__(self, node_id: int, clock: DeviceClock):
        self.node_id = node_id
        self.clock = clock
        self.port: BusPort | None = None

    def attach(self, port: BusPort) -> None:
        self.port = port

    def start(self) -> None:
        """Power on."""

    def on_sync(self, counter: int | None) -> None:
        """A SYNC frame arrived; the clock stands at this cycle's time."""

    def advance_to(self, now_us: int) -> None:
        """Time moved on (real-time ticks); run timers and physics up to ``now_us``."""

    def describe_file(self) -> Path | None:
        """The EDS or DBC file that describes this device to other tools."""
        return None

    def inject(self, fault: str, **params) -> None:
        """Inject a named fault (scenario schedule or live control)."""
        raise ValueError(f"{self.kind} node {self.node_id} has no fault {fault!r}")

    def world_state(self) -> dict[str, float]:
        """Physical truth the bus does not carry (for telemetry and metrics)."""
        return {}
