"""A real-time tick that only has a heartbeat to send (``CanopenDevice.heartbeat_tick``):
the same frames at the same times, and the same due times, as the full advance.

Two default cells on held clocks, one with ``heartbeat_fast`` and one without, go through
the same ticks (each at its grid slot a little late, as the ticker runs them) and the same
host frames (NMT start, stop, pre-operational, reset, SDO uploads, a heartbeat consumer
configured by SDO); every frame either side sends, with its time, and every due time after
each tick must be equal, while the fast side really took the heartbeat-only path.
"""

from __future__ import annotations

import random

from hil.cell import default_cell
from hil.clock import ReplayClock
from hil.inproc import InprocBus
from hil.protocols import cia301 as c


def _side(name: str, fast: bool):
    """A powered-on default cell on a held real-time clock (frames poke their devices), with
    no ticker thread: the test makes the ticks."""
    clock = ReplayClock(1000)
    side = default_cell().build_side(InprocBus(channel=name), clock)
    side.dispatcher.run_locked(lambda: [d.start() for d in side.devices])
    side.dispatcher.start()
    side.heartbeat_fast = fast
    frames: list[tuple[int, str, int, bytes]] = []
    side.dispatcher.taps.append(lambda t, direction, i, d: frames.append((t, direction, i, d)))
    fast_ticks = [0]
    for i, tick in enumerate(side._heartbeat_tick):
        if tick is not None:

            def counted(now_us, tick=tick):
                sent = tick(now_us)
                fast_ticks[0] += sent is not None
                return sent

            side._heartbeat_tick[i] = counted
    return side, clock, frames, fast_ticks


def _sdo_upload(node: int, index: int, sub: int) -> tuple[int, bytes]:
    return c.SDO_RX_BASE + node, bytes((0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0))


def _sdo_download_u32(node: int, index: int, sub: int, value: int) -> tuple[int, bytes]:
    return c.SDO_RX_BASE + node, bytes((0x23, index & 0xFF, index >> 8, sub)) + value.to_bytes(
        4, "little"
    )


#: (time us, frame) the host sends to both cells
HOST_FRAMES = [
    (250_300, _sdo_upload(4, 0x1000, 0)),
    (400_700, (c.NMT_ID, bytes((0x01, 0)))),  # start all
    (650_100, _sdo_upload(1, 0x1018, 1)),
    (900_900, (c.NMT_ID, bytes((0x80, 0)))),  # all to pre-operational
    (1_200_000, (c.NMT_ID, bytes((0x02, 5)))),  # stop node 5: stopped heartbeats
    # node 6 consumes node 5's heartbeat (0x1016:1, 150 ms): a consumer deadline
    (1_300_400, _sdo_download_u32(6, 0x1016, 1, (5 << 16) | 150)),
    (1_700_000, (c.NMT_ID, bytes((0x01, 5)))),  # start node 5
    (2_100_000, (c.NMT_ID, bytes((0x81, 4)))),  # reset node 4
    (2_500_000, _sdo_upload(16, 0x1017, 0)),
]


def _run(side, clock, until_us: int, seed: int) -> list[list]:
    """Tick as the ticker would (grid slots of due or poked devices, a little late), feed
    the host frames at their times; returns the due times after each tick."""
    late = random.Random(seed)
    pending = list(HOST_FRAMES)
    dues = []
    slot = 1000
    while slot <= until_us:
        while pending and pending[0][0] <= slot:
            t, (can_id, data) = pending.pop(0)
            clock.set(t)
            side.dispatcher.feed_data(can_id, data)
        clock.set(slot + late.randrange(30, 300))
        side.dispatcher.run_locked(side._tick_once)
        dues.append(list(side._due))
        due = side._next_due
        following = slot + 1000
        if not side._poked and due is not None and due > following:
            following = -(-due // 1000) * 1000
        if pending and pending[0][0] < following:
            following = -(-pending[0][0] // 1000) * 1000
        slot = max(following, slot + 1000)
    return dues


def test_heartbeat_only_ticks_send_what_the_full_advance_sends():
    runs = []
    for fast in (True, False):
        side, clock, frames, fast_ticks = _side(f"hb-tick-{fast}", fast)

        def tick_once(side=side):
            side._next_due = side._advance()

        side._tick_once = tick_once
        try:
            dues = _run(side, clock, 3_000_000, seed=7)
        finally:
            side.bus.shutdown()
        runs.append((frames, dues, fast_ticks[0]))
    (fast_frames, fast_dues, fast_count), (full_frames, full_dues, full_count) = runs
    assert full_count == 0
    assert fast_count > 300  # the PLC's 10 ms heartbeat over 3 s, and the 100 ms ones
    heartbeats = [f for f in fast_frames if f[1] == "tx" and f[2] & ~0x7F == c.HEARTBEAT_BASE]
    assert len(heartbeats) > 300
    assert {f[3][0] for f in heartbeats if f[3]} >= {
        0x04,
        0x05,
        0x7F,
    }  # stopped, operational, pre-op
    assert fast_frames == full_frames
    assert fast_dues == full_dues


def test_a_node_with_other_work_takes_the_full_advance():
    side, clock, frames, fast_ticks = _side("hb-tick-other", True)
    try:
        clock.set(1000)
        side._advance()
        plc = side.devices[0]
        due = plc._heartbeat_due_us
        assert plc.heartbeat_tick(due - 1) is None  # not due yet
        plc._consumed[99] = due  # a consumed heartbeat: its deadline is looked at
        assert plc.heartbeat_tick(due) is None
        del plc._consumed[99]
        assert plc.heartbeat_tick(due) == due + 10_000  # the PLC's 10 ms heartbeat
        assert frames[-1][2:] == (c.HEARTBEAT_BASE + plc.node_id, bytes((0x7F,)))
    finally:
        side.bus.shutdown()
