"""Progress on long work (hil.console): bars of simulated time on a terminal, nothing elsewhere."""

from __future__ import annotations

import io

import pytest

from hil import console
from hil.host import design_store
from tests.test_design_store import SCENARIO_MODEL


class Terminal(io.StringIO):
    """A stream that says it is a terminal, as stderr is in an interactive shell."""

    def isatty(self) -> bool:
        return True


class FakeClock:
    def __init__(self):
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture(autouse=True)
def decided_by_the_stream(monkeypatch):
    monkeypatch.delenv(console.ENV, raising=False)
    console.force_progress(None)
    yield
    console.force_progress(None)
    console.end_bars()


def last_draw(text: str) -> str:
    return [part for part in text.replace("\n", "\r").split("\r") if part][-1]


def test_run_bar_shows_simulated_time_real_time_factor_and_eta():
    stream, clock = Terminal(), FakeClock()
    progress = console.cycle_progress("scenario tentacle", 0.002, stream=stream, clock=clock)
    for k in (0, 1500):  # 3 s simulated in 1 s of wall clock: 3x, 9 s left at that pace
        clock.now_s = k / 1500
        progress(k, 6000)
    draw = last_draw(stream.getvalue())
    assert draw.startswith("scenario tentacle:  25%|")
    assert "3.000/12.000 s simulated" in draw and "3.0x real time" in draw
    assert draw.endswith("ETA 00:03")


def test_run_bar_ends_on_its_own_line_at_the_total():
    stream, clock = Terminal(), FakeClock()
    progress = console.cycle_progress("scenario tentacle", 0.002, stream=stream, clock=clock)
    progress(0, 6000)
    clock.now_s = 2.0
    progress(6000, 6000)
    assert stream.getvalue().endswith("\n")
    assert "100%|" in last_draw(stream.getvalue()) and "6.0x real time" in stream.getvalue()


def test_an_interrupted_bar_is_ended_so_a_message_starts_its_own_line():
    stream = Terminal()
    progress = console.cycle_progress("scenario tentacle", 0.002, stream=stream, clock=FakeClock())
    progress(0, 6000)
    console.end_bars()
    assert stream.getvalue().endswith("\n") and not console._open


def test_redraws_at_most_every_redraw_interval_of_wall_clock():
    stream, clock = Terminal(), FakeClock()
    progress = console.cycle_progress("scenario tentacle", 0.002, stream=stream, clock=clock)
    for k in range(0, 1000, 50):  # 20 calls within one redraw interval
        progress(k, 6000)
    drawn = stream.getvalue().count("s simulated")
    clock.now_s = console.REDRAW_S
    progress(1000, 6000)
    assert drawn == 1 and stream.getvalue().count("s simulated") == 2


def test_replay_bar_counts_frames_and_shows_recorded_time():
    stream, clock = Terminal(), FakeClock()
    progress = console.frame_progress("replay x.mcap", stream=stream, clock=clock)
    progress(0, 8000, 0.0)
    clock.now_s = 0.5
    progress(2000, 8000, 1.0)  # 1 s of recording in 0.5 s: 2x; 6000 frames left: 1.5 s
    draw = last_draw(stream.getvalue())
    assert "1.000 s simulated, 2000/8000 frames" in draw and "2.0x real time" in draw
    assert draw.endswith("ETA 00:01")


def test_replay_bar_without_a_known_total_has_no_eta():
    stream, clock = Terminal(), FakeClock()
    progress = console.frame_progress("replay x.log", stream=stream, clock=clock)
    progress(0, 0, 0.0)
    clock.now_s = 1.0
    progress(2000, 0, 4.0)
    draw = last_draw(stream.getvalue())
    assert "4.000 s simulated, 2000 frames, 4.0x real time, ETA ?" == draw.split(": ", 1)[1]


def test_nothing_is_written_when_stderr_is_not_a_terminal():
    stream = io.StringIO()
    assert console.cycle_progress("scenario tentacle", 0.002, stream=stream) is None
    assert console.frame_progress("replay x.mcap", stream=stream) is None
    with console.setup_step("computing design", slow=True, stream=stream):
        pass
    assert stream.getvalue() == ""


@pytest.mark.parametrize(
    "forced, env, shown",
    [(True, None, True), (None, "1", True), (False, None, False), (None, "0", False)],
)
def test_flag_or_environment_forces_progress(monkeypatch, forced, env, shown):
    console.force_progress(forced)
    if env is not None:
        monkeypatch.setenv(console.ENV, env)
    assert console.progress_enabled(io.StringIO()) is shown
    assert console.progress_enabled(Terminal()) is shown


def test_no_progress_flag_silences_a_terminal():
    from hil.cli import build_parser

    args = build_parser().parse_args(["run", "scenarios/tentacle.toml", "--no-progress"])
    console.force_progress(args.progress)
    assert console.cycle_progress("scenario tentacle", 0.002, stream=Terminal()) is None


def test_a_design_store_miss_prints_its_set_up_message(tmp_path, monkeypatch):
    monkeypatch.setattr(design_store, "STORE_DIR", tmp_path / "store")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(design_store, "_memory", {})
    monkeypatch.setattr(design_store, "misses", [])
    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    design_store.stored(
        "two_dof", {"model": SCENARIO_MODEL, "step_a": 2.5}, lambda: {"gain_v_per_a": 1.5}
    )  # what it computes does not matter here
    text = terminal.getvalue()
    assert "computing design two_dof (not in the store" in text
    assert "computing design two_dof (not in the store; takes seconds): done in " in text
    assert text.endswith(" s\x1b[K\n")


def test_a_stored_design_prints_nothing(monkeypatch):
    monkeypatch.setattr(design_store, "_memory", {})
    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    design_store.two_dof(SCENARIO_MODEL, 2.0)
    assert terminal.getvalue() == ""
