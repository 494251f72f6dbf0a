"""Synchronised start and stop across the three stepper cards (manufacturer object 0x2100).

Cards 4, 5 and 6 share one bus and one SYNC. With axis 0 armed in 0x2100 sub 1
(start-on-SYNC mask) a profile position set-point is acknowledged at once,
shows statusword bit 14 while it waits, and is released by the next SYNC after
it, so set-points sent to all three cards between two SYNCs leave standstill
in the same cycle. 0x2100 sub 2 (stop-on-SYNC mask) halts the axes it names at
the next SYNC. Each behaviour is paired with a case that must come out one
cycle apart (a SYNC between the cards' commands), which shows the observation
can tell the difference.

Observations are what a host sees: the cards' default TPDOs (TPDO1 0x180+ID:
statuswords, TPDO2 0x280+ID: positions of axes 0 and 1) stamped with the device
time of the SYNC that produced them, and SDO reads between SYNCs. The last
tests run the same through ``drivers.stepper_card.StepperCardDriver`` and
``hil.host.loop.HostLoop`` (the tentacle program's path).
"""

from __future__ import annotations

import struct

import pytest

from devices.stepper.card import StepperCard
from drivers.stepper_card import StepperCardDriver
from hil.bus import open_bus, open_network
from hil.clock import SteppedClock
from hil.device_side import DeviceSide
from hil.host.loop import HostLoop
from hil.protocols.cia402 import Mode
from tests.helpers import CARD_IDS, Cell, fresh_channel, make_cell

SYNC_MOTION = 0x2100
CONTROLWORD, STATUSWORD, MODES = 0x6040, 0x6041, 0x6060
POSITION_ACTUAL, VELOCITY_ACTUAL, TARGET_POSITION = 0x6064, 0x606C, 0x607A
PROFILE_VELOCITY, PROFILE_ACCELERATION, PROFILE_DECELERATION = 0x6081, 0x6083, 0x6084
ENABLE_OPERATION, NEW_SET_POINT, CHANGE_SET_IMMEDIATELY = 0x0F, 0x10, 0x20
TARGET_REACHED, SET_POINT_ACK = 1 << 10, 1 << 12
WAITING_FOR_SYNC = 1 << 14
AXIS1 = 0x800  # object offset of axis 1

# 2000 step/s cruise reached in 0.5 ms at 4e6 step/s²: an axis released by a SYNC has
# issued its first pulses (position actual > 0) in the TPDOs of that very SYNC
VELOCITY = 20_000  # 0.1 step/s
ACCELERATION = 4_000_000
DECELERATION = 200_000  # 2000 step/s -> 0 in 10 ms


@pytest.fixture
def cards():
    cell = make_cell(CARD_IDS)
    cell.nmt(0x01)  # NMT start, all nodes
    for node in cell.nodes.values():
        for axis in (0, AXIS1):
            node.sdo[PROFILE_VELOCITY + axis].raw = VELOCITY
            node.sdo[PROFILE_ACCELERATION + axis].raw = ACCELERATION
            node.sdo[PROFILE_DECELERATION + axis].raw = DECELERATION
            node.sdo[MODES + axis].raw = 1
            for command in (0x06, 0x07, 0x0F):
                node.sdo[CONTROLWORD + axis].raw = command
    cell.sync()
    yield cell
    cell.close()


def arm(cell: Cell, mask: int = 0x1) -> None:
    for node in cell.nodes.values():
        node.sdo[SYNC_MOTION][1].raw = mask


def set_point(cell: Cell, node_id: int, target: int, axis: int = 0, immediate: bool = False) -> int:
    """Target, bit 4 rising, bit 4 falling (three SDO transfers); the statusword after it."""
    node = cell.nodes[node_id]
    node.sdo[TARGET_POSITION + axis].raw = target
    flags = ENABLE_OPERATION | (CHANGE_SET_IMMEDIATELY if immediate else 0)
    node.sdo[CONTROLWORD + axis].raw = flags | NEW_SET_POINT
    acknowledged = node.sdo[STATUSWORD + axis].raw
    node.sdo[CONTROLWORD + axis].raw = flags
    assert acknowledged & SET_POINT_ACK, f"node {node_id}: set-point not acknowledged"
    return node.sdo[STATUSWORD + axis].raw


