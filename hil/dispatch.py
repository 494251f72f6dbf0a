"""The one dispatcher by CAN-ID on the device side of the bus.

All virtual devices of a daemon share one python-can Bus through a
:class:`Dispatcher`. Frames are handled run-to-completion, one at a time, in
arrival order: a frame a handler sends while another is being handled (a
device's own frames, which the other devices on this side must see as on a
real wire) is queued and handled after it. That order is what makes stepped
runs deterministic. A handler that raises is counted and logged, never allowed
to stop the dispatcher ("nothing crashes the daemon"); so is a frame tap
that raises (the frame is still sent and dispatched). The device side
attributes a device's exceptions to it (``hil.device_side``), so the device
enters its error state; the dispatcher's own catch is the last line.

Bounded memory under any frame stream:

- handler errors go to :class:`HandlerErrors`: a count per (node, exception
  kind), the first error and the last :data:`RECENT_ERRORS` in a ring; the
  log shows the 1st, 10th, 100th, ... error of each (node, kind) only;
- one frame from the wire (or one tick of device work) and the frames the
  devices send while it is handled form a cascade; at most
  :data:`MAX_PENDING` frames of a cascade are delivered to this side's
  devices (a SYNC makes every device send a few). Beyond it, a frame still
  goes to the wire but not to the devices of this side, as a CAN
  controller's full receive FIFO loses frames (data overrun); each loss is
  counted in ``frames_overrun``. Only handlers that answer each other's
  frames without end reach the bound, and the bound ends such a loop (it
  bounds the pending queue too).

Remote (RTR), error and 29-bit frames are not dispatched: no device here
consumes them (they still reach the frame taps).
"""

from __future__ import annotations

import collections
import logging
import threading
import traceback
from dataclasses import dataclass
from typing import Callable

import can

from hil.clock import DeviceClock

log = logging.getLogger(__name__)

FrameHandler = Callable[[int, bytes], None]
#: (time_us, direction "rx"|"tx", can_id, data) observers: frame logs, recorders
FrameTap = Callable[[int, str, int, bytes], None]

RECENT_ERRORS = 32
"""Handler errors kept in full (with traceback) besides the first one."""
MAX_SOURCES = 256
"""Distinct (node, kind) counters; further sources are counted under (None, "other")."""
MAX_PENDING = 4096
TX_QUEUE_WAIT_S = 0.1  # longest wait for room in the bus's transmit queue
"""Frames of one cascade delivered to this side's devices (see the module docstring)."""


@dataclass(frozen=True)
class HandlerError:
    """One exception a handler raised; the traceback is formatted only when read."""

    time_us: int
    node: int | None  # the device it is attributed to (None: no device, e.g. a tap)
    where: str  # what was being handled: "SYNC", "frame 0x604 [...]", "observer", ...
    error: BaseException

    @property
    def kind(self) -> str:
        return type(self.error).__name__

    def text(self) -> str:
        who = "device side" if self.node is None else f"node {self.node}"
        trace = "".join(traceback.format_exception(self.error))
        return f"handler error of {who} at t = {self.time_us} us in {self.where}:\n{trace}"

    def __str__(self) -> str:
        return self.text()


class HandlerErrors:
    """Counts of handler errors per (node, kind), the first one and a ring of the last ones.

    Memory is fixed whatever the frame stream: ``count`` and ``by_source``
    (at most :data:`MAX_SOURCES` keys), ``first`` and ``recent`` (a ring of
    :data:`RECENT_ERRORS`). Logging is rate-limited by count, not by clock:
    the 1st, 10th, 100th, ... error of each (node, kind) is logged (the first
    with its traceback), so a flood costs a few lines, deterministically.
    """

    def __init__(self, recent: int = RECENT_ERRORS):
        self.count = 0
        self.by_source: dict[tuple[int | None, str], int] = {}
        self.first: HandlerError | None = None
        self.recent: collections.deque[HandlerError] = collections.deque(maxlen=recent)

    def record(self, time_us: int, node: int | None, where: str, error: BaseException) -> None:
        entry = HandlerError(time_us, node, where, error)
        self.count += 1
        key = (node, entry.kind)
        if key not in self.by_source and len(self.by_source) >= MAX_SOURCES:
            key = (None, "other")
        n = self.by_source.get(key, 0) + 1
        self.by_source[key] = n
        if self.first is None:
            self.first = entry
        else:
            self.recent.append(entry)
        if n == 1:
            log.error("%s", entry.text())
        elif _power_of_ten(n):
            log.error(
                "handler error #%d of node %s, %s, latest in %s: %s",
                n,
                node,
                entry.kind,
                where,
                error,
            )

    def entries(self) -> list[HandlerError]:
        """The first error, then the last ones kept (oldest first)."""
        return ([] if self.first is None else [self.first]) + list(self.recent)

    def __len__(self) -> int:
        return self.count


