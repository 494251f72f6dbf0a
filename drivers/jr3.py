"""Host driver for a JR3 force/torque sensor behind the JR3-to-CAN bridge (its own dialect).

This protocol only (``hil.protocols.jr3_can``), over any python-can bus that a
``canopen.Network`` carries (the network is just the bus and its dispatcher
here; the bridge is no CANopen node): start and stop synchronous or
asynchronous streaming, set the filter, zero the offsets, read the state
and the full scales, reset. Commands wait for the bridge's acknowledge (up
to ``timeout_s``) except ``reset``, which the bridge acknowledges only when
its re-initialisation has finished (device time: in stepped runs it needs
SYNCs to pass). Works against the real bridge firmware.

Data: each force frame (0x600 + ID) and moment frame (0x680 + ID) carries the
bridge's frame counter; a pair with the same counter is one sample, in N and
N·m (full scale × counts / 16384, with the full scales read from the
bridge: forces in N, moments in 0.1 N·m on the wire). A jump in the counter is counted in
``lost_frames``. The driver is
a :class:`drivers.force_torque.ForceTorqueSensor`.

Receiving: the data frames are taken on the network's bus listener
(``drivers.canopen_master.CyclicPdos.subscribe``: on a python-can bus a listener of
canopen's Notifier, on the in-process bus fed synchronously), not through canopen's
per-frame notify chain; a moment frame whose force frame came keeps the two frames
(bytes) and the pair's receive time and state. They are decoded together, with one
precompiled struct and one numpy product per batch, when the host takes them:
``read()`` (the host loop, every cycle), ``take_samples``, ``reading``,
``lost_frames``, ``first_counter`` and before anything that changes the decoding (a
start, the full scales). The values are those of decoding each pair as it arrives
(:class:`_Jr3DriverReference`, ``tests/test_jr3_driver_fast_vs_reference.py``).
Acknowledges and the bootup stay canopen subscriptions (a few frames a run).
"""

from __future__ import annotations

import collections
import struct
import threading
import time
from typing import Callable

import canopen
import numpy as np

from drivers.canopen_master import cyclic_pdos
from drivers.force_torque import WrenchReading
from hil.protocols import jr3_can as jr3


_DATA = struct.Struct("<3hH")  # jr3_can.decode_data's layout: three int16 counts, the counter
_READY = int(jr3.State.READY)


class Jr3Error(RuntimeError):
    """The bridge did not answer a command, or answered that it is not initialised."""