def tpdo_trace(cell: Cell, base: int, since: int, axis: int = 0) -> dict[int, list]:
    """Per node: [(cycle, value)] of one axis's field in TPDO ``base`` + ID."""
    fmt, size = ("<H", 2) if base == 0x180 else ("<i", 4)
    trace = {node_id: [] for node_id in cell.cards}
    for frame in cell.sent(since=since):
        node_id = frame.can_id - base
        if node_id in trace:
            value = struct.unpack_from(fmt, frame.data, size * axis)[0]
            trace[node_id].append((frame.t_us // cell.clock.period_us, value))
    return trace


def first_cycle(trace: dict[int, list], condition) -> dict[int, int]:
    return {
        node_id: next(cycle for cycle, value in samples if condition(value))
        for node_id, samples in trace.items()
    }


def current_cycle(cell: Cell) -> int:
    return cell.clock.cycle


# =========================================================================================
# Synchronised start
# =========================================================================================
def test_armed_set_points_sent_between_two_syncs_leave_standstill_in_the_same_cycle(cards):
    arm(cards)
    mark = cards.mark()
    for node_id in CARD_IDS:
        statusword = set_point(cards, node_id, 60)
        assert statusword & WAITING_FOR_SYNC, f"node {node_id}: bit 14 while waiting"
    for node_id in CARD_IDS:  # still waiting after the other cards' transfers
        assert cards.nodes[node_id].sdo[STATUSWORD].raw & WAITING_FOR_SYNC
        assert cards.cards[node_id].axes[0].profile.at_rest
    release = current_cycle(cards) + 1
    cards.sync(50)  # 60 steps: 25 ms at 2000 step/s + 10 ms braking
    positions = tpdo_trace(cards, 0x280, mark)
    assert first_cycle(positions, lambda p: p > 0) == dict.fromkeys(CARD_IDS, release)
    statuswords = tpdo_trace(cards, 0x180, mark)
    assert first_cycle(statuswords, lambda s: not s & WAITING_FOR_SYNC) == dict.fromkeys(
        CARD_IDS, release
    )
    arrived = first_cycle(statuswords, lambda s: s & TARGET_REACHED)
    assert len(set(arrived.values())) == 1 and min(arrived.values()) > release
    assert {samples[-1][1] for samples in positions.values()} == {60}


def test_each_armed_set_point_is_released_by_the_next_sync_after_it(cards):
    arm(cards)
    mark = cards.mark()
    assert set_point(cards, 4, 1000) & WAITING_FOR_SYNC
    cards.sync()  # releases card 4 only
    assert not cards.nodes[4].sdo[STATUSWORD].raw & WAITING_FOR_SYNC
    for node_id in (5, 6):
        assert set_point(cards, node_id, 1000) & WAITING_FOR_SYNC
    release = current_cycle(cards) + 1
    cards.sync(10)
    started = first_cycle(tpdo_trace(cards, 0x280, mark), lambda p: p > 0)
    assert started == {4: release - 1, 5: release, 6: release}


def test_unarmed_set_points_with_a_sync_between_start_one_cycle_apart(cards):
    mark = cards.mark()
    assert not set_point(cards, 4, 1000) & WAITING_FOR_SYNC
    cards.sync()
    for node_id in (5, 6):
        assert not set_point(cards, node_id, 1000) & WAITING_FOR_SYNC
    second = current_cycle(cards) + 1
    cards.sync(10)
    started = first_cycle(tpdo_trace(cards, 0x280, mark), lambda p: p > 0)
    assert started == {4: second - 1, 5: second, 6: second}
    statuswords = tpdo_trace(cards, 0x180, mark)
    assert not any(s & WAITING_FOR_SYNC for samples in statuswords.values() for _, s in samples)


def test_only_armed_axes_wait_for_sync(cards):
    arm(cards, 0x1)
    assert not set_point(cards, 4, 500, axis=AXIS1) & WAITING_FOR_SYNC
    assert set_point(cards, 4, 500, axis=0) & WAITING_FOR_SYNC
    assert not cards.cards[4].axes[1].profile.at_rest  # axis 1 started at once


def test_armed_on_the_fly_speed_change_is_released_on_the_same_sync(cards):
    arm(cards)
    for node_id in CARD_IDS:
        set_point(cards, node_id, 100_000)
    cards.sync(20)
    for node_id in CARD_IDS:
        assert cards.nodes[node_id].sdo[VELOCITY_ACTUAL].raw == VELOCITY
        cards.nodes[node_id].sdo[PROFILE_VELOCITY].raw = 2 * VELOCITY
        assert set_point(cards, node_id, 100_000, immediate=True) & WAITING_FOR_SYNC
    for node_id in CARD_IDS:  # nothing changes before the SYNC
        assert cards.nodes[node_id].sdo[VELOCITY_ACTUAL].raw == VELOCITY
    release = current_cycle(cards) + 1
    changed = {}
    for _ in range(5):
        cards.sync()
        for node_id in CARD_IDS:
            if cards.nodes[node_id].sdo[VELOCITY_ACTUAL].raw > VELOCITY:
                changed.setdefault(node_id, current_cycle(cards))
    assert changed == dict.fromkeys(CARD_IDS, release)


def test_armed_buffered_set_point_still_completes_the_running_move_first(cards):
    """Bit 5 clear: the set-point the SYNC releases queues behind the running one
    (CiA 402 buffered set-point), it does not replace it."""
    arm(cards)
    node = cards.nodes[4]
    set_point(cards, 4, 40)
    cards.sync(5)
    assert set_point(cards, 4, 80) & WAITING_FOR_SYNC  # bit 5 clear
    samples = []
    for _ in range(60):
        cards.sync()
        samples.append((node.sdo[POSITION_ACTUAL].raw, node.sdo[VELOCITY_ACTUAL].raw))
    assert samples[-1] == (80, 0)
    assert (40, 0) in samples, "standstill at the first target before the buffered one starts"


# =========================================================================================
# Synchronised stop
# =========================================================================================
def velocities_after(cell: Cell, cycles: int) -> dict[int, list[tuple[int, int, int]]]:
    """Per node: [(cycle, velocity axis 0, velocity axis 1)] read by SDO after each SYNC."""
    trace = {node_id: [] for node_id in cell.nodes}
    for _ in range(cycles):
        cell.sync()
        for node_id, node in cell.nodes.items():
            trace[node_id].append(
                (
                    current_cycle(cell),
                    node.sdo[VELOCITY_ACTUAL].raw,
                    node.sdo[VELOCITY_ACTUAL + AXIS1].raw,
                )
            )
    return trace


def moving_together(cell: Cell) -> None:
    arm(cell)
    for node_id in CARD_IDS:
        set_point(cell, node_id, 100_000)
        set_point(cell, node_id, 100_000, axis=AXIS1)  # not armed: starts at once
    cell.sync(20)
    for node in cell.nodes.values():
        assert node.sdo[VELOCITY_ACTUAL].raw == VELOCITY


def test_synchronised_stop_halts_all_armed_axes_on_the_same_sync(cards):
    moving_together(cards)
    for node in cards.nodes.values():
        node.sdo[SYNC_MOTION][2].raw = 0x1
        assert node.sdo[SYNC_MOTION][2].raw == 0x1  # pending until the SYNC
        assert node.sdo[VELOCITY_ACTUAL].raw == VELOCITY
    stop = current_cycle(cards) + 1
    mark = cards.mark()
    trace = velocities_after(cards, 30)
    slowing = {n: next(c for c, v, _ in t if v < VELOCITY) for n, t in trace.items()}
    standstill = {n: next(c for c, v, _ in t if v == 0) for n, t in trace.items()}
    assert slowing == dict.fromkeys(CARD_IDS, stop)
    assert standstill == dict.fromkeys(CARD_IDS, stop + 9)  # 2000 step/s at 200000 step/s²
    assert all(v1 == VELOCITY for t in trace.values() for _, _, v1 in t)  # axis 1 not named
    for node in cards.nodes.values():
        assert node.sdo[SYNC_MOTION][2].raw == 0  # self-clearing
        assert node.sdo[STATUSWORD].raw & 0x6F == 0x27  # still operation enabled
    positions = tpdo_trace(cards, 0x280, mark)
    assert len({samples[-1][1] for samples in positions.values()}) == 1


def test_stop_masks_written_with_a_sync_between_halt_one_cycle_apart(cards):
    moving_together(cards)
    cards.nodes[4].sdo[SYNC_MOTION][2].raw = 0x1
    cards.sync()
    first = current_cycle(cards)
    assert cards.nodes[4].sdo[VELOCITY_ACTUAL].raw < VELOCITY  # card 4 brakes in `first`
    for node_id in (5, 6):
        assert cards.nodes[node_id].sdo[VELOCITY_ACTUAL].raw == VELOCITY
        cards.nodes[node_id].sdo[SYNC_MOTION][2].raw = 0x1
    trace = velocities_after(cards, 15)
    slowing = {n: next(c for c, v, _ in t if v < VELOCITY) for n, t in trace.items()}
    standstill = {n: next(c for c, v, _ in t if v == 0) for n, t in trace.items()}
    assert slowing == {4: first + 1, 5: first + 1, 6: first + 1}  # card 4: already slower
    assert standstill == {4: first + 9, 5: first + 10, 6: first + 10}


# =========================================================================================
# The driver path: StepperCardDriver + HostLoop
# =========================================================================================
class Bench:
    """Three cards on a device side, a host network with drivers (no other host nodes)."""

    def __init__(self):
        channel = fresh_channel()
        self.clock = SteppedClock(1000)
        self.net = open_network(f"inproc:{channel}")
        self.cards = {n: StepperCard(n, self.clock) for n in CARD_IDS}
        self.side = DeviceSide(open_bus(f"inproc:{channel}"), self.clock, list(self.cards.values()))
        self.side.start()
        self.loop = HostLoop(self.net, 1000, stepped=True)
        self.drivers = {n: StepperCardDriver(self.net, n, n_axes=1) for n in CARD_IDS}
        for driver in self.drivers.values():
            tpdo_ids = driver.configure_cyclic_state(cycle_us=1000)
            axis = driver.axes[0]
            axis.set_mode(Mode.PROFILE_POSITION)
            driver.start()
            axis.enable()
            axis.configure_profile(
                velocity=VELOCITY, acceleration=ACCELERATION, deceleration=DECELERATION
            )
            self.loop.add_driver(driver, tpdo_ids)
        self.history: list[tuple[int, dict[int, tuple[int, int]]]] = []

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.loop.step(self._record)

    def _record(self, t_s: float) -> None:
        self.history.append(
            (
                self.loop.cycle,
                {n: (d.axes[0].position, d.axes[0].statusword) for n, d in self.drivers.items()},
            )
        )

    def first(self, condition, since: int = 0) -> dict[int, int]:
        return {
            n: next(c for c, values in self.history if c > since and condition(*values[n]))
            for n in self.drivers
        }

    def close(self) -> None:
        self.side.stop()
        self.net.disconnect()


@pytest.fixture
def bench():
    made = Bench()
    yield made
    made.close()


def test_driver_synchronised_start_across_three_cards(bench):
    bench.step(3)
    for driver in bench.drivers.values():
        driver.arm_start_on_sync(0x1)
    for driver in bench.drivers.values():
        driver.axes[0].move_to(60)
        assert driver.axes[0].read_statusword() & WAITING_FOR_SYNC
    release = bench.loop.cycle + 1
    bench.step(50)
    assert bench.first(lambda p, s: p > 0) == dict.fromkeys(CARD_IDS, release)
    arrived = bench.first(lambda p, s: s & TARGET_REACHED and p == 60, since=release)
    assert len(set(arrived.values())) == 1


def test_driver_set_points_with_a_loop_cycle_between_start_one_cycle_apart(bench):
    bench.step(3)
    for driver in bench.drivers.values():
        driver.arm_start_on_sync(0x1)
    bench.drivers[4].axes[0].move_to(1000)
    bench.step()
    for node_id in (5, 6):
        bench.drivers[node_id].axes[0].move_to(1000)
    second = bench.loop.cycle + 1
    bench.step(10)
    assert bench.first(lambda p, s: p > 0) == {4: second - 1, 5: second, 6: second}


def test_driver_synchronised_stop_across_three_cards(bench):
    for driver in bench.drivers.values():
        driver.arm_start_on_sync(0x1)
        driver.axes[0].move_to(100_000)
    bench.step(20)
    cruise_step = VELOCITY // 10 // 1000  # steps per 1 ms cycle
    for driver in bench.drivers.values():
        driver.stop_on_sync(0x1)
    stop = bench.loop.cycle + 1
    bench.step(20)
    positions = {cycle: {n: p for n, (p, _) in values.items()} for cycle, values in bench.history}
    window = range(stop - 3, stop + 20)
    increments = {n: [(c, positions[c][n] - positions[c - 1][n]) for c in window] for n in CARD_IDS}
    assert all(d == cruise_step for inc in increments.values() for c, d in inc if c < stop)
    slowing = {n: next(c for c, d in inc if d < cruise_step) for n, inc in increments.items()}
    halted = {n: next(c for c, d in inc if d == 0) for n, inc in increments.items()}
    assert slowing == dict.fromkeys(CARD_IDS, stop)
    assert len(set(halted.values())) == 1
    arrived = bench.first(lambda p, s: s & TARGET_REACHED, since=stop - 1)
    assert len(set(arrived.values())) == 1 and stop < min(arrived.values()) <= stop + 10
    assert len(set(positions[bench.loop.cycle].values())) == 1