def _power_of_ten(n: int) -> bool:
    while n % 10 == 0:
        n //= 10
    return n == 1


class Dispatcher:
    """Subscriber table by CAN-ID over one bus, with local loopback between devices."""

    def __init__(self, bus: can.BusABC, clock: DeviceClock):
        self.bus = bus
        self.clock = clock
        #: CAN-ID -> its handlers, a tuple replaced on (un)subscribe: the drain iterates it
        #: without a copy, and a handler that (un)subscribes does not change the frame's list
        self.handlers: dict[int, tuple[FrameHandler, ...]] = collections.defaultdict(tuple)
        self.taps: list[FrameTap] = []
        self.lock = threading.RLock()
        #: True when the calling thread holds ``lock`` (with ``_busy``: it is handling a cascade)
        self._lock_is_mine = self.lock._is_owned
        self.errors = HandlerErrors()
        self._pending: collections.deque[tuple[int, bytes]] = collections.deque()
        self._busy = False
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self.frames_rx = 0
        #: the python-can Message being fed while the taps see it (its flags: RTR,
        #: extended, error, FD); None while taps see a frame a device sent
        self.current_rx: can.Message | None = None
        self.frames_tx = 0
        self.frames_overrun = 0  # frames not delivered locally (cascade bound), see MAX_PENDING
        self._cascade = 0  # frames delivered locally in the current cascade
        self._inproc = hasattr(bus, "send_frame")  # hil.inproc: frames without can.Message

    @property
    def handler_errors(self) -> list[str]:
        """Texts of the first and the last handler errors kept (``errors.count``: all)."""
        return [entry.text() for entry in self.errors.entries()]

    def record_error(self, node: int | None, where: str, error: BaseException) -> None:
        """Count an exception a handler raised (attributed to ``node``, None: none)."""
        self.errors.record(self.clock.now_us, node, where, error)

    # --- BusPort ------------------------------------------------------------------
    def subscribe(self, can_id: int, handler: FrameHandler) -> None:
        handlers = self.handlers
        handlers[can_id] = dict.get(handlers, can_id, ()) + (handler,)

    def unsubscribe(self, can_id: int, handler: FrameHandler) -> None:
        handlers = self.handlers
        current = dict.get(handlers, can_id, ())
        if handler in current:
            i = current.index(handler)
            rest = current[:i] + current[i + 1 :]
            if rest:
                handlers[can_id] = rest
            else:
                del handlers[can_id]

    def send(self, can_id: int, data: bytes) -> None:
        """Send a device frame to the wire and to the other devices of this side."""
        if self._busy and self._lock_is_mine():
            # a device's frame while this thread handles a cascade (the per-frame path: a
            # SYNC's TPDOs, answers): the lock is held already and the drain that runs
            # will deliver it
            self._transmit(can_id, data)
            return
        with self.lock:
            if not self._busy:
                self._cascade = 0  # a device sends outside any handling: a new cascade
            self._transmit(can_id, data)
            if not self._busy:
                self._drain()

    def _transmit(self, can_id: int, data: bytes) -> None:
        """Count, tap, send to the wire and queue for this side's devices (lock held)."""
        self.frames_tx += 1
        if self.taps:
            self._tap("tx", can_id, data)
        if self._inproc:  # no can.Message for receivers that take raw data frames
            self.bus.send_frame(can_id, data)
        else:
            # a transmit queue that is full for a moment (a loaded SocketCAN host) is
            # waited out, as a controller's firmware retries, instead of failing the send
            self.bus.send(
                can.Message(arbitration_id=can_id, data=data, is_extended_id=False),
                timeout=TX_QUEUE_WAIT_S,
            )
        # subscribers are looked up when the frame is handled, not now: a device that
        # subscribes while the current frame is being handled (an NMT start entering
        # operational) sees the frames sent meanwhile, as on the wire
        if self._cascade < MAX_PENDING:  # _enqueue, inline: the per-frame path
            self._cascade += 1
            self._pending.append((can_id, data))
        else:
            self._enqueue(can_id, data)

    # --- input --------------------------------------------------------------------
    def feed(self, msg: can.Message) -> None:
        """A frame from the wire."""
        with self.lock:
            self._cascade = 0
            self.frames_rx += 1
            data = bytes(msg.data)
            self.current_rx = msg
            self._tap("rx", msg.arbitration_id, data)
            self.current_rx = None
            if msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id:
                return
            self._enqueue(msg.arbitration_id, data)
            self._drain()

    def feed_data(self, can_id: int, data: bytes) -> bool:
        """A classic 11-bit data frame from the wire without a can.Message (``hil.inproc``'s
        ``on_data``); the taps see it as such (``current_rx`` None)."""
        with self.lock:
            self._cascade = 1  # a new cascade, this frame its first (_enqueue, inline)
            self.frames_rx += 1
            if self.taps:
                self._tap("rx", can_id, data)
            self._pending.append((can_id, data))
            if not self._busy:
                self._drain()
        return True

    def _enqueue(self, can_id: int, data: bytes) -> None:
        if self._cascade >= MAX_PENDING:
            self.frames_overrun += 1
            if _power_of_ten(self.frames_overrun):
                log.error(
                    "a cascade of more than %d frames: %d frames not delivered to this "
                    "side's devices",
                    MAX_PENDING,
                    self.frames_overrun,
                )
            return
        self._cascade += 1
        self._pending.append((can_id, data))

    def _tap(self, direction: str, can_id: int, data: bytes) -> None:
        """Show a frame to every tap; a failing tap is recorded like a failing handler."""
        now_us = self.clock.now_us
        for tap in self.taps:
            try:
                tap(now_us, direction, can_id, data)
            except Exception as err:  # noqa: BLE001 - a broken recorder must not stop the bus
                self.record_error(
                    None, f"frame tap, {direction} 0x{can_id:03X} [{data.hex()}]", err
                )

    def _drain(self) -> None:
        if self._busy:
            return
        self._busy = True
        try:
            pending = self._pending
            while pending:
                can_id, data = pending.popleft()
                for handler in self.handlers.get(can_id, ()):
                    try:
                        handler(can_id, data)
                    except Exception as err:  # noqa: BLE001 - a device bug must not stop the bus
                        self.record_error(None, f"frame 0x{can_id:03X} [{data.hex()}]", err)
        finally:
            self._busy = False

    def run_locked(self, fn: Callable[[], None]) -> None:
        """Run device work (real-time ticks) under the dispatcher's lock and order."""
        with self.lock:
            self._cascade = 0
            self._busy = True
            try:
                fn()
            except Exception as err:  # noqa: BLE001
                self.record_error(None, getattr(fn, "__name__", "device work"), err)
            finally:
                self._busy = False
            self._drain()

    # --- transport ------------------------------------------------------------------
    def start(self) -> None:
        """Start receiving: synchronously on the in-process bus, else by a reader thread."""
        if hasattr(self.bus, "on_frame"):
            self.bus.on_frame = self.feed
            if hasattr(self.bus, "on_data"):
                self.bus.on_data = self.feed_data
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
            if hasattr(self.bus, "on_data"):
                self.bus.on_data = None
        if self._reader is not None:
            self._reader.join(timeout=2)
