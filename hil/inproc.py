"""A lean, synchronous in-process CAN bus for python-can (interface ``hil_inproc``).

python-can's ``virtual`` interface copies every frame into a queue per
attached bus and needs a receive thread per side; at ~20 µs a frame that alone
caps stepped simulation speed. Here ``send`` hands the same immutable
:class:`can.Message` to every other bus on the channel, and a bus that set
``on_frame`` handles it synchronously, in the sender's thread, before ``send``
returns. A bus without ``on_frame`` queues frames for ``recv`` like any
python-can bus, so python-can tools (Notifier, loggers) work unchanged.

``send_frame(can_id, data)`` is the same for a classic 11-bit data frame
without building a :class:`can.Message` for a receiver that set ``on_data``
(``on_data(can_id, data)`` returns True when it took the frame); a message is
built, once, only for receivers that did not take it.

Rules that make the synchronous path safe: receivers treat messages as
read-only, and a frame callback that sends re-enters the other side (the
device-side dispatcher queues re-entrant frames, see ``hil.dispatch``).
Registered as a python-can entry point, so ``can.Bus(interface="hil_inproc",
channel="cell")`` works too.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Callable

import can


class _Channel:
    """The buses attached to one channel: tuples replaced (under the lock) on attach and
    shutdown, so ``send`` iterates its bus's peers without a copy."""

    def __init__(self):
        self.buses: tuple[InprocBus, ...] = ()

    def set_buses(self, buses: tuple[InprocBus, ...]) -> None:
        self.buses = buses
        for bus in buses:
            bus._peers = tuple(other for other in buses if other is not bus)


_channels: dict[str, _Channel] = {}
_channels_lock = threading.Lock()


class InprocBus(can.BusABC):
    """One attachment to an in-process channel."""

    def __init__(self, channel: str = "cell", **kwargs):
        super().__init__(channel=channel, **kwargs)
        self.channel = str(channel)
        self.channel_info = f"hil in-process channel {self.channel!r}"
        self.on_frame: Callable[[can.Message], None] | None = None
        #: ``on_data(can_id, data) -> bool``: takes data frames sent by ``send_frame``
        self.on_data: Callable[[int, bytes], bool] | None = None
        self._queue: collections.deque[can.Message] = collections.deque()
        self._ready = threading.Condition()
        #: the other buses of the channel (set by the channel)
        self._peers: tuple[InprocBus, ...] = ()
        with _channels_lock:
            self._link = _channels.setdefault(self.channel, _Channel())
            self._link.set_buses(self._link.buses + (self,))
        self._open = True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("bus is shut down")
        msg.timestamp = time.time()
        msg.channel = self.channel
        for peer in self._peers:
            peer._deliver(msg)

    def send_frame(self, can_id: int, data: bytes) -> None:
        """``send`` of a classic 11-bit data frame; a ``can.Message`` only if a receiver
        needs one (``data`` is immutable bytes, shared as the message is)."""
        if not self._open:
            raise can.CanOperationError("bus is shut down")
        msg = None
        for peer in self._peers:
            take = peer.on_data
            if take is not None and take(can_id, data):
                continue
            if msg is None:
                msg = can.Message(
                    timestamp=time.time(),
                    arbitration_id=can_id,
                    data=data,
                    is_extended_id=False,
                    channel=self.channel,
                )
            peer._deliver(msg)

    def _deliver(self, msg: can.Message) -> None:
        handler = self.on_frame
        if handler is not None:
            handler(msg)
            return
        with self._ready:
            self._queue.append(msg)
            self._ready.notify()

    def _recv_internal(self, timeout: float | None):
        with self._ready:
            if not self._queue:
                self._ready.wait(timeout)
            if self._queue:
                return self._queue.popleft(), False
        return None, False

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            with _channels_lock:
                link = self._link
                link.set_buses(tuple(bus for bus in link.buses if bus is not self))
                self._peers = ()
                if not link.buses and _channels.get(self.channel) is link:
                    del _channels[self.channel]
        super().shutdown()
