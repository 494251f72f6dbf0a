"""Replay against the devices: the recorded host frames fed to a rebuilt device side.

The scenario's cell is rebuilt (same devices, same world seed) and the recorded
host-to-device (``rx``) frames are fed to its device side one at a time; each frame the
devices send in answer is compared with the next recorded device-to-host (``tx``) frame
(:mod:`hil.recording.replay` says how, and how real-time recordings are followed).
"""

from __future__ import annotations

import collections
import itertools
import time
from typing import Callable

import can

from hil.clock import ReplayClock
from hil.protocols.canopen_decode import CanopenDecoder
from hil.recording.compare import (
    Comparator,
    Diverged,
    ReplayResult,
    cut_cycle,
    cut_note,
    default_window_us,
)
from hil.recording.sources import Frame, Recording


class _NullBus(can.BusABC):
    """Where the replayed devices send: nowhere (the dispatcher's taps see every frame)."""

    def __init__(self):
        super().__init__(channel="replay")
        self.channel_info = "replay sink"

    def send(self, msg, timeout=None):
        pass

    def _recv_internal(self, timeout):
        return None, False


def replay_devices(
    rec: Recording,
    scenario,
    *,
    stepped: bool,
    timing: str = "fast",
    window_us: int | None = None,
    seed: int | None = None,
    progress=None,
    patch_devices: Callable | None = None,
) -> ReplayResult:
    """Feed the recorded rx frames to a rebuilt device side; compare what it sends."""
    from hil.clock import SteppedClock

    cell = scenario.cell
    window = default_window_us(cell.cycle_us) if window_us is None else window_us
    result = ReplayResult("devices", stepped, 0 if stepped else window)
    clock = SteppedClock(cell.cycle_us) if stepped else ReplayClock(cell.cycle_us)
    side = cell.build_side(_NullBus(), clock, scenario.seed if seed is None else seed)
    if patch_devices is not None:
        patch_devices(side)
    comparator = Comparator(stepped, result.window_us)
    decoder = result.decoder = CanopenDecoder(
        rec.nodes or {d.node_id: d.kind for d in cell.devices}
    )
    produced: list[tuple[int, int, bytes]] = []
    side.dispatcher.taps.append(
        lambda t, d, i, data: produced.append((t, i, data)) if d == "tx" else None
    )
    dispatcher = side.dispatcher
    t_wall0 = time.monotonic()

    def check(ref_us: int | None = None) -> None:
        if produced:
            batch = produced[:]
            produced.clear()
            for t, i, data in batch:
                comparator.got(t, i, data, ref_us)

    def advance(now_us: int) -> None:
        for device in side.devices:
            device.advance_to(now_us)
        if side.world_step is not None:
            side.world_step(now_us)

    fed_cycle = 0  # the cycle of the frame whose answers are being compared
    try:
        frames = rec.frames()
        lookahead: collections.deque[Frame] = collections.deque()
        exhausted = False
        first = next(frames, None)
        if first is not None:
            lookahead.append(first)
            if first.direction == "tx":
                comparator.expect(first)
            if not stepped:
                clock.set(first.t_us)  # the devices powered on when the recording began
        dispatcher.run_locked(lambda: [d.start() for d in side.devices])

        def pull_until(limit_us: float) -> None:
            nonlocal exhausted
            while not exhausted and (not lookahead or lookahead[-1].t_us <= limit_us):
                f = next(frames, None)
                if f is None:
                    exhausted = True
                    return
                lookahead.append(f)
                if f.direction == "tx":
                    comparator.expect(f)

        while True:
            pull_until(-1 if stepped else (lookahead[0].t_us if lookahead else 0) + window)
            if not lookahead:
                break
            f = lookahead.popleft()
            result.frames_total += 1
            comparator.context = f
            decoder.observe(f.can_id, f.data)
            if progress is not None and f.index % 2000 == 0:
                progress(f.index, rec.total or 0, f.t_us * 1e-6)
            if stepped:
                if f.direction == "tx":
                    continue  # already expected; compared when the next rx is fed
                check()
                comparator.settle()
                if timing == "original":
                    _sleep_until(t_wall0 + f.t_us * 1e-6)
                fed_cycle = f.cycle
                dispatcher.feed(f.message())
                result.fed += 1
            else:
                fed_cycle = f.cycle
                clock.set(f.t_us)
                if timing == "original":
                    _sleep_until(t_wall0 + f.t_us * 1e-6)
                if f.direction == "tx":
                    # a device frame nothing fed so far explains (heartbeat, timer, event): the
                    # device side ticked here; tick the replayed one at the same time
                    if any(p.index == f.index for p in comparator.pending):
                        dispatcher.run_locked(lambda: advance(clock.now_us))
                else:
                    dispatcher.feed(f.message())
                    result.fed += 1
                check(clock.now_us)
                comparator.expire(clock.now_us)
        if rec.truncated:  # the recording stops mid-answer: what comes after is not known
            del produced[len(comparator.pending) :]
        check(None if stepped else clock.now_us)
        if comparator.pending:
            comparator.settle()
        if dispatcher.errors.count:
            result.notes.append(
                f"the replayed devices raised {dispatcher.errors.count} "
                f"handler errors; first:\n{dispatcher.errors.first}"
            )
    except Diverged as err:
        div = err.divergence
        cut = cut_cycle(
            rec,
            div.expected.cycle if div.expected is not None else fed_cycle,
            itertools.chain(lookahead, frames),
        )
        if cut is None:
            result.divergence = div
        else:
            result.notes.append(cut_note(rec, cut))
    finally:
        side.stop()
        rec.close()
    result.compared = comparator.compared
    if progress is not None:
        progress(rec.total or result.frames_total, rec.total or result.frames_total)
    return result


def _sleep_until(deadline: float) -> None:
    delay = deadline - time.monotonic()
    if delay > 0:
        time.sleep(delay)
