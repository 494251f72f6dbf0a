"""Frames per second through the in-process bus with all nodes attached.

The host sends N frames; we time until every device side has dispatched all of
them. Two loads: frames no device subscribes to (pure transport and dispatch)
and SDO upload requests to 0x1000 (each answered: two frames per request).

    ours      one ``inproc`` Bus for the device side, one dispatcher, three
              stepper cards attached, host on a second Bus of the channel;
    baseline  python-can ``virtual`` with one Bus per node (three canopen
              LocalNodes with the card's EDS, each on its own Network and
              Notifier thread), as canopen's examples do.

Target (issue 2): >= 30k frames/s with all nodes attached and >= 3x the
baseline; a saturated 1 Mbit/s classic CAN bus carries about 9k frames/s.

    python bench/bench_bus.py [--frames N]
"""

from __future__ import annotations

import argparse
import threading
import time

import can
import canopen

from devices.stepper.card import StepperCard
from hil.bus import open_bus
from hil.clock import SteppedClock
from hil.device_side import DeviceSide
from hil.protocols.eds import eds_path

NODES = (4, 5, 6)
UNSUBSCRIBED_ID = 0x18F  # a TPDO COB-ID of a node that is not in the cell
SDO_UPLOAD_1000 = bytes((0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0))


def ours(n_frames: int, sdo: bool) -> float:
    clock = SteppedClock(1000)
    side = DeviceSide(open_bus("inproc:bench"), clock, [StepperCard(i, clock) for i in NODES])
    host = open_bus("inproc:bench")
    side.start()
    msgs = [
        can.Message(
            arbitration_id=0x600 + NODES[k % 3] if sdo else UNSUBSCRIBED_ID,
            data=SDO_UPLOAD_1000,
            is_extended_id=False,
        )
        for k in range(n_frames)
    ]
    t0 = time.perf_counter()
    for msg in msgs:
        host.send(msg)
    elapsed = time.perf_counter() - t0
    assert side.dispatcher.frames_rx == n_frames
    side.stop()
    host.shutdown()
    return n_frames / elapsed


def baseline(n_frames: int, sdo: bool) -> float:
    counted = threading.Semaphore(0)
    networks = []
    for node_id in NODES:
        network = canopen.Network()
        network.connect(interface="virtual", channel="bench-naive", receive_own_messages=False)
        network.create_node(node_id, str(eds_path("stepper_card")))
        network.notifier.add_listener(_Counter(counted))
        networks.append(network)
    host = can.Bus(interface="virtual", channel="bench-naive", receive_own_messages=False)
    msgs = [
        can.Message(
            arbitration_id=0x600 + NODES[k % 3] if sdo else UNSUBSCRIBED_ID,
            data=SDO_UPLOAD_1000,
            is_extended_id=False,
        )
        for k in range(n_frames)
    ]
    t0 = time.perf_counter()
    for msg in msgs:
        host.send(msg)
    expected = n_frames * len(NODES) + (n_frames * (len(NODES) - 1) if sdo else 0)
    for _ in range(expected):
        counted.acquire()
    elapsed = time.perf_counter() - t0
    for network in networks:
        network.disconnect()
    host.shutdown()
    return n_frames / elapsed


class _Counter(can.Listener):
    def __init__(self, semaphore):
        self.semaphore = semaphore

    def on_message_received(self, msg):
        self.semaphore.release()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30_000)
    args = parser.parse_args()
    print(f"{args.frames} frames from the host, 3 stepper-card nodes attached")
    for label, sdo in (("unsubscribed frames", False), ("SDO upload requests", True)):
        base = baseline(args.frames, sdo)
        lean = ours(args.frames, sdo)
        print(
            f"  {label:<20} baseline {base:9.0f} frames/s   ours {lean:9.0f} frames/s   "
            f"ratio {lean / base:5.2f}"
        )


if __name__ == "__main__":
    main()
