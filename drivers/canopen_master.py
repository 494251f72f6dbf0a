"""What the host does as the CANopen NMT master (CiA 301), for every CANopen driver.

A master tells each slave the communication cycle period (0x1006, µs) while
configuring it, so the devices and the host loop agree on the cycle (a device derives
its feed-forward, scan and timer periods from it), and starts the network with one
broadcast NMT command. The JR3-to-CAN bridge speaks its own dialect and has no 0x1006.

Cyclic TPDOs are received by :class:`CyclicPdos`, a python-can listener with a flat
table by COB-ID, not by canopen's per-frame notify chain (see its docstring).
"""

from __future__ import annotations

import logging
import threading
import time

import can
import canopen
from canopen.network import MessageListener

from hil.protocols import cia301 as c

COMMUNICATION_CYCLE_PERIOD = 0x1006

log = logging.getLogger(__name__)


def set_cycle_period(node: canopen.RemoteNode, cycle_us: int) -> None:
    """Write the host loop's SYNC period to the slave's 0x1006 (pre-operational)."""
    node.sdo[COMMUNICATION_CYCLE_PERIOD].raw = int(cycle_us)


def start_all_nodes(network: canopen.Network) -> None:
    """One broadcast NMT start: every node enters operational on the same frame."""
    network.nmt.send_command(int(c.NmtCommand.START))


def map_pdo(pdo, indices: list[int], transmission_type: int = 1) -> None:
    """Map ``indices`` (whole objects, in order) into one PDO of a remote node over SDO, with
    its transmission type (1: every SYNC); an empty list leaves the PDO disabled."""
    pdo.clear()
    for index in indices:
        pdo.add_variable(index)
    pdo.trans_type = transmission_type
    pdo.enabled = bool(indices)
    pdo.save()


class _Barrier(threading.Condition):
    """The barrier's condition, counting the threads inside ``with`` it (``inside``).

    A thread waiting for the barrier enters ``with`` before it looks at ``waiting``; the
    receiving side empties ``waiting`` before it looks at ``inside``. So when the receiver
    sees nobody inside, any waiter still to come sees ``waiting`` empty and does not wait,
    and the receiver may skip taking the lock to notify (a stepped in-process run receives
    each SYNC's TPDOs inside the SYNC's send, before the loop looks: no lock per cycle).
    """

    def __init__(self):
        super().__init__()
        self.inside = 0  # changed only under the lock

    def __enter__(self):
        entered = super().__enter__()
        self.inside += 1
        return entered

    def __exit__(self, *exc):
        self.inside -= 1
        return super().__exit__(*exc)

    def notify_waiters(self) -> None:
        """Wake every thread waiting for the barrier (a no-op if none is inside)."""
        if self.inside:
            with self:
                self.notify_all()


class CyclicPdos(can.Listener):
    """The cyclic TPDOs the drivers decode, and the host loop's SYNC barrier, off the bus.

    A python-can listener (on any bus: attached to the network's Notifier like canopen's
    own listener) that keeps the latest data of each claimed COB-ID in a flat dict,
    one lookup per frame, instead of canopen's per-frame chain (listener, ``notify``,
    ``PdoMap.on_message`` under a condition). canopen stays for SDO, EDS, NMT and the
    PDO configuration. It also counts down the COB-IDs the host loop expects after
    each SYNC (``arm``/``waiting``; ``arrived`` is notified when the last one came).
    """

    def __init__(self):
        #: claimed COB-ID -> the latest data frame (None until the first one)
        self.latest: dict[int, bytes | bytearray | None] = {}
        self.expected: set[int] = set()
        #: expected COB-IDs not yet received since the last ``arm`` (the barrier)
        self.waiting: set[int] = set()
        #: notified when ``waiting`` became empty (wait on it inside ``with``)
        self.arrived = _Barrier()
        #: COB-ID -> the callbacks ``callback(can_id, data)`` of a driver that decodes
        #: that COB-ID's frames itself (``subscribe``); changed in place, never replaced
        self.handlers: dict[int, tuple] = {}

    def claim(self, network: canopen.Network, pdo_map) -> int:
        """Take a configured TPDO's reception over from canopen; returns its COB-ID.
        The driver reads ``latest[cob_id]``; canopen's ``PdoMap`` no longer decodes it."""
        cob_id = pdo_map.cob_id
        self.latest.setdefault(cob_id, None)
        if pdo_map.on_message in network.subscribers.get(cob_id, ()):
            network.unsubscribe(cob_id, pdo_map.on_message)
        return cob_id

    def subscribe(self, can_id: int, callback) -> None:
        """Hand every data frame of ``can_id`` to ``callback(can_id, data)`` here, on the bus
        listener, not through canopen's notify chain (no timestamp, no node scanner): for
        a driver that only needs the raw frames of a dialect's cyclic data (the JR3
        bridge's force and moment frames). ``data`` is the frame's buffer (bytes or a
        python-can message's bytearray): read it during the call, copy it to keep it. A
        callback's exception is logged, as canopen's listener does."""
        self.handlers[can_id] = self.handlers.get(can_id, ()) + (callback,)

    def unsubscribe(self, can_id: int, callback) -> None:
        callbacks = tuple(c for c in self.handlers.get(can_id, ()) if c != callback)
        if callbacks:
            self.handlers[can_id] = callbacks
        else:
            self.handlers.pop(can_id, None)

    def expect(self, cob_ids) -> None:
        self.expected.update(cob_ids)

    def forget(self, cob_ids) -> None:
        self.expected.difference_update(cob_ids)
        self.waiting.difference_update(cob_ids)

    def arm(self) -> None:
        """A SYNC goes out: wait for every expected COB-ID again."""
        self.waiting = set(self.expected)

    def take(self, can_id: int, data) -> bool:
        """One data frame; True if a claimed or subscribed COB-ID took it (no other decoder
        needs it).

        The data is stored before the barrier counts the frame down: on a bus read in
        another thread (SocketCAN, the local bus) the host loop may run as soon as
        ``waiting`` is empty, and it must then find this cycle's data."""
        latest = self.latest
        if can_id in latest:
            latest[can_id] = data
            taken = True
        else:
            callbacks = self.handlers.get(can_id)
            taken = callbacks is not None
            if taken:
                _call_handlers(callbacks, can_id, data)
        waiting = self.waiting
        if can_id in waiting:
            waiting.discard(can_id)
            if not waiting:
                self.arrived.notify_waiters()
        return taken

    def on_message_received(self, msg: can.Message) -> None:
        if not (msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id):
            self.take(msg.arbitration_id, msg.data)


