"""The lean frame path (docs/frame_path.md) against the plain forms it replaces.

- RPDO data taking effect (``PdoChannel.apply``, the EDS limits, validators and write hooks
  written out) against ``ObjectStore.check_range`` + ``write_value`` per object, on every
  device kind with RPDOs, with random data (values outside the limits and refused ones
  included);
- the CiA 402 driver's compiled field setters against ``setattr`` per field;
- the PDO engine's flags (operational, synchronous data waiting) through NMT changes;
- the dispatcher: a frame sent by a thread that does not hold the cascade waits for it;
- the host barrier wakes a waiting thread however the frames and the wait interleave;
- the in-process host path: canopen's subscribers get data frames without a
  ``can.Message``, and another listener gets them as messages again.
"""

from __future__ import annotations

import random
import struct
import threading

import can
import pytest

from devices.bldc.drive import BldcDrive
from devices.joint_drive.drive import JointDrive
from devices.robot_axes.device import RobotAxes
from devices.safety_plc.plc import SafetyPlc
from devices.stepper.card import StepperCard
from drivers.canopen_master import CyclicPdos
from drivers.cia402 import field_setter
from hil.bus import open_bus, open_network
from hil.clock import SteppedClock
from hil.device_side import DeviceSide
from hil.dispatch import Dispatcher
from hil.protocols import cia301 as c
from hil.protocols.cia301 import NmtCommand, NmtState, SdoAbortError
from tests.helpers import fresh_channel

KINDS = [
    (StepperCard, 4),
    (BldcDrive, 2),
    (JointDrive, 8),
    (RobotAxes, 7),
    (SafetyPlc, 1),
]  # the PD3 DAQ has no RPDO


class RecordingPort:
    """A BusPort that keeps what the device sends."""

    def __init__(self):
        self.sent: list[tuple[int, bytes]] = []

    def send(self, can_id: int, data: bytes) -> None:
        self.sent.append((can_id, bytes(data)))

    def subscribe(self, can_id, handler) -> None:
        pass

    def unsubscribe(self, can_id, handler) -> None:
        pass


def reference_apply(channel, data: bytes) -> None:
    """RPDO data taking effect as the plain per-object form: range, then write."""
    store = channel.store
    for key, value in zip(channel.keys, channel.codec.unpack_from(data)):
        try:
            store.check_range(key[0], key[1], value)
            store.write_value(key[0], key[1], value)
        except SdoAbortError:
            pass


def _map_writable_objects(device) -> None:
    """Remap the device's last RPDO (CiA 301 procedure, through the validators) to its
    PDO-mappable writable objects, those with EDS limits first, as many as fit 64 bits."""
    store = device.store
    channel = device.pdo.rpdos[-1]
    candidates = sorted(
        (
            key
            for key, entry in store.entries.items()
            if entry.pdo_mappable
            and entry.access_type in ("rw", "wo", "rww")
            and store.size_bits(*key)
        ),
        key=lambda key: (store.entries[key].min is None and store.entries[key].max is None, key),
    )
    words, bits = [], 0
    for index, sub in candidates:
        size = store.size_bits(index, sub)
        if bits + size <= 64 and len(words) < 8:
            words.append(index << 16 | sub << 8 | size)
            bits += size
    cob = store.get(channel.comm_index, 1)
    store.write_value(channel.comm_index, 1, cob | c.COB_ID_INVALID)
    store.write_value(channel.map_index, 0, 0)
    for sub, word in enumerate(words, start=1):
        store.write_value(channel.map_index, sub, word)
    store.write_value(channel.map_index, 0, len(words))
    store.write_value(channel.comm_index, 1, cob & ~c.COB_ID_INVALID)


def _operational(kind, node_id):
    clock = SteppedClock(1000)
    device = kind(node_id, clock)
    port = RecordingPort()
    device.attach(port)
    device.start()
    _map_writable_objects(device)
    device._on_nmt(c.NMT_ID, bytes((NmtCommand.START, node_id)))
    return device, port


