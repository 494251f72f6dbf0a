"""The host's cyclic TPDO receiver (drivers.canopen_master.CyclicPdos) and the SYNC barrier.

The drivers decode their TPDOs from it on any python-can bus: on python-can's
``virtual`` interface (canopen's Notifier thread feeds it as a listener, as on
real hardware) as on the in-process bus (fed synchronously, canopen's notify
chain skipped for the claimed COB-IDs).
"""

from __future__ import annotations

import pytest

from devices.stepper.card import StepperCard
from drivers.canopen_master import start_all_nodes
from drivers.stepper_card import StepperCardDriver
from hil.bus import open_bus, open_network
from hil.clock import SteppedClock
from hil.device_side import DeviceSide
from hil.host.loop import BarrierTimeout, HostLoop

STATUSWORD = 0x6041


def _cell(bus: str):
    clock = SteppedClock(1000)
    card = StepperCard(4, clock)
    side = DeviceSide(open_bus(bus), clock, [card])
    side.start()
    network = open_network(bus)
    loop = HostLoop(network, 1000, stepped=True, barrier_timeout_s=1.0)
    driver = StepperCardDriver(network, 4)
    ids = driver.configure_cyclic_state(cycle_us=1000)
    start_all_nodes(network)
    loop.add_driver(driver, ids)
    return side, card, network, loop, driver, ids


@pytest.mark.parametrize("bus", ["virtual:cyclic-v", "inproc:cyclic-i"])
def test_the_driver_decodes_each_cycles_tpdos_from_the_receiver(bus):
    side, card, network, loop, driver, ids = _cell(bus)
    try:
        for axis in driver.axes:
            axis.enable()
        loop.run_cycles(3)
        for n, axis in enumerate(driver.axes):
            assert axis.statusword == card.store.get(STATUSWORD + 0x800 * n, 0)
            assert axis.statusword & 0x6F == 0x27  # operation enabled, as the device says
        assert set(ids) <= set(network.cyclic_pdos.latest)
        # canopen's PdoMap no longer decodes them
        assert not set(ids) & set(network.subscribers)
        if network.notifier is not None:  # python-can virtual: a listener of the Notifier
            assert network.cyclic_pdos in network.notifier.listeners
    finally:
        side.stop()
        network.disconnect()


def test_in_process_claimed_tpdos_skip_canopens_notify_but_others_reach_it():
    side, card, network, loop, driver, ids = _cell("inproc:cyclic-n")
    notified, heard = [], []
    real_notify = network.notify
    network.notify = lambda can_id, data, ts: (
        notified.append(can_id),
        real_notify(can_id, data, ts),
    )
    unclaimed = 0x1FF
    network.subscribe(unclaimed, lambda can_id, data, ts: heard.append(bytes(data)))
    loop.expect([unclaimed])
    try:
        side.dispatcher.run_locked(lambda: side.dispatcher.send(unclaimed, b"\x01\x02"))
        loop.step()  # SYNC: the card's TPDOs arrive; 0x1FF does not (barrier times out)
    except BarrierTimeout as err:
        assert "0x1FF" in str(err) and all(f"0x{i:03X}" not in str(err) for i in ids)
    else:
        raise AssertionError("the barrier must wait for 0x1FF")
    finally:
        side.stop()
        network.disconnect()
    assert heard == [b"\x01\x02"]  # an expected COB-ID canopen subscribes to still reaches it
    assert unclaimed in notified and not set(ids) & set(notified)


class _WatchedWaiting(set):
    """The barrier's ``waiting`` set, noting what ``latest`` holds when it empties (the
    moment a host loop in another thread may go on and read it)."""

    def __init__(self, ids, cyclic, seen):
        super().__init__(ids)
        self.cyclic, self.seen = cyclic, seen

    def discard(self, can_id):
        super().discard(can_id)
        if not self:
            self.seen.append(self.cyclic.latest[can_id])


def test_a_frame_is_stored_before_the_barrier_lets_the_host_loop_read_it():
    """On a bus read in another thread the loop runs as soon as ``waiting`` is empty, so
    the last expected TPDO's data must be in ``latest`` by then (it was stored after the
    count-down: under load the host read a cycle-old value and its RPDO differed)."""
    from drivers.canopen_master import CyclicPdos

    cyclic = CyclicPdos()
    cyclic.latest.update({0x181: None, 0x182: None})
    cyclic.expect([0x181, 0x182])
    seen: list = []
    for data in (b"\x01", b"\x02"):
        cyclic.arm()
        cyclic.waiting = _WatchedWaiting(cyclic.waiting, cyclic, seen)
        cyclic.take(0x181, b"old")
        cyclic.take(0x182, data)
    assert seen == [b"\x01", b"\x02"]
