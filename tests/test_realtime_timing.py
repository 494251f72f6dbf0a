"""Real-time accounting without real time: the clock starts at power-on, the ticker's lateness,
overrun and skip counts, and the JR3 bridge's async slots (sent, late, skipped), all driven by a
settable clock so every count is exact."""

import threading

from devices.jr3.bridge import Jr3Bridge
from hil.clock import RealTimeClock, ReplayClock, Ticker

NODE = 0x20
START_ASYNC_10MS = bytes.fromhex("C80010270000")  # the bridge README's example: 10 ms, 2 Hz
PERIOD_US = 10_000


def test_real_time_clock_reads_zero_until_the_devices_power_on():
    clock = RealTimeClock(1000)
    assert clock.now_us == 0  # devices built now are built at t = 0
    clock.start()
    first = clock.now_us
    clock.start()  # a second start does not move power-on
    assert clock.now_us >= first >= 0


def test_ticker_measures_lateness_and_counts_overruns_and_skipped_slots():
    clock = ReplayClock(1000)
    ticker = Ticker(clock, 1000, cpu_ns=lambda: 0)
    for begin, end in [(1000, 1300), (2400, 2600), (4500, 5200), (5200, 5300)]:
        clock.set(begin)
        assert ticker.begin() == begin
        clock.set(end)
        ticker.end()
    # due 1000 on time; due 2000 400 us late; due 3000 begins 1500 us late, when 4000 is due
    # too: 3000 is skipped, the tick runs as 4000's and ends 200 us after 5000 was due (an
    # overrun), 2200 us after 3000's work was due; due 5000 200 us late
    assert (ticker.ticks, ticker.skipped, ticker.overruns) == (4, 1, 1)
    assert ticker.max_late_us == 1500 and ticker.total_late_us == 2100
    assert ticker.max_finish_late_us == 2200
    assert ticker.summary() == (
        "4 ticks of 1000 us, 1 overruns, 1 skipped, 0 idle, "
        "lateness max 1500 us (mean 525 us), finished at most 2200 us "
        "late, CPU 0 us (max 0 us a tick); 0 SYNCs, 0 overruns, "
        "longest 0 us"
    )
    stop = threading.Event()
    stop.set()
    assert ticker.wait(stop) is False


def test_a_tick_overruns_only_when_it_ends_after_the_next_work_is_due():
    """Issue 14's definition, "a tick handled after its period": an idle cell's heartbeat
    tick that takes 1.3 ms has not overrun when the next work is 10 ms away, and has when
    the next work was due at the next slot (or a device asks for every slot: None)."""
    clock = ReplayClock(1000)
    ticker = Ticker(clock, 1000, cpu_ns=lambda: 0)
    stop = threading.Event()
    clock.set(500)
    ticker.wait(stop, until_us=10_000)  # idle to the 10 ms slot (ReplayClock: no sleep)
    for due, next_due in [(10_000, 20_000), (20_000, 21_000), (30_000, None)]:
        if due > 10_000:
            ticker.wait(stop, until_us=due)
        clock.set(due + 100)
        ticker.begin()
        clock.set(due + 1400)  # the work took 1.3 ms
        ticker.end(next_due)
    assert ticker.overruns == 2  # the 20 ms tick (21 ms was due) and the 30 ms one
    assert ticker.max_finish_late_us == 1400 and ticker.skipped == 0
    # ended after the next work was due, but before its grid slot: not an overrun
    clock.set(40_000)
    ticker.begin()
    clock.set(40_900 + 1000)
    ticker.end(41_500)  # due 41.5 ms: its slot is 42 ms
    assert ticker.overruns == 2


class Port:
    """The bridge's bus port: records what it sends, with the clock's time."""

    def __init__(self, clock):
        self.clock = clock
        self.sent: list[tuple[int, int, bytes]] = []

    def send(self, can_id, data):
        self.sent.append((self.clock.now_us, can_id, bytes(data)))

    def subscribe(self, can_id, handler):
        pass


def test_late_async_pairs_go_out_late_or_are_skipped_and_every_slot_is_counted():
    clock = ReplayClock(1000)  # not stepped: the bridge behaves as in real time
    bridge = Jr3Bridge(NODE, clock, init_time_us=0)
    port = Port(clock)
    bridge.attach(port)
    bridge.start()
    bridge._on_frame(0x200 | NODE, START_ASYNC_10MS)
    for t in range(1000, 101_000, 1000):  # ticks on time: pairs due at 0, 10, ..., 100 ms
        clock.set(t)
        bridge.advance_to(t)
    clock.set(135_000)  # 25 ms overdue: 110 and 120 are skipped, 130 goes out 5 ms late
    bridge.advance_to(135_000)
    clock.set(155_000)  # 140 (15 ms late, a whole period: late) and 150 go out in a burst
    bridge.advance_to(155_000)
    clock.set(160_000)
    bridge._on_frame(0x280 | NODE, b"")  # stop: the pair due at 160 goes out first
    forces = [(t, data) for t, can_id, data in port.sent if can_id == 0x600 | NODE]
    moments = [t for t, can_id, _ in port.sent if can_id == 0x680 | NODE]
    slots_in_window = 1 + 160_000 // PERIOD_US  # start to stop, the first pair at the start
    counts = bridge.timing_counts()
    assert counts["async_slots"] == slots_in_window == 17
    assert len(forces) == len(moments) == counts["async_sent"] == 15
    assert len(forces) + counts["async_skipped"] == slots_in_window
    assert counts["async_late"] == 1 and counts["async_max_late_us"] == 15_000
    counters = [int.from_bytes(data[6:8], "little") for _, data in forces]
    assert counters == list(range(15))  # the skipped slots took no counter value
    assert [t for t, _ in forces][11:] == [135_000, 155_000, 155_000, 160_000]


