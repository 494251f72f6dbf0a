"""The real-time account where it is reported: the ticker's counts (settable clock and CPU, so
every count is exact), the overrun warning's 0.1 % threshold, and a short real run whose
account is in ``hil run --realtime``'s summary, the recording's ``hil.recording.end`` record
and the ``@status`` reply. No timing is asserted of the real run: only that the fields are
there and agree with each other (ticks + idle + skipped == slots, SYNCs == SYNCs recorded)."""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import pytest

from hil.clock import OVERRUN_WARN_FRACTION, ReplayClock, Ticker
from hil.recording.mcap_reader import McapFile
from hil.recording.schemas import END_METADATA_NAME
from hil.scenario import load_scenario, run_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "tentacle.toml"
COUNTS = {
    "period_us",
    "slots",
    "ticks",
    "idle",
    "skipped",
    "overruns",
    "max_late_us",
    "mean_late_us",
    "max_finish_late_us",
    "cpu_us",
    "max_cpu_us",
    "syncs",
    "sync_overruns",
    "max_sync_us",
    "rx_frames",
    "rx_late",
    "max_rx_wait_us",
    "max_rx_queued_bytes",
}


class FakeCpu:
    def __init__(self):
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def test_ticker_counts_cpu_syncs_and_slots_exactly_on_a_settable_clock():
    clock, cpu = ReplayClock(1000), FakeCpu()
    ticker = Ticker(clock, 1000, cpu_ns=cpu)
    ticker.sync_period_us = 2000
    for begin, end, cpu_us in [(1000, 1300, 250), (2400, 2600, 100), (4500, 5200, 700)]:
        clock.set(begin)
        ticker.begin()
        cpu.ns += cpu_us * 1000
        clock.set(end)
        ticker.end()
    stop, wake = threading.Event(), threading.Event()
    wake.set()  # an idle sleep woken at once at 5200: the next tick is 6000's, 5000 was idle
    assert ticker.wait(stop, until_us=50_000, wake=wake)
    ticker.sync_handled(6000, 7500)  # within its 2 ms cycle
    ticker.sync_handled(8000, 10_001)  # handled after its period: an overrun
    counts = ticker.counts()
    assert set(counts) == COUNTS
    assert counts["cpu_us"] == 1050 and counts["max_cpu_us"] == 700
    assert (counts["ticks"], counts["skipped"], counts["overruns"]) == (3, 1, 1)
    assert (counts["syncs"], counts["sync_overruns"], counts["max_sync_us"]) == (2, 1, 2001)
    assert counts["idle"] == 1
    assert counts["ticks"] + counts["idle"] + counts["skipped"] == counts["slots"] == 5
    # idle slots slept through count as slots, not as ticks, skips or overruns
    clock.set(5900)
    ticker.wait(stop, until_us=9000)  # sleeps to the 9000 slot: 6000, 7000, 8000 idle
    clock.set(9000)
    ticker.begin()
    ticker.end()
    counts = ticker.counts()
    assert counts["idle"] == 4 and counts["ticks"] == 4 and counts["overruns"] == 1
    assert counts["ticks"] + counts["idle"] + counts["skipped"] == counts["slots"] == 9
    assert (
        "CPU 1050 us (max 700 us a tick); 2 SYNCs, 1 overruns, longest 2001 us" in ticker.summary()
    )


def test_the_overrun_warning_starts_above_a_tenth_of_a_percent_of_ticks_and_syncs():
    ticker = Ticker(ReplayClock(1000), 1000, cpu_ns=lambda: 0)
    assert ticker.overrun_warning() is None  # nothing handled
    ticker.ticks, ticker.syncs = 1500, 500  # 2000 cycles: 2 overruns is exactly 0.1 %
    ticker.overruns, ticker.sync_overruns = 1, 1
    assert 2 <= OVERRUN_WARN_FRACTION * 2000 and ticker.overrun_warning() is None
    ticker.sync_overruns = 2
    warning = ticker.overrun_warning()
    assert warning.startswith("warning: 3 of 2000 real-time cycles overran (0.15 % > 0.1 %")
    assert "\n" not in warning


def test_frames_read_off_the_bus_count_from_when_they_were_read():
    """A backlog in the bus connection (the local bus server reads a client's frames and
    hands them over one by one): a frame handled more than a cycle after it was read is
    late, and a SYNC counts from its read time, so one that waited behind others overruns
    although its own handling took 100 us."""
    clock = ReplayClock(1000)
    ticker = Ticker(clock, 1000, cpu_ns=lambda: 0)
    ticker.sync_period_us = 1000
    clock.set(10_000)
    assert ticker.arrival_us() is None
    ticker.frame_arrived(10_000, queued_bytes=300)
    assert ticker.arrival_us() == 10_000
    clock.set(10_400)
    ticker.frame_handled()  # on time
    ticker.frame_arrived(10_000, queued_bytes=0)  # read in the same chunk, handled later
    clock.set(12_500)
    began = clock.now_us
    clock.set(12_600)
    ticker.sync_handled(min(began, ticker.arrival_us()), clock.now_us)
    ticker.frame_handled()
    assert ticker.arrival_us() is None
    counts = ticker.counts()
    assert (counts["rx_frames"], counts["rx_late"], counts["max_rx_wait_us"]) == (2, 1, 2600)
    assert counts["max_rx_queued_bytes"] == 300
    assert (counts["syncs"], counts["sync_overruns"], counts["max_sync_us"]) == (1, 1, 2600)
    assert "2 frames read off the bus, 1 handled more than a cycle after" in ticker.summary()
    warning = ticker.overrun_warning()
    assert "1 of 2 frames from the bus were handled more than a cycle after" in warning


