"""What every virtual device is to the daemon, whatever protocol it speaks.

The daemon attaches a device to its side of the bus through a :class:`BusPort`
(send a frame, subscribe a handler to a CAN-ID: the one dispatcher of that
side), gives it the device-side clock, and calls it at three moments:
``start`` (power on), ``on_sync`` (a SYNC arrived, the clock already stands
at this cycle's time) and ``advance_to`` (time moved on without a SYNC, only
in real time). Devices never read the wall clock.

Idle devices (real time only): after each ``advance_to`` the device side asks
:meth:`VirtualDevice.next_due_us` when the device next has work of its own (a
heartbeat, an event timer, a stream slot, a plant that moves); ``None`` means
nothing until a frame arrives. The real-time ticker calls ``advance_to`` of a
device only at or after that time (on the tick grid), and at the next tick
after any frame the device handled or any SYNC (a frame may change anything).
A device that answers a due time must mean it: until then, skipping its ticks
changes none of its outputs, and one later ``advance_to`` over the whole gap
(or a frame handler's own catch-up) gives what the skipped ticks would have
given, at a cost that does not grow with the gap. The default answer is "every
tick" (``now_us``), so a device kind that does not declare it behaves as before.
Stepped time does not ask: every device steps on every SYNC.

Fault isolation: an exception in a device's own code (a firmware bug) must
cost that device, never the bus or the others. Whoever runs device code (the
device side's port and SYNC loop, a device guarding its own application
hooks) hands the exception to :meth:`VirtualDevice.fault`: it is counted
through ``fault_sink`` (the dispatcher's handler-error ring) and the device
enters its error state the way its firmware does (``enter_error_state``:
CANopen devices in ``devices.canopen.node``, the JR3 bridge in its module).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable, Protocol

from hil.clock import DeviceClock

FrameHandler = Callable[[int, bytes], None]
#: (node ID, where, exception) -> None: counts a device's exception
FaultSink = Callable[[int, str, BaseException], None]

log = logging.getLogger(__name__)


def _log_fault(node_id: int, where: str, error: BaseException) -> None:
    """The sink of a device that no device side hosts (bench, unit tests)."""
    log.error("node %d raised in %s", node_id, where, exc_info=error)


class BusPort(Protocol):
    def send(self, can_id: int, data: bytes) -> None: ...

    def subscribe(self, can_id: int, handler: FrameHandler) -> None: ...

    def unsubscribe(self, can_id: int, handler: FrameHandler) -> None: ...


class VirtualDevice:
    """Base of all virtual devices: identity, port and clock."""

    kind: str = ""  # EDS/DBC stem and cell-file name of the device kind
    protocol: str = ""
    #: the node IDs of ARCHITECTURE.md this kind takes in the default cell
    DEFAULT_NODE_IDS: tuple[int, ...] = ()

    def __init__(self, node_id: int, clock: DeviceClock):
        self.node_id = node_id
        self.clock = clock
        self.port: BusPort | None = None
        self.fault_sink: FaultSink = _log_fault

    def attach(self, port: BusPort) -> None:
        self.port = port

    def start(self) -> None:
        """Power on."""

    def on_sync(self, counter: int | None) -> None:
        """A SYNC frame arrived; the clock stands at this cycle's time."""

    def advance_to(self, now_us: int) -> None:
        """Time moved on (real-time ticks); run timers and physics up to ``now_us``."""

    def next_due_us(self, now_us: int) -> int | None:
        """The earliest device time after ``now_us`` (the time of the ``advance_to`` just
        run) at which this device has work without a frame: a value at or before
        ``now_us`` means every tick, None nothing until a frame arrives (see the
        module docstring). Default: every tick."""
        return now_us

    def timing_counts(self) -> dict[str, int]:
        """What this device owed the bus and sent late or not at all in real time, by name
        (counts; µs where the name ends in ``_us``). The daemon prints them when it stops."""
        return {}

    def fault(self, error: BaseException, where: str) -> None:
        """Device code raised ``error`` while handling ``where``: count it, enter the error state.

        Never raises: a failing error state is counted too.
        """
        self.fault_sink(self.node_id, where, error)
        try:
            self.enter_error_state(where)
        except Exception as again:  # noqa: BLE001 - the error state must not stop the bus
            self.fault_sink(self.node_id, f"error state after {where}", again)

    def enter_error_state(self, where: str) -> None:
        """What the firmware does after an internal software error (device kinds say)."""

    def describe_file(self) -> Path | None:
        """The EDS or DBC file that describes this device to other tools."""
        return None

    def inject(self, fault: str, **params) -> None:
        """Inject a named fault (scenario schedule or live control)."""
        raise ValueError(f"{self.kind} node {self.node_id} has no fault {fault!r}")

    def world_state(self) -> dict[str, float]:
        """Physical truth the bus does not carry (for telemetry and metrics)."""
        return {}