def _at_the_limits(channel, rng) -> bytes:
    """RPDO data whose objects sit on their EDS limits, one past them, or at 0 (values the
    wire format cannot carry are left out)."""
    values = []
    for (_key, low, high), code in zip(channel._targets, channel.codec.format[1:]):
        codec = struct.Struct("<" + code)
        choices = [0]
        if low is not None:
            choices += [low, low - 1]
        if high is not None:
            choices += [high, high + 1]
        packable = []
        for value in choices:
            try:
                codec.pack(value)
            except struct.error:
                continue
            packable.append(value)
        values.append(rng.choice(packable))
    return channel.codec.pack(*values)


def _snapshot(device) -> dict:
    return {key: repr(value) for key, value in device.store.values.items()}


@pytest.mark.parametrize("kind, node_id", KINDS, ids=lambda k: getattr(k, "__name__", str(k)))
def test_rpdo_apply_is_check_range_and_write_value_per_object(kind, node_id):
    fast, fast_port = _operational(kind, node_id)
    slow, slow_port = _operational(kind, node_id)
    channels = [(a, b) for a, b in zip(fast.pdo.rpdos, slow.pdo.rpdos) if a.keys]
    rng = random.Random(1)
    limited = 0
    for _ in range(300):
        a, b = rng.choice(channels)
        data = bytes(rng.getrandbits(8) for _ in range(a.codec.size))
        if rng.random() < 0.5:  # each object at or just beyond one of its limits, or 0
            data = _at_the_limits(a, rng)
        fast_error = slow_error = None
        try:
            a.apply(data)
        except Exception as err:  # noqa: BLE001 - a hook's own error must be the same
            fast_error = repr(err)
        try:
            reference_apply(b, data)
        except Exception as err:  # noqa: BLE001
            slow_error = repr(err)
        assert fast_error == slow_error
        assert _snapshot(fast) == _snapshot(slow)
        assert fast_port.sent == slow_port.sent
        limited += any(lo is not None or hi is not None for _k, lo, hi in a._targets)
    assert limited or kind is JointDrive  # its EDS sets no limits


def test_field_setter_sets_the_fields_in_order_as_setattr_does():
    class Axis:
        pass

    fast, slow = [Axis(), Axis()], [Axis(), Axis()]
    names = [(0, "statusword"), (1, "statusword"), (0, "position"), (0, "statusword")]
    setter = field_setter([(fast[i], name) for i, name in names])
    values = (0x0237, 0x0640, -12345, 0x0627)  # the last one wins, as with setattr
    setter(*values)
    for (i, name), value in zip(names, values):
        setattr(slow[i], name, value)
    assert [vars(a) for a in fast] == [vars(a) for a in slow]
    with pytest.raises(ValueError, match="not an attribute name"):
        field_setter([(fast[0], "no such")])


def test_pdo_flags_follow_the_nmt_state_and_discard_unlatched_data():
    card, port = _operational(StepperCard, 4)
    pdo = card.pdo
    assert card.nmt_state == NmtState.OPERATIONAL and pdo.operational
    sync_rpdo = next(ch for ch in pdo.rpdos if ch.active and ch.transmission_type <= 240)
    pdo.on_rpdo(sync_rpdo, bytes(sync_rpdo.codec.size))
    assert pdo.latched and sync_rpdo.pending is not None
    for command, state in (
        (NmtCommand.ENTER_PRE_OPERATIONAL, NmtState.PRE_OPERATIONAL),
        (NmtCommand.START, NmtState.OPERATIONAL),
        (NmtCommand.STOP, NmtState.STOPPED),
        (NmtCommand.START, NmtState.OPERATIONAL),
        (NmtCommand.RESET_COMMUNICATION, NmtState.PRE_OPERATIONAL),
        (NmtCommand.START, NmtState.OPERATIONAL),
        (NmtCommand.RESET_NODE, NmtState.PRE_OPERATIONAL),
    ):
        card._on_nmt(c.NMT_ID, bytes((command, 4)))
        assert card.nmt_state == state
        assert pdo.operational == (state == NmtState.OPERATIONAL)
        if state != NmtState.OPERATIONAL:
            assert not pdo.latched and all(ch.pending is None for ch in pdo.rpdos)