def test_the_local_bus_tells_a_real_time_daemon_when_each_client_frame_was_read():
    """The real-time default cell on a local bus: every SYNC a client sends is accounted
    from its read time (the counts agree; nothing about how late is asserted)."""
    import can

    from hil.bus import BusSpec
    from hil.cell import default_cell
    from hil.daemon import Daemon

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    daemon = Daemon(BusSpec("local", "acct", port), default_cell(), stepped=False)
    daemon.start()
    try:
        bus = can.Bus(interface="hil_local", channel="acct", port=port)
        try:
            for _ in range(20):
                bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
            pause = threading.Event()
            for _ in range(1200):  # up to a minute on a loaded machine; nothing timed
                if daemon.side.sync_count == 20:
                    break
                pause.wait(0.05)
        finally:
            bus.shutdown()
    finally:
        daemon.stop()
    counts = daemon.side.ticker.counts()
    assert daemon.side.sync_count == counts["syncs"] == 20
    assert counts["rx_frames"] == 20 and counts["rx_late"] <= 20
    assert counts["max_sync_us"] <= counts["max_rx_wait_us"]


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("rt") / "rt.mcap"
    result = run_scenario(load_scenario(SCENARIO), stepped=False, duration_s=0.05, record=path)
    mcap = McapFile(path)
    end = dict(mcap.metadata[END_METADATA_NAME])
    mcap.close()
    return result, end


def test_a_real_time_run_returns_its_account_and_records_it_in_the_end_record(realtime_run):
    result, end = realtime_run
    timing = result.timing
    assert set(timing) == COUNTS and timing["period_us"] == 1000
    assert timing["ticks"] > 0 and timing["syncs"] == int(end["syncs"]) == result.cycles
    assert timing["ticks"] + timing["idle"] + timing["skipped"] == timing["slots"]
    assert timing["overruns"] <= timing["ticks"]
    assert timing["sync_overruns"] <= timing["syncs"]
    assert timing["max_late_us"] >= timing["mean_late_us"] >= 0
    assert timing["max_cpu_us"] <= timing["cpu_us"]
    assert {k: int(v) for k, v in end.items() if k.startswith("timing.")} == {
        f"timing.{k}": v for k, v in timing.items()
    }  # the same account, taken at stop
    assert end["end"] == "complete"
    assert result.timing_lines[0].startswith(f"real-time ticker: {timing['ticks']} ticks of ")
    overran = timing["overruns"] + timing["sync_overruns"]
    handled = timing["ticks"] + timing["syncs"]
    assert (result.timing_warning is not None) == (overran > OVERRUN_WARN_FRACTION * handled)


def test_a_stepped_run_has_no_account_and_no_timing_fields(tmp_path):
    path = tmp_path / "st.mcap"
    result = run_scenario(load_scenario(SCENARIO), stepped=True, duration_s=0.01, record=path)
    mcap = McapFile(path)
    end = dict(mcap.metadata[END_METADATA_NAME])
    mcap.close()
    assert result.timing is None and result.timing_lines == [] and result.timing_warning is None
    assert set(end) == {"end", "syncs", "frames"}


def test_hil_run_realtime_prints_the_account_after_the_summary(capsys):
    from hil.cli import main

    assert main(["run", str(SCENARIO), "--realtime", "--duration", "0.02", "--no-progress"]) == 0
    out = capsys.readouterr().out
    ticker = [line for line in out.splitlines() if line.startswith("real-time ticker: ")]
    assert len(ticker) == 1 and " SYNCs, " in ticker[0] and "CPU " in ticker[0]
    assert out.index("scenario ") < out.index("real-time ticker: ")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_status_has_the_timing_object_in_real_time_and_hil_status_prints_it(capsys):
    from hil.bus import open_bus
    from hil.clock import RealTimeClock
    from hil.device_side import DeviceSide
    from hil.telemetry import Telemetry, TelemetryConfig
    from hil.telemetry.cli import _print_status
    from hil.telemetry.session import device_overruns

    from devices.stepper.card import StepperCard

    clock = RealTimeClock(1000)
    side = DeviceSide(open_bus("virtual:rt-status"), clock, [StepperCard(4, clock)])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Telemetry(TelemetryConfig(listen=[endpoint]), "rtcell") as tel:
        tel.attach_device_side(side)
        assert "timing" not in tel.status_reply()  # not started: no ticker yet
        assert device_overruns(side) is None
        side.start()
        try:
            reply = tel.status_reply()
        finally:
            side.stop()
        final = tel.status_reply()["timing"]
        shown = tel.status_reply()
    assert reply["mode"] == "realtime" and set(reply["timing"]) == COUNTS
    assert final["ticks"] + final["idle"] + final["skipped"] == final["slots"]
    assert final["ticks"] >= reply["timing"]["ticks"]
    assert device_overruns(side) == final["overruns"] + final["sync_overruns"]
    _print_status(shown)
    out = capsys.readouterr().out
    assert f"  real-time: {final['ticks']} ticks of 1000 us ({final['idle']} idle" in out


def test_daemon_stop_closes_the_local_bus_server_before_the_devices():
    """Host frames still queued in the local bus connections must not reach devices whose
    bus is already shut down (a JR3 took the failed send for a watchdog reset and lost
    its timing account; bench/bench_active_cell.py found it)."""
    import threading
    from types import SimpleNamespace

    from hil.daemon import Daemon

    order = []
    daemon = SimpleNamespace(
        stopped=threading.Event(),
        local_server=SimpleNamespace(close=lambda: order.append("local bus server")),
        side=SimpleNamespace(stop=lambda: order.append("devices")),
        recorder=None,
        telemetry=None,
        camera=None,
    )
    Daemon.stop(daemon)
    assert order == ["local bus server", "devices"]
