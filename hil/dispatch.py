"""The one dispatcher by CAN-ID on the device side of the bus.

All virtual devices of a daemon share one python-can Bus through a
:class:`Dispatcher`. Frames are handled run-to-completion, one at a time, in
arrival order: a frame a handler sends while another is being handled (a
device's own frames, which the other devices on this side must see as on a
real wire) is queued and handled after it. That order is what makes stepped
runs deterministic. A handler that raises is counted and logged, never allowed
to stop the dispatcher ("nothing crashes the daemon"); so is a frame tap
that raises (the frame is still sent and dispatched).

Remote (RTR), error and 29-bit frames are not dispatched: no device here
consumes them (they still reach the frame taps).
"""

from __future__ import annotations

import collections
import logging
import threading
import traceback
from typing import Callable

import can

from hil.clock import DeviceClock

log = logging.getLogger(__name__)

FrameHandler = Callable[[int, bytes], None]
#: (time_us, direction "rx"|"tx", can_id, data) observers: frame logs, recorders
FrameTap = Callable[[int, str, int, bytes], None]


class Dispatcher:
    """Subscriber table by CAN-ID over one bus, with local loopback between devices."""

    def __init__(self, bus: can.BusABC, clock: DeviceClock):
        self.bus = bus
        self.clock = clock
        self.handlers: dict[int, list[FrameHandler]] = collections.defaultdict(list)
        self.taps: list[FrameTap] = []
        self.lock = threading.RLock()
        self.handler_errors: list[str] = []
        self._pending: collections.deque[tuple[int, bytes]] = collections.deque()
        self._busy = False
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self.frames_rx = 0
        #: the python-can Message being fed while the taps see it (its flags: RTR,
        #: extended, error, FD); None while taps see a frame a device sent
        self.current_rx: can.Message | None = None
        self.frames_tx = 0

    # --- BusPort ------------------------------------------------------------------
    def subscribe(self, can_id: int, handler: FrameHandler) -> None:
        self.handlers[can_id].append(handler)

    def unsubscribe(self, can_id: int, handler: FrameHandler) -> None:
        handlers = self.handlers.get(can_id)
        if handlers and handler in handlers:
            handlers.remove(handler)

    def send(self, can_id: int, data: bytes) -> None:
        """Send a device frame to the wire and to the other devices of this side."""
        with self.lock:
            self.frames_tx += 1
            self._tap("tx", can_id, data)
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
            # subscribers are looked up when the frame is handled, not now: a device that
            # subscribes while the current frame is being handled (an NMT start entering
            # operational) sees the frames sent meanwhile, as on the wire
            self._pending.append((can_id, data))
            self._drain()

    # --- input --------------------------------------------------------------------
    def feed(self, msg: can.Message) -> None:
        """A frame from the wire."""
        with self.lock:
            self.frames_rx += 1
            data = bytes(msg.data)
            self.current_rx = msg
            self._tap("rx", msg.arbitration_id, data)
            self.current_rx = None
            if msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id:
                return
            self._pending.append((msg.arbitration_id, data))
            self._drain()

    def _tap(self, direction: str, can_id: int, data: bytes) -> None:
        """Show a frame to every tap; a failing tap is recorded like a failing handler."""
        now_us = self.clock.now_us
        for tap in self.taps:
            try:
                tap(now_us, direction, can_id, data)
            except Exception:  # noqa: BLE001 - a broken recorder must not stop the bus
                self._record_error(can_id, data)

    def _drain(self) -> None:
        if self._busy:
            return
        self._busy = True
        try:
            pending = self._pending
            while pending:
                can_id, data = pending.popleft()
                for handler in tuple(self.handlers.get(can_id, ())):
                    try:
                        handler(can_id, data)
                    except Exception:  # noqa: BLE001 - a device bug must not stop the bus
                        self._record_error(can_id, data)
        finally:
            self._busy = False

    def _record_error(self, can_id: int, data: bytes) -> None:
        text = f"handler error on 0x{can_id:03X} [{data.hex()}]:\n{traceback.format_exc()}"
        self.handler_errors.append(text)
        log.error(text)

    def run_locked(self, fn: Callable[[], None]) -> None:
        """Run device work (real-time ticks) under the dispatcher's lock and order."""
        with self.lock:
            self._busy = True
            try:
                fn()
            except Exception:  # noqa: BLE001
                self._record_error(-1, b"")
            finally:
                self._busy = False
            self._drain()

    # --- transport ------------------------------------------------------------------
    def start(self) -> None:
        """Start receiving: synchronously on the in-process bus, else by a reader thread."""
        if hasattr(self.bus, "on_frame"):
            self.bus.on_frame = self.feed
            return
        self._reader = threading.Thread(target=self._read_loop, name="hil-dispatch", daemon=True)
        self._reader.start()

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError as err:
                log.error("bus receive failed: %s", err)
                continue
            if msg is not None:
                self.feed(msg)

    def stop(self) -> None:
        self._stop.set()
        if hasattr(self.bus, "on_frame"):
            self.bus.on_frame = None
        if self._reader is not None:
            self._reader.join(timeout=2)
