"""Comparing what a replay produces with what was recorded; the first divergence, precisely.

A stepped-time recording is compared exactly (same frames, same order, same virtual
time); a real-time one by content and order within a window (:func:`default_window_us`).
A recording cut by a signal is compared in its last cycle only as far as it goes unless
its ``hil.recording.end`` says ``complete`` (:func:`cut_cycle`).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Iterator

from hil.protocols.canopen_decode import CanopenDecoder
from hil.recording.sources import Frame, Recording

REALTIME_WINDOW_US = 20_000


def default_window_us(cycle_us: int) -> int:
    """Real-time tolerance: 20 ms or two cycles, whichever is longer. A real-time device side
    ticks every ~1 ms, but a busy host thread can hold a tick back by several ms (the GIL):
    heartbeats recorded up to 16 ms late have been seen during SDO-heavy set-up."""
    return max(2 * cycle_us, REALTIME_WINDOW_US)


@dataclass
class Divergence:
    reason: str
    expected: Frame | None  # the recorded frame that was not matched
    got: tuple[int | None, int, bytes] | None  # what the replay produced: (time_us, id, data)
    compared: int  # frames matched before it
    context: Frame | None = None  # without an expected frame: the last recorded frame read

    @property
    def cycle(self) -> int:
        frame = self.expected or self.context
        return frame.cycle if frame is not None else 0


class EndOfRecording(Exception):
    """A truncated recording ran out while the host was still talking: stop there."""


def cut_cycle(rec: Recording, cycle: int, rest: Iterator[Frame]) -> int | None:
    """``cycle`` when it is the recording's last cycle and may be incomplete, else None.

    SIGINT, SIGTERM or SIGKILL stop a recording wherever the run is, so only a
    recording that says it ended ``complete`` vouches for its last cycle; a cycle
    is complete once the next SYNC was recorded. ``rest``: the frames not read yet.
    Cycle 0 (before the first SYNC) is never excused: it has no cycle to end.
    """
    if cycle < 1 or rec.end == "complete":
        return None
    if any(f.cycle > cycle for f in rest):
        return None
    return cycle


def cut_note(rec: Recording, cycle: int) -> str:
    why = {"interrupted": "interrupted", "stopped": "the recorder was stopped"}.get(
        rec.end or "",
        "the file was cut short"
        if rec.truncated
        else "it does not say it ended on a cycle boundary",
    )
    return (
        f"recording ends mid-cycle {cycle} ({why}); compared up to the last complete "
        f"cycle {cycle - 1}"
    )


class Diverged(Exception):
    """Raised inside the replay (through the host program's call stack) at a divergence."""

    def __init__(self, divergence: Divergence):
        super().__init__(divergence.reason)
        self.divergence = divergence


class Comparator:
    """Matches produced frames against expected (recorded) frames: exact or windowed."""

    def __init__(self, exact: bool, window_us: int):
        self.exact = exact
        self.window_us = window_us
        self.pending: collections.deque[Frame] = collections.deque()
        self.compared = 0
        self.context: Frame | None = None  # the last recorded frame read

    def expect(self, frame: Frame) -> None:
        self.pending.append(frame)

    def _fail(self, reason: str, expected: Frame | None, got) -> None:
        raise Diverged(Divergence(reason, expected, got, self.compared, self.context))

    def got(self, t_us: int | None, can_id: int, data: bytes, ref_us: int | None = None) -> None:
        """A produced frame at device time ``t_us`` (``ref_us``: replay position, window mode)."""
        pending = self.pending
        if self.exact:
            if not pending:
                self._fail(
                    "unexpected frame: the recording has no frame here", None, (t_us, can_id, data)
                )
            exp = pending[0]
            if exp.can_id != can_id or exp.data != data:
                self._fail("different frame", exp, (t_us, can_id, data))
            if t_us is not None and exp.t_us != t_us:
                self._fail(
                    f"same frame at another time ({t_us - exp.t_us:+d} us)",
                    exp,
                    (t_us, can_id, data),
                )
            pending.popleft()
            self.compared += 1
            return
        ref = t_us if ref_us is None else ref_us
        limit = ref + self.window_us
        for k, exp in enumerate(pending):
            if exp.t_us > limit:
                break
            if exp.can_id == can_id:
                if exp.data != data:
                    self._fail("different frame", exp, (t_us, can_id, data))
                if abs(exp.t_us - ref) > self.window_us:
                    self._fail(
                        f"frame outside the window ({ref - exp.t_us:+d} us)",
                        exp,
                        (t_us, can_id, data),
                    )
                del pending[k]
                self.compared += 1
                return
        self._fail(
            f"unexpected frame: no recorded frame with this CAN ID within ±{self.window_us} us",
            pending[0] if pending else None,
            (t_us, can_id, data),
        )

    def expire(self, now_us: int) -> None:
        """Window mode: recorded frames older than the window were never produced."""
        if self.pending and self.pending[0].t_us < now_us - self.window_us:
            exp = self.pending[0]
            self._fail(f"missing frame: not produced within ±{self.window_us} us", exp, None)

    def settle(self) -> None:
        """Exact mode: every expected frame so far must have been produced."""
        if self.pending:
            self._fail("missing frame: the replay produced nothing here", self.pending[0], None)


@dataclass
class ReplayResult:
    against: str
    exact: bool
    window_us: int
    frames_total: int = 0  # CAN frames read from the recording
    compared: int = 0  # frames compared
    fed: int = 0  # frames injected
    divergence: Divergence | None = None
    decoder: CanopenDecoder | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.divergence is None


def is_stepped(frames_times: list[int], cycle_us: int) -> bool:
    return all(t % cycle_us == 0 for t in frames_times)