def _call_handlers(callbacks: tuple, can_id: int, data) -> None:
    for callback in callbacks:
        try:
            callback(can_id, data)
        except Exception as err:  # noqa: BLE001 - as canopen's MessageListener: logged
            log.error("%s", err)


def send_cyclic(network: canopen.Network, can_id: int, data: bytes) -> None:
    """Send one cyclic frame of the host (SYNC, a command RPDO): canopen's ``send_message``
    on any bus; on a bus with ``send_frame`` (hil.inproc) straight to it, no can.Message."""
    send_frame = getattr(network.bus, "send_frame", None)
    if send_frame is None:
        network.send_message(can_id, data)
    else:
        send_frame(can_id, bytes(data))


def feed_synchronously(network: canopen.Network, bus) -> CyclicPdos:
    """Feed ``network`` from an in-process bus that delivers frames in the sender's thread
    (``hil.inproc``: ``bus.on_frame`` takes a ``can.Message``, ``bus.on_data`` a classic
    data frame before any message is built), with no Notifier thread.

    Every frame reaches the network's :class:`CyclicPdos` first (the barrier, the latest
    data of the claimed TPDOs, the drivers' own decoders of ``CyclicPdos.subscribe``); a
    claimed or subscribed COB-ID that nothing in canopen subscribes to stops there. Any
    other data frame goes to canopen's subscribers (SDO, EMCY, heartbeats, the JR3
    dialect's acknowledges) through ``network.notify`` as canopen's own ``MessageListener``
    hands it over (a ``bytearray``, the receive time as the timestamp, a callback's
    exception logged), without a ``can.Message``, as long as that listener is the
    network's only one; once another listener is added (a logger, a tool), frames are
    delivered to the listeners as ``can.Message`` again.
    """
    listeners = network.listeners
    subscribers = network.subscribers
    canopen_listener = listeners[0] if listeners else None
    if type(canopen_listener) is not MessageListener:
        canopen_listener = None
    cyclic = network.cyclic_pdos = CyclicPdos()  # fed here, not as a listener
    latest = cyclic.latest
    handlers = cyclic.handlers
    take = cyclic.take

    def deliver(msg: can.Message) -> None:
        can_id = msg.arbitration_id
        if not (msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id):
            if take(can_id, msg.data) and can_id not in subscribers:
                return
        for listener in listeners:
            listener.on_message_received(msg)

    def only_canopen() -> bool:
        """canopen's own listener is the network's only one (notify without a message)."""
        return (
            canopen_listener is not None
            and len(listeners) == 1
            and (listeners[0] is canopen_listener)
        )

    def deliver_data(can_id: int, data: bytes) -> bool:
        # CyclicPdos.take, written out: the per-frame path (data first, then the count-down)
        if can_id in latest:
            latest[can_id] = data
            done = can_id not in subscribers
        else:
            done = False
            callbacks = handlers.get(can_id)
            if callbacks is not None:  # a driver's own decoder (CyclicPdos.subscribe)
                if can_id in subscribers and not only_canopen():
                    return False  # a can.Message: take runs the callbacks, once
                _call_handlers(callbacks, can_id, data)
                done = can_id not in subscribers
        waiting = cyclic.waiting
        if can_id in waiting:
            waiting.discard(can_id)
            if not waiting:
                cyclic.arrived.notify_waiters()
        if done:
            return True
        if not only_canopen():
            return False  # a can.Message for the listeners (take runs again: same result)
        try:
            network.notify(can_id, bytearray(data), time.time())
        except Exception as err:  # noqa: BLE001 - as canopen's MessageListener: logged
            log.error("%s", err)
        return True

    bus.on_frame = deliver
    bus.on_data = deliver_data
    return cyclic


def cyclic_pdos(network: canopen.Network) -> CyclicPdos:
    """The network's :class:`CyclicPdos` (made and attached to its bus on first use)."""
    receiver = getattr(network, "cyclic_pdos", None)
    if receiver is None:
        receiver = network.cyclic_pdos = CyclicPdos()
        if network.notifier is not None:
            network.notifier.add_listener(receiver)
        else:  # not connected yet: canopen's connect() hands its listeners to the Notifier
            network.listeners.append(receiver)
    return receiver
