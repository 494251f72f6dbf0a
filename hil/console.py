"""What the CLI shows while it works: progress bars of simulated time and set-up messages.

The one place for progress output (tqdm renders the bars). Everything here
writes to stderr, and only when stderr is a terminal, so pipes, logs, CI and
tests' captured output stay clean; ``--progress``/``--no-progress`` (hil run,
host, replay) or ``HIL_PROGRESS=1``/``0`` force it on or off.

A bar shows simulated time against its total, the real-time factor (simulated
seconds per wall second since the bar started) and the ETA. It costs the
stepped loop nothing measurable: the loop calls it every few cycles, and it
redraws at most every :data:`REDRAW_S` of wall clock.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Callable, TextIO

from tqdm import tqdm

#: shortest wall time between two redraws of a bar or spinner (at most 10 per second)
REDRAW_S = 0.1
#: a set-up step shows a spinner once it has taken this long (unless it is known to be slow)
SLOW_SETUP_S = 1.0
ENV = "HIL_PROGRESS"

_forced: bool | None = None


def force_progress(enabled: bool | None) -> None:
    """On or off whatever stderr is (``--progress``/``--no-progress``); None: decide by tty."""
    global _forced
    _forced = enabled


def progress_enabled(stream: TextIO | None = None) -> bool:
    """Whether progress goes to ``stream`` (stderr): forced by flag or env, else a terminal."""
    if _forced is not None:
        return _forced
    env = os.environ.get(ENV, "").strip().lower()
    if env in ("1", "yes", "on", "true"):
        return True
    if env in ("0", "no", "off", "false"):
        return False
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


def _duration(seconds: float) -> str:
    return tqdm.format_interval(max(0.0, seconds))


class _Bar(tqdm):
    """tqdm with our own fields in ``bar_format``; no monitor thread (we redraw ourselves)."""

    monitor_interval = 0

    def __init__(self, fields: dict[str, str], **kwargs):
        self.fields = fields
        super().__init__(**kwargs)

    @property
    def format_dict(self):
        return {**super().format_dict, **self.fields}


class SimProgress:
    """A bar of simulated time: where the work is, how fast against the wall clock, when it ends.

    ``update(sim_s, count)``: ``count`` is the measure of work done (simulated
    seconds for a run, frames for a replay) against ``total``; the ETA comes
    from the average pace since the first update. ``clock`` is injectable so
    tests draw bars without waiting.
    """

    def __init__(
        self,
        label: str,
        total: float | None,
        *,
        unit: str = "s",
        total_s: float | None = None,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.label, self.total, self.unit, self.total_s = label, total or None, unit, total_s
        self.stream = sys.stderr if stream is None else stream
        self.clock = clock
        self._bar: _Bar | None = None
        self._start: tuple[float, float, float] | None = None  # wall, sim_s, count
        self._next_draw = 0.0
        self._sim_s = 0.0
        self._count = 0.0
        self._dirty = False
        self._closed = False

    def update(
        self, sim_s: float | None, count: float | None = None, *, final: bool = False
    ) -> None:
        if self._closed:
            return
        now = self.clock()
        if sim_s is not None:
            self._sim_s = sim_s
        self._count = self._sim_s if count is None else count
        if self._start is None:
            self._start = (now, self._sim_s, self._count)
        self._dirty = True
        if now < self._next_draw and not final:
            return
        self._next_draw = now + REDRAW_S
        self._draw(now)

    def _draw(self, now: float) -> None:
        wall0, sim0, count0 = self._start
        wall = now - wall0
        rate = (self._sim_s - sim0) / wall if wall > 0 else None
        pace = (self._count - count0) / wall if wall > 0 else None
        total_s = f"/{self.total_s:.3f}" if self.total_s else ""
        fields = {
            "sim": f"{self._sim_s:.3f}{total_s} s simulated",
            "rtf": f"{rate:.1f}x real time" if rate is not None else "?x real time",
            "eta": (_duration((self.total - self._count) / pace) if pace and self.total else "?"),
        }
        if self.unit != "s":
            fields["sim"] += (
                f", {self._count:.0f}{'/%d' % self.total if self.total else ''} {self.unit}"
            )
        n = min(self._count, self.total) if self.total else self._count
        if self._bar is None:
            _open.append(self)
            known = "{percentage:3.0f}%|{bar}| " if self.total else ""
            self._bar = _Bar(
                fields,
                total=self.total,
                file=self.stream,
                leave=True,
                ascii=True,
                desc=self.label,
                initial=n,
                position=0,
                mininterval=0,
                miniters=0,
                bar_format="{desc}: " + known + "{sim}, {rtf}, ETA {eta}",
            )
        else:
            self._bar.fields = fields
            self._bar.n = n
            self._bar.refresh()
        self._dirty = False

    def close(self) -> None:
        """The last draw (done) and a newline; the summary follows on its own line."""
        if self._dirty and not self._closed:
            self._draw(self.clock())
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            _open.remove(self)


_open: list[SimProgress] = []


def end_bars() -> None:
    """Close the bars still drawn (an interrupted run), so a message after them starts a line."""
    for bar in list(_open):
        bar.close()


def cycle_progress(
    label: str,
    cycle_s: float,
    stream: TextIO | None = None,
    clock: Callable[[], float] = time.monotonic,
):
    """A run's progress callback ``(done_cycles, total_cycles)`` (hil.scenario), or None when
    progress is off."""
    if not progress_enabled(stream if stream is not None else sys.stderr):
        return None
    bar: SimProgress | None = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = SimProgress(
                label, total * cycle_s, total_s=total * cycle_s, stream=stream, clock=clock
            )
        bar.update(done * cycle_s, final=done >= total)
        if done >= total:
            bar.close()

    return progress


def frame_progress(
    label: str, stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic
):
    """A replay's progress callback ``(frames_done, frames_total, t_s=None)``
    (hil.recording.replay),
    or None when progress is off; ``frames_total`` 0 means not known."""
    if not progress_enabled(stream if stream is not None else sys.stderr):
        return None
    bar: SimProgress | None = None

    def progress(done: int, total: int, t_s: float | None = None) -> None:
        nonlocal bar
        if bar is None:
            bar = SimProgress(label, total, unit="frames", stream=stream, clock=clock)
        end = bool(total) and done >= total
        bar.update(t_s, done, final=end)
        if end:
            bar.close()

    return progress


# --- set-up steps ------------------------------------------------------------------------
_active: list["setup_step"] = []


class setup_step:
    """A set-up step that may take a while: a spinner with its elapsed time on the terminal.

    Shown once the step has run :data:`SLOW_SETUP_S` (``slow=True``: at once,
    for steps known to take seconds, like a controller synthesis), then a
    ``done in`` line. A step inside another takes the line while it runs.
    """

    FRAMES = "|/-\\"

    def __init__(
        self,
        what: str,
        *,
        slow: bool = False,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.what, self.slow, self.clock = what, slow, clock
        self.stream = sys.stderr if stream is None else stream
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._shown = False
        self._lock = threading.Lock()

    def __enter__(self) -> "setup_step":
        if not progress_enabled(self.stream):
            return self
        self._t0 = self.clock()
        _active.append(self)
        if self.slow:
            self._draw(0)
        self._thread = threading.Thread(target=self._spin, name="hil-setup-spinner", daemon=True)
        self._thread.start()
        return self

    def _draw(self, k: int) -> None:
        with self._lock:
            if _active and _active[-1] is self and not self._stop.is_set():
                self._shown = True
                self.stream.write(
                    f"\r{self.FRAMES[k % 4]} {self.what} ({self.clock() - self._t0:.0f} s)\x1b[K"
                )
                self.stream.flush()

    def _spin(self) -> None:
        if not self.slow and self._stop.wait(SLOW_SETUP_S):
            return
        k = 1
        while not self._stop.wait(REDRAW_S):
            self._draw(k)
            k += 1

    def __exit__(self, *exc) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join()
        _active.remove(self)
        with self._lock:
            if self._shown:
                outcome = "done" if exc[0] is None else "failed"
                self.stream.write(
                    f"\r{self.what}: {outcome} in {self.clock() - self._t0:.1f} s\x1b[K\n"
                )
                self.stream.flush()
