"""The device-side clock: the only time virtual devices read.

Time is an integer number of microseconds since the cell powered on, so that
stepped runs are exact (heartbeats every 100 ms of 1 ms cycles fire on exactly
every 100th SYNC) and deterministic (no float drift, no wall clock).

- :class:`SteppedClock`: advances by exactly one communication cycle period
  per SYNC received, and only then (the daemon calls :meth:`step`).
- :class:`RealTimeClock`: the monotonic wall clock since start;
- :class:`ReplayClock`: a real-time recording's time stamps, during replay.
"""

from __future__ import annotations

import time


class DeviceClock:
    """Read ``now_us`` (int µs); ``stepped`` tells which kind it is."""

    stepped = False

    @property
    def now_us(self) -> int:
        raise NotImplementedError

    @property
    def now_s(self) -> float:
        return self.now_us * 1e-6


class _HeldClock(DeviceClock):
    """A clock whose time only moves when told (stepped and replayed time)."""

    def __init__(self, period_us: int):
        if period_us <= 0:
            raise ValueError(f"cycle period must be positive, got {period_us} us")
        self.period_us = period_us
        self.cycle = 0
        self._now_us = 0

    @property
    def now_us(self) -> int:
        return self._now_us


class SteppedClock(_HeldClock):
    stepped = True

    def step(self) -> int:
        """One SYNC: advance by one cycle period; returns the new time."""
        self.cycle += 1
        self._now_us = self.cycle * self.period_us
        return self._now_us


class ReplayClock(_HeldClock):
    """Real-time recordings replayed: the time is set from the recording's time stamps."""

    def set(self, t_us: int) -> None:
        if t_us > self._now_us:
            self._now_us = t_us

    def step(self) -> int:
        """A replayed SYNC: count it; the time is the recording's."""
        self.cycle += 1
        return self._now_us


class RealTimeClock(DeviceClock):
    def __init__(self, period_us: int):
        self.period_us = period_us
        self.cycle = 0
        self._t0 = time.monotonic_ns()

    @property
    def now_us(self) -> int:
        return (time.monotonic_ns() - self._t0) // 1000

    def step(self) -> int:
        """One SYNC in real time: count it; the time is the wall clock's."""
        self.cycle += 1
        return self.now_us