class Jr3Driver:
    def __init__(
        self,
        network: canopen.Network,
        node_id: int = jr3.DEFAULT_NODE_ID,
        *,
        timeout_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.network = network
        self.node_id = node_id
        self.timeout_s = timeout_s
        self.clock = clock
        self.state: int | None = None
        self.booted = False
        self.full_scale = np.ones(6)  # N, N·m per 16384 counts, until read from the bridge
        self._lost_frames = 0
        self._first_counter: int | None = None
        self._acks: list[bytes] = []
        self._ack_event = threading.Condition()
        self._forces: dict[int, bytes] = {}
        #: received pairs not yet decoded: (force frame, moment frame, receive time, state)
        #: (a deque: appended in the receiving thread, taken in the host's)
        self._received: collections.deque[tuple[bytes, bytes, float, int | None]] = (
            collections.deque()
        )
        self._pending: list[tuple[int, np.ndarray]] = []
        self._last_counter: int | None = None
        self._reading = WrenchReading(source="jr3")
        network.subscribe(jr3.cob_id(jr3.Op.ACK, node_id), self._on_ack)
        network.subscribe(jr3.cob_id(jr3.Op.BOOTUP, node_id), self._on_bootup)
        self._subscribe_data(network)

    def _subscribe_data(self, network: canopen.Network) -> None:
        """The force and moment frames, on the network's bus listener (raw frames)."""
        receiver = cyclic_pdos(network)
        receiver.subscribe(jr3.cob_id(jr3.Op.FORCES, self.node_id), self._on_forces)
        receiver.subscribe(jr3.cob_id(jr3.Op.MOMENTS, self.node_id), self._on_moments)

    # --- commands ------------------------------------------------------------------------
    def _command(self, op: int, payload: bytes = b"", wait: bool = True) -> bytes | None:
        with self._ack_event:
            self._acks.clear()
        self.network.send_message(jr3.cob_id(op, self.node_id), payload)
        if not wait:
            return None
        deadline = time.monotonic() + self.timeout_s
        with self._ack_event:
            while not self._acks:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise Jr3Error(
                        f"JR3 node 0x{self.node_id:02X}: no acknowledge to op code "
                        f"0x{op:03X} within {self.timeout_s} s"
                    )
                self._ack_event.wait(remaining)
            ack = self._acks[0]
        self.state = ack[0] if ack else None
        return ack

    def start_sync(self, cutoff_hz: float = 0.0) -> None:
        self._restart()
        self._command(jr3.Op.START_SYNC, jr3.encode_start_sync(cutoff_hz))

    def start_async(self, cutoff_hz: float, period_us: int) -> None:
        self._restart()
        self._command(jr3.Op.START_ASYNC, jr3.encode_start_async(cutoff_hz, period_us))

    def stop(self) -> None:
        self._command(jr3.Op.STOP)

    def zero_offsets(self) -> None:
        self._command(jr3.Op.ZERO_OFFSETS)

    def set_filter(self, cutoff_hz: float) -> None:
        self._command(jr3.Op.SET_FILTER, jr3.encode_set_filter(cutoff_hz))

    def get_state(self) -> int:
        return self._command(jr3.Op.GET_STATE)[0]

    def reset(self) -> None:
        """Re-initialise the bridge; its acknowledge comes when that has finished."""
        self.booted = False
        self._command(jr3.Op.RESET, wait=False)

    def full_scales(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Read the force (N) and moment (N·m) full scales; the wrench scaling uses them."""
        _state, forces_n = jr3.decode_ack(self._command(jr3.Op.GET_FS_FORCES))
        _state, moments_dnm = jr3.decode_ack(self._command(jr3.Op.GET_FS_MOMENTS))
        if forces_n is None or moments_dnm is None:
            raise Jr3Error(f"JR3 node 0x{self.node_id:02X}: full-scale reply without scales")
        forces = tuple(float(v) for v in forces_n)
        moments = tuple(v * jr3.MOMENT_FS_UNIT_NM for v in moments_dnm)
        self._decode()  # the pairs received so far, at the scales they came with
        self.full_scale = np.array(forces + moments, dtype=float)
        return forces, moments

    @property
    def data_ids(self) -> list[int]:
        """The CAN-IDs of the force and moment frames (what a SYNC barrier waits for)."""
        return [jr3.cob_id(jr3.Op.FORCES, self.node_id), jr3.cob_id(jr3.Op.MOMENTS, self.node_id)]

    @property
    def ready(self) -> bool:
        return self.state == jr3.State.READY

    # --- data ------------------------------------------------------------------------------
    @property
    def lost_frames(self) -> int:
        """Pairs missing from the counter's sequence since the driver was made."""
        self._decode()
        return self._lost_frames

    @lost_frames.setter
    def lost_frames(self, value: int) -> None:
        self._decode()
        self._lost_frames = value

    @property
    def first_counter(self) -> int | None:
        """The counter of the first pair since the last start (None: none yet)."""
        self._decode()
        return self._first_counter

    @first_counter.setter
    def first_counter(self, value: int | None) -> None:
        self._decode()
        self._first_counter = value

    def _restart(self) -> None:
        self._decode()  # the pairs before the start, against the counter before it
        self._forces.clear()
        self._last_counter = None
        self._first_counter = None

    def _on_ack(self, can_id: int, data: bytes, timestamp: float) -> None:
        with self._ack_event:
            self._acks.append(bytes(data))
            self._ack_event.notify_all()
        if data:
            self.state = data[0]

    def _on_bootup(self, can_id: int, data: bytes, timestamp: float) -> None:
        self.booted = True

    def _on_forces(self, can_id: int, data) -> None:
        if len(data) >= 8:
            self._forces[data[6] | data[7] << 8] = bytes(data)

    def _on_moments(self, can_id: int, data) -> None:
        if len(data) < 8:
            return
        forces = self._forces.pop(data[6] | data[7] << 8, None)
        if forces is not None:
            self._received.append((forces, bytes(data), self.clock(), self.state))

    def _decode(self) -> None:
        """The pairs received since the last call, decoded as one batch (see the module
        docstring): counts, the wrench ``counts * full_scale / 16384`` (elementwise: the
        bits of one pair's product), the counter's gaps, the reading of the last pair."""
        received = self._received
        n = len(received)
        if not n:
            return
        unpack = _DATA.unpack_from
        popleft = received.popleft
        counts: list[int] = []
        extend = counts.extend
        counters: list[int] = []
        item = None
        for _ in range(n):
            item = popleft()
            f0, f1, f2, counter = unpack(item[0])
            m0, m1, m2, _ = unpack(item[1])
            extend((f0, f1, f2, m0, m1, m2))
            counters.append(counter)
        wrenches = np.array(counts, dtype=float).reshape(n, 6) * self.full_scale
        wrenches /= jr3.FULL_SCALE_COUNTS
        last = self._last_counter
        lost = 0
        for counter in counters:
            if last is not None:
                lost += (counter - last - 1) % 65536
            last = counter
        self._lost_frames += lost
        if self._first_counter is None:
            self._first_counter = counters[0]
        self._last_counter = last
        self._pending.extend(zip(counters, wrenches))
        self._last_pair = (wrenches[-1], item[2], item[3])
        self._reading = None  # made from _last_pair when asked for

    def read(self) -> None:
        """Decode the pairs received since the last call (``take_samples``, ``reading``)."""
        self._decode()

    def take_samples(self) -> list[tuple[int, np.ndarray]]:
        """The (counter, wrench) samples received since the last call, oldest first."""
        self._decode()
        samples, self._pending = self._pending, []
        return samples

    def clear_samples(self) -> None:
        self._decode()
        self._pending = []

    @property
    def reading(self) -> WrenchReading:
        self._decode()
        reading = self._reading
        if reading is None:
            wrench, t_s, state = self._last_pair
            reading = self._reading = WrenchReading(wrench, t_s, state == _READY, "jr3")
        return reading


class _Jr3DriverReference(Jr3Driver):
    """The driver as first written: the force and moment frames through canopen's
    subscriptions (``network.notify``), each pair decoded as its moment frame arrives,
    one numpy product per pair. ``tests/test_jr3_driver_fast_vs_reference.py``
    compares :class:`Jr3Driver` with it on the same frames."""

    def _subscribe_data(self, network: canopen.Network) -> None:
        network.subscribe(jr3.cob_id(jr3.Op.FORCES, self.node_id), self._on_forces_frame)
        network.subscribe(jr3.cob_id(jr3.Op.MOMENTS, self.node_id), self._on_moments_frame)

    def _on_forces_frame(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) >= 8:
            self._forces[jr3.decode_data(data)[1]] = bytes(data)

    def _on_moments_frame(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) < 8:
            return
        moment_counts, counter = jr3.decode_data(data[:8])
        forces = self._forces.pop(counter, None)
        if forces is None:
            return
        counts = np.array(jr3.decode_data(forces[:8])[0] + moment_counts, dtype=float)
        wrench = counts * self.full_scale / jr3.FULL_SCALE_COUNTS
        if self._last_counter is not None:
            gap = (counter - self._last_counter - 1) % 65536
            self._lost_frames += gap
        if self._first_counter is None:
            self._first_counter = counter
        self._last_counter = counter
        self._pending.append((counter, wrench))
        self._reading = WrenchReading(wrench, self.clock(), self.ready, "jr3")