def test_head_samples_more_than_20_ms_overdue_are_counted_as_skipped():
    """A streaming bridge fed by a world (its sensor thread runs on a moving input); one
    without a world waits for its next event (below)."""
    clock = ReplayClock(1000)
    bridge = Jr3Bridge(NODE, clock, init_time_us=0)
    bridge.wrench_source = lambda t_s: (0.0,) * 6
    bridge.attach(Port(clock))
    bridge.start()  # the sample at 0 runs; the next is due at 125 us
    bridge._on_frame(0x180 | NODE, b"")  # start sync
    assert bridge.mode == "sync"
    clock.set(50_000)
    bridge.advance_to(50_000)
    # 49 875 us overdue: all but the last 20 ms (160 samples, up to 50 000 included) skipped
    assert bridge.timing_counts()["samples_skipped"] == (50_000 - 125 - 20_000) // 125


def test_a_streaming_head_without_a_world_is_due_only_at_its_async_slots():
    """No world: the head's input cannot change between events, so the real-time ticker
    need not wake it every tick: due at the next async slot, its samples taken in one run
    then (none skipped), and each pair still on time."""
    clock = ReplayClock(1000)
    bridge = Jr3Bridge(NODE, clock, init_time_us=0)
    port = Port(clock)
    bridge.attach(port)
    bridge.start()
    bridge._on_frame(0x200 | NODE, START_ASYNC_10MS)  # the first pair at 0, then 10 000...
    assert bridge.next_due_us(2000) == 10_000
    for due in range(10_000, 60_000, PERIOD_US):
        clock.set(due)
        bridge.advance_to(due)
        assert bridge.next_due_us(due) == due + PERIOD_US
    counts = bridge.timing_counts()
    assert counts["samples_skipped"] == 0 and counts["async_late"] == 0
    assert counts["async_sent"] == counts["async_slots"] == 6
    assert [t for t, can_id, _ in port.sent if can_id == 0x600 | NODE] == list(
        range(0, 60_000, PERIOD_US)
    )
    bridge.wrench_source = lambda t_s: (0.0,) * 6  # with a world: every tick
    assert bridge.next_due_us(52_000) == 52_000


def test_an_idle_head_is_not_late_before_its_catch_up_bound_of_one_second():
    """Not streaming, no world: the head's samples wait for its next run (up to 64 ms,
    ``Jr3Bridge.IDLE_BLOCK_US``); only a lag beyond 1 s skips samples."""
    clock = ReplayClock(1000)
    bridge = Jr3Bridge(NODE, clock, init_time_us=0)
    bridge.attach(Port(clock))
    bridge.start()
    clock.set(900_000)
    bridge.advance_to(900_000)
    assert bridge.timing_counts()["samples_skipped"] == 0
    clock.set(3_000_000)
    bridge.advance_to(3_000_000)
    assert bridge.timing_counts()["samples_skipped"] == (3_000_000 - 900_125 - 1_000_000) // 125


def test_a_long_catch_up_runs_in_chunks_with_the_bits_of_tick_by_tick():
    """No world, streaming async: one advance over 300 ms (2400 samples, in chunks of
    Jr3Sensor.RUN_BLOCK) leaves the head's raw words and the bridge's filter as 300 ticks
    of 1 ms do, bit for bit (the pairs differ: slots over 20 ms overdue are skipped)."""

    def run(step_us):
        clock = ReplayClock(1000)
        bridge = Jr3Bridge(NODE, clock, init_time_us=0)
        port = Port(clock)
        bridge.attach(port)
        bridge.start()
        bridge._on_frame(0x200 | NODE, START_ASYNC_10MS)
        for t in range(step_us, 300_001, step_us):
            clock.set(t)
            bridge.advance_to(t)
        return bridge.filtered, bridge.shared, bridge.sensor.raw.tolist()

    assert 300_000 // 125 > 4 * Jr3Bridge(NODE, ReplayClock(1000)).sensor.RUN_BLOCK
    assert run(300_000) == run(1000)
