"""The JR3 driver's receive path (raw frames on the bus listener, one batch decode per read)
against the driver as first written (canopen's subscriptions, each pair decoded as it
arrives, ``drivers.jr3._Jr3DriverReference``): the same frames give the same samples, bit
for bit, the same lost frames, first counter and reading, on the in-process bus and on
python-can's ``virtual`` interface (canopen's Notifier thread, as on real hardware)."""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from devices.jr3.bridge import Jr3Bridge
from drivers.jr3 import Jr3Driver, _Jr3DriverReference
from hil.bus import open_bus, open_network
from hil.clock import SteppedClock
from hil.device_side import DeviceSide
from hil.protocols import jr3_can as jr3

NODE = 0x20
FORCES, MOMENTS = jr3.cob_id(jr3.Op.FORCES, NODE), jr3.cob_id(jr3.Op.MOMENTS, NODE)
ACK = jr3.cob_id(jr3.Op.ACK, NODE)


def _pair(counter: int, k: int) -> list[tuple[int, bytes]]:
    forces = struct_data((37 * k % 2001 - 1000, -(k % 300), 16384 + k), counter)
    moments = struct_data((k % 17 - 8, 32767 if k % 5 == 0 else k, -32768), counter)
    return [(FORCES, forces), (MOMENTS, moments)]


def struct_data(counts, counter: int) -> bytes:
    return jr3.encode_data(counts, counter)


def _frames() -> list[tuple[int, bytes]]:
    """Pairs, a lost moment frame, a moment frame without its force frame, short frames,
    a state change (not initialised, then ready again) and the counter's wrap."""
    frames: list[tuple[int, bytes]] = []
    for counter in range(1, 5):
        frames += _pair(counter, counter)
    frames.append(_pair(5, 5)[0])  # its moment frame lost
    frames += _pair(6, 6)
    frames.append(_pair(7, 7)[1])  # its force frame lost
    frames += _pair(9, 9)
    frames.append((FORCES, _pair(10, 10)[0][1][:7]))  # short: ignored
    frames += [(ACK, b"\x01")] + _pair(11, 11) + [(ACK, b"\x00")]
    frames += _pair(65535, 12) + _pair(0, 13) + _pair(3, 14)
    return frames


def _wait_for(condition, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("frames did not arrive")
        time.sleep(0.005)


def _same(fast, reference) -> None:
    got, want = fast.take_samples(), reference.take_samples()
    assert [c for c, _ in got] == [c for c, _ in want]
    assert [w.tobytes() for _, w in got] == [w.tobytes() for _, w in want]
    assert fast.lost_frames == reference.lost_frames
    assert fast.first_counter == reference.first_counter
    a, b = fast.reading, reference.reading
    assert a.wrench.tobytes() == b.wrench.tobytes()
    assert (a.t_s, a.valid, a.source) == (b.t_s, b.valid, b.source)


@pytest.mark.parametrize("bus", ["inproc:jr3rx-i", "virtual:jr3rx-v"])
def test_the_batch_decode_is_the_per_pair_decode_bit_for_bit(bus):
    clock = SteppedClock(1000)
    bridge = Jr3Bridge(NODE, clock, init_time_us=0)
    side = DeviceSide(open_bus(bus), clock, [bridge])
    network = open_network(bus)
    now = [0.5]
    fast = Jr3Driver(network, NODE, clock=lambda: now[0])
    reference = _Jr3DriverReference(network, NODE, clock=lambda: now[0])
    side.start()

    def send(frames):
        for can_id, data in frames:
            side.dispatcher.run_locked(lambda: side.dispatcher.send(can_id, data))

    try:
        frames = _frames()
        pairs = 10  # the frames' complete pairs
        send(frames[:8])  # four pairs at the default scale (1 per count)
        _wait_for(lambda: len(reference._pending) == 4)
        fast.full_scales()  # the pairs so far at the scale they came with, then the bridge's
        reference.full_scales()
        assert fast.full_scale.tobytes() == reference.full_scale.tobytes()
        now[0] = 0.75
        send(frames[8:])
        _wait_for(lambda: len(reference._pending) == pairs)
        assert fast.lost_frames == reference.lost_frames > 0
        _same(fast, reference)
        send(_pair(20, 20))  # received, not yet taken, when the stream restarts
        _wait_for(lambda: len(reference._pending) == 1)
        reference._restart()  # both drivers restart at the one start command
        fast.start_async(0.0, 1000)  # the bridge acknowledges and sends its first pair
        _wait_for(lambda: len(reference._pending) == 2)
        send(_pair(40, 40) + _pair(42, 41))
        _wait_for(lambda: len(reference._pending) == 4)
        _same(fast, reference)
    finally:
        side.stop()
        network.disconnect()


def test_a_pair_reaches_the_driver_once_with_another_listener_on_the_network():
    """In process, a listener added to the network (a logger) makes frames messages
    again: the driver's callbacks run once per frame either way."""
    bus = "inproc:jr3rx-l"
    device = open_bus(bus)
    network = open_network(bus)
    fast = Jr3Driver(network, NODE)
    reference = _Jr3DriverReference(network, NODE)
    heard: list[int] = []

    class Keep(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            heard.append(msg.arbitration_id)

    try:
        for can_id, data in _pair(1, 1):
            device.send_frame(can_id, data)
        network.listeners.append(Keep())
        for can_id, data in _pair(2, 2):
            device.send_frame(can_id, data)
        assert heard == [FORCES, MOMENTS]
        got = fast.take_samples()
        assert [c for c, _ in got] == [1, 2] and fast.lost_frames == 0
        assert np.array_equal(
            np.array([w for _, w in got]), [w for _, w in reference.take_samples()]
        )
    finally:
        network.disconnect()
        device.shutdown()
