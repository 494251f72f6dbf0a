"""Idle devices in real time: due times, the ticker's idle slots, and exactness of skipped ticks."""

from __future__ import annotations

import threading

from devices.bldc.drive import BldcDrive
from devices.stepper.card import StepperCard
from hil.bus import BusSpec
from hil.cell import default_cell
from hil.clock import ReplayClock, SteppedClock, Ticker
from hil.daemon import Daemon


def _idle_side():
    """A powered-on default cell whose ticks the test makes itself (``side._advance``).

    It starts stepped, so no ticker thread runs (a real ticker would advance the devices
    behind the test's back: under load it ran first and the test saw no calls), then
    takes a held clock that is not stepped, so ``_advance`` takes the real-time paths."""
    daemon = Daemon(BusSpec("inproc", "idle-test"), default_cell(), stepped=True)
    side = daemon.side
    side.start()
    assert side.ticker is None
    clock = ReplayClock(1000)
    side.clock = clock
    for device in side.devices:
        device.clock = clock
    return daemon, side, clock


def test_idle_default_cell_advances_only_due_devices_and_poked_ones():
    daemon, side, clock = _idle_side()
    try:
        calls = []
        for device in side.devices:
            original = device.advance_to
            device.advance_to = (lambda orig, n: lambda t: (calls.append(n), orig(t)))(
                original, device.node_id
            )
        clock.set(1000)
        side._advance()  # the first tick advances everyone and learns their due times
        assert set(calls) == {d.node_id for d in side.devices}
        dues = dict(zip((d.node_id for d in side.devices), side._due))
        # at rest, no world: nothing before the heartbeat (or, JR3, its next idle block)
        assert all(due is None or due >= 8000 for due in dues.values())
        calls.clear()
        clock.set(2000)
        side._advance()
        assert calls == []
        side._poke(side.devices[1])  # node 2 handled a frame: ticked at the next slot
        calls.clear()
        clock.set(3000)
        side._advance()
        assert 2 in calls and 3 not in calls
    finally:
        daemon.side.bus.shutdown()


def test_bldc_at_rest_gap_is_exactly_the_ticked_result():
    a, b = BldcDrive(2, SteppedClock(1000)), BldcDrive(2, SteppedClock(1000))
    for t in range(1000, 20_001, 1000):
        a.step(t)  # ticked every ms
    b.step(3_333)
    assert b.firmware_due_us(3_333) is None
    b.step(20_000)  # one jump over the idle gap
    for name in ("current_a", "position_m", "velocity_m_s", "force_n", "applied_voltage_v"):
        assert getattr(a.motor, name) == getattr(b.motor, name)
    assert a.store.values == b.store.values


def test_stepper_card_at_standstill_is_idle_and_one_step_over_a_gap_changes_nothing():
    card = StepperCard(4, SteppedClock(1000))
    card.step(1000)
    assert card.firmware_due_us(1000) is None
    before = dict(card.store.values)
    card.step(5_000_000)
    assert card.store.values == before


def test_ticker_counts_idle_slots_apart_from_skipped_and_overruns():
    clock = ReplayClock(1000)
    ticker = Ticker(clock, 1000)
    stop, wake = threading.Event(), threading.Event()
    wake.set()  # a frame already arrived: no sleep beyond the next slot
    clock.set(500)
    assert ticker.wait(stop, until_us=50_000, wake=wake)
    assert ticker.idle == 0 and ticker._due_us == 1000
    wake.clear()
    clock.set(1000)
    ticker.begin()
    ticker.end()
    ticker.MAX_IDLE_US = 0  # the longest sleep: none, so the wait returns at once
    clock.set(1200)
    assert ticker.wait(stop, until_us=5000, wake=wake)
    assert (ticker.skipped, ticker.overruns) == (0, 0)


def test_wake_behaves_as_an_event_for_the_ticker():
    """hil.clock.Wake, the ticker's idle sleep (one timed lock acquire instead of an Event's
    Condition): set before or during a wait ends it, the flag stays set until cleared,
    and a cleared wake times out."""
    from hil.clock import Wake

    wake = Wake()
    assert not wake.is_set() and wake.wait(0.001) is False
    wake.set()
    wake.set()  # twice: still one flag
    assert wake.is_set() and wake.wait(5.0) is True and wake.wait(5.0) is True
    wake.clear()
    wake.clear()
    assert not wake.is_set() and wake.wait(0.001) is False
    setter = threading.Timer(0.02, wake.set)
    setter.start()
    assert wake.wait(5.0) is True and wake.is_set()  # woken by another thread
    setter.join()
    wake.clear()
    assert wake.wait(0.0) is False


def test_an_operational_card_not_commissioned_into_safety_is_not_due_every_tick():
    """Its SRDO engine has no channel (no PLC), so operational adds no per-tick work: the
    next due time is its heartbeat, as pre-operational. With a producer guard to ask it is
    due every tick (the device step polls the engine then)."""

    class Port:
        def send(self, can_id, data):
            pass

        def subscribe(self, can_id, handler):
            pass

    clock = ReplayClock(1000)
    card = StepperCard(4, clock)
    card.attach(Port())
    card.start()
    card._on_nmt(0x000, bytes((0x01, 4)))  # NMT start node 4
    card.step(1000)
    assert card.nmt_state.name == "OPERATIONAL"
    assert card.srdo is not None and not card.srdo.channels
    due = card.next_due_us(2000)
    assert due is not None and due > 2000
    card.srdo.producer_guard = lambda now_us: True
    assert card.next_due_us(2000) == 2000