def test_a_frame_sent_from_a_thread_outside_the_cascade_waits_for_it():
    clock = SteppedClock(1000)
    dispatcher = Dispatcher(open_bus(f"inproc:{fresh_channel()}"), clock)
    handled: list[str] = []
    dispatcher.subscribe(0x201, lambda can_id, data: handled.append(data.decode()))
    inside, release, sent = threading.Event(), threading.Event(), threading.Event()

    def cascade() -> None:  # holds the dispatcher, as a tick or a SYNC does
        dispatcher.send(0x201, b"a")  # inside the cascade: queued, delivered after it
        inside.set()
        release.wait(10)

    def other_thread() -> None:
        inside.wait(10)
        dispatcher.send(0x201, b"b")  # not this thread's cascade: must wait for the lock
        sent.set()

    worker = threading.Thread(target=other_thread)
    worker.start()
    holder = threading.Thread(target=lambda: dispatcher.run_locked(cascade))
    holder.start()
    assert inside.wait(10)
    assert not sent.wait(0.2), "a send from another thread ran inside someone else's cascade"
    release.set()
    holder.join(10)
    worker.join(10)
    assert sent.is_set() and handled == ["a", "b"]
    dispatcher.bus.shutdown()


def test_the_barrier_wakes_a_waiter_however_frames_and_wait_interleave():
    cyclic = CyclicPdos()
    cyclic.expect([0x181, 0x182])
    timeouts = 0
    for k in range(300):
        cyclic.arm()
        start = threading.Event()

        def frames() -> None:
            start.wait(10)
            if k % 3 == 0:  # some frames before the waiter looks, some after it waits
                cyclic.take(0x181, b"")
            cyclic.take(0x182, b"")
            cyclic.take(0x181, b"")

        feeder = threading.Thread(target=frames)
        feeder.start()
        with cyclic.arrived:
            start.set()
            while cyclic.waiting:
                if not cyclic.arrived.wait(5):
                    timeouts += 1
                    break
        feeder.join(10)
    assert timeouts == 0 and cyclic.arrived.inside == 0


def test_in_process_host_frames_reach_canopen_subscribers_without_a_message():
    channel = fresh_channel()
    clock = SteppedClock(1000)
    side = DeviceSide(open_bus(f"inproc:{channel}"), clock, [])
    side.start()
    network = open_network(f"inproc:{channel}")
    got: list[tuple[int, object, float]] = []
    network.subscribe(0x1A5, lambda can_id, data, ts: got.append((can_id, data, ts)))
    try:
        side.dispatcher.run_locked(lambda: side.dispatcher.send(0x1A5, b"\x01\x02"))
        assert len(got) == 1
        can_id, data, ts = got[0]
        assert can_id == 0x1A5 and data == bytearray(b"\x01\x02") and type(data) is bytearray
        assert isinstance(ts, float) and ts > 0

        class Keep(can.Listener):
            def __init__(self):
                self.messages: list[can.Message] = []

            def on_message_received(self, msg: can.Message) -> None:
                self.messages.append(msg)

        keep = Keep()
        network.listeners.append(keep)  # a tool on the network: messages again
        side.dispatcher.run_locked(lambda: side.dispatcher.send(0x1A5, b"\x03"))
        assert [m.data for m in keep.messages] == [bytearray(b"\x03")]
        assert keep.messages[0].arbitration_id == 0x1A5
        assert [bytes(d) for _i, d, _t in got] == [b"\x01\x02", b"\x03"]
    finally:
        side.stop()
        network.disconnect()
