"""The device-side clock: the only time virtual devices read.

Time is an integer number of microseconds since the cell powered on, so that
stepped runs are exact (heartbeats every 100 ms of 1 ms cycles fire on exactly
every 100th SYNC) and deterministic (no float drift, no wall clock).

- :class:`SteppedClock`: advances by exactly one communication cycle period
  per SYNC received, and only then (the daemon calls :meth:`step`).
- :class:`RealTimeClock`: the monotonic wall clock since the devices powered on
  (:meth:`DeviceClock.start`, called by the device side right before the
  boot-up frames): t = 0 is device boot, not process start, so the devices
  built before it (at t = 0) have no start-up time to catch up on;
- :class:`ReplayClock`: a real-time recording's time stamps, during replay.

:class:`Ticker` is the real-time device side's tick grid: it measures each
tick's lateness and counts overruns, so a loaded machine shows up as numbers
(``hil up`` prints them when it stops) instead of silently slower devices.

Decided (real-time accounting): the ticker also measures each tick's CPU (the ticker
thread's CPU time from the previous tick's :meth:`Ticker.end` to this one's: the tick's
work and the sleep and wake-up before it) and accounts the SYNCs
the real-time device side handles (:meth:`Ticker.sync_handled`: a SYNC whose handling,
devices, world and observers, ends more than one cycle period after it began has overrun).
:meth:`Ticker.counts` is the account as flat integers: ``hil up`` and ``hil run --realtime``
print it when they stop, ``hil status`` shows it (the ``timing`` object), the recording's
``hil.recording.end`` record keeps it (``timing.<name>`` fields) and telemetry publishes
``hil/<cell>/device_side/overruns``. :meth:`Ticker.overrun_warning` is the one-line warning
printed on stderr at stop when more than :data:`OVERRUN_WARN_FRACTION` (0.1 %) of the
ticks and SYNCs overran.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

#: more overruns than this fraction of the ticks and SYNCs handled: a warning at stop
OVERRUN_WARN_FRACTION = 0.001


class DeviceClock:
    """Read ``now_us`` (int µs); ``stepped`` tells which kind it is."""

    stepped = False

    def start(self) -> None:
        """The devices power on now (held clocks: already at their power-on time)."""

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
    """The wall clock since :meth:`start`; 0 before it (the cell is not powered on yet)."""

    def __init__(self, period_us: int):
        self.period_us = period_us
        self.cycle = 0
        self._t0: int | None = None

    def start(self) -> None:
        if self._t0 is None:
            self._t0 = time.monotonic_ns()

    @property
    def now_us(self) -> int:
        if self._t0 is None:
            return 0
        return (time.monotonic_ns() - self._t0) // 1000

    def step(self) -> int:
        """One SYNC in real time: count it; the time is the wall clock's."""
        self.cycle += 1
        return self.now_us


class Wake:
    """A flag one thread sleeps on and others set: :class:`threading.Event`'s ``set``,
    ``clear``, ``is_set`` and ``wait``, on one bare lock (held while the flag is clear).

    Why not an Event: its ``wait`` builds a Condition waiter (a new lock, two acquires
    and releases, a deque) per call; an idle real-time cell sleeps about 110 times a
    second, and each wake-up after a 10 ms sleep runs that code with cold caches (and
    inside user-mode-linux a lock's acquire and release measured 50 us). Here a sleep is
    one timed acquire. ``set`` and ``clear`` take a small mutex (setters in several
    threads); ``wait`` is for one thread (the ticker)."""

    def __init__(self):
        self._flag = False
        self._lock = threading.Lock()
        self._lock.acquire()  # held while the flag is clear: a wait blocks on it
        self._mutex = threading.Lock()

    def is_set(self) -> bool:
        return self._flag

    def set(self) -> None:
        with self._mutex:
            if not self._flag:
                self._flag = True
                self._lock.release()

    def clear(self) -> None:
        if not self._flag:  # the ticker clears every tick; mostly nothing was set
            return
        with self._mutex:
            if self._flag:
                self._flag = False
                self._lock.acquire(False)  # free unless a wait already took it back

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until set (True) or ``timeout`` seconds passed (False)."""
        if self._flag:
            return True
        if self._lock.acquire(True, -1 if timeout is None else max(timeout, 0.0)):
            return True  # set meanwhile: the lock is held again, the flag stays set
        return self._flag


class Ticker:
    """Real-time ticks on a fixed grid: tick k is due at k * ``period_us`` of device time.

    Each tick is measured twice: when its work begins (:meth:`begin`, under the device
    lock) and when it ends (:meth:`end`); every frame a tick sends goes out between the
    due time of its slot and its end, so ``max_finish_late_us`` (measured from that due
    time, also when the tick covers later slots) bounds how late the device side's timers
    and streams were on the bus. A tick that ends after the next tick was due has overrun
    (``overruns``): the next tick is the next grid slot, or, when :meth:`end` is told the
    earliest time any device has work (``next_due_us``), the grid slot at or after it (at
    most :attr:`MAX_IDLE_US` on), so an idle cell's 100 ms heartbeat tick that takes 1 ms
    has not overrun when nothing was due before 10 ms later; what it sent late shows in
    ``max_finish_late_us``. A tick that begins a whole period or more late covers the
    slots it missed (``skipped``): they run as one tick, because devices advance to the
    clock's time (timers and physics catch up; nothing they owe the bus is dropped here),
    and the next tick is due on the grid after that, so a late tick causes no burst.
    Between ticks the ticker sleeps at least ``MIN_IDLE_S``, so that a side whose ticks
    take longer than a period still lets frames in (the receive thread needs the GIL and
    the device lock too); an idle sleep that ran to its slot is that sleep (one wake-up a
    tick, not two).

    Idle slots: when no device has work before a later time (``wait(until_us=...)``, the
    device side's earliest due time), the ticker sleeps through the slots before it, up
    to the grid slot at or after that time but at most :attr:`MAX_IDLE_US` ahead, and
    wakes early when ``wake`` is set (a frame arrived), for the next grid slot after the
    wake-up. Slots slept through are counted in ``idle`` only: they are neither
    ``skipped`` (work that ran late) nor overruns, and the tick that follows is measured
    against its own slot, so lateness and overruns keep meaning "work that was due ran
    late". ``ticks`` counts ticks that ran; ``ticks + idle + skipped`` is the number of
    slots since the start.
    """

    MIN_IDLE_S = 0.0002
    MAX_IDLE_US = 100_000  # the longest idle sleep (the ticker looks again at least this often)

    def __init__(
        self, clock: DeviceClock, period_us: int, cpu_ns: Callable[[], int] = time.thread_time_ns
    ):
        if period_us <= 0:
            raise ValueError(f"tick period must be positive, got {period_us} us")
        self.clock = clock
        self.period_us = period_us
        #: the CPU time source of a tick (the calling thread's; tests set their own)
        self.cpu_ns = cpu_ns
        self.ticks = 0
        self.overruns = 0  # ticks that ended after the next tick was due
        self.skipped = 0  # tick slots that began after the next one was due (run as one)
        self.idle = 0  # tick slots slept through: no device had work in them (not late)
        self.max_late_us = 0  # latest begin after the due time
        self.total_late_us = 0
        self.max_finish_late_us = 0  # latest end after the due time
        #: CPU of all ticks: the ticker thread's, each tick's from the previous tick's end
        #: to its own (its work, and the sleep and wake-up before it: one CPU clock read a
        #: tick, and the ticker thread's whole cost)
        self.cpu_us = 0
        self.max_cpu_us = 0
        #: SYNCs handled in real time (:meth:`sync_handled`), their overruns, the longest
        self.syncs = 0
        self.sync_overruns = 0
        self.max_sync_us = 0
        self.sync_period_us = period_us  # set to the cell's cycle by the device side
        #: frames a transport read and handed over with their read time (the local bus
        #: server's clients' frames: :meth:`frame_arrived`), those handled more than a
        #: cycle after they were read, the longest from read to handled, and the most
        #: bytes a client socket still held unread after a read (the kernel's queue)
        self.rx_frames = 0
        self.rx_late = 0
        self.max_rx_wait_us = 0
        self.max_rx_queued_bytes = 0
        self._rx_lock = threading.Lock()  # the transports' reader threads count here
        self._arrival = threading.local()  # this thread's frame being handled: its read time
        self._due_us = period_us
        self._slot_due_us = 0  # the due time of the running tick's first slot
        self._running_due_us = 0  # the last slot the running tick covers
        self._cpu0_ns: int | None = None  # the ticker thread's CPU when the last tick ended

    def wait(
        self,
        stop: threading.Event,
        until_us: int | None = None,
        wake: threading.Event | None = None,
    ) -> bool:
        """Sleep until the next tick is due; False when ``stop`` is set.

        With ``until_us`` later than the next slot, the slots before it are idle: sleep to
        the grid slot at or after ``until_us`` (at most :attr:`MAX_IDLE_US` from now), or,
        when ``wake`` is set meanwhile, to the next grid slot after the wake-up (``stop``
        must set ``wake`` too, or a stop waits out the idle sleep)."""
        period = self.period_us
        slept = False  # an idle sleep ran to its end (not woken by a frame)
        if until_us is not None and until_us > self._due_us:
            now = self.clock.now_us
            target = min(-(-until_us // period), -(-(now + self.MAX_IDLE_US) // period))
            target *= period
            if target > self._due_us:
                delay_s = (target - now) * 1e-6
                woke = wake.wait(delay_s) if wake is not None else stop.wait(delay_s)
                if stop.is_set():
                    return False
                if woke:
                    target = max(self._due_us, -(-self.clock.now_us // period) * period)
                slept = not woke
                self.idle += (target - self._due_us) // period
                self._due_us = target
        delay_s = (self._due_us - self.clock.now_us) * 1e-6
        if slept and delay_s <= 0.0:
            return True  # the idle sleep reached the slot: no second, minimum sleep
        # to the slot (at most a period or so; frames do not end it): a plain sleep, which
        # costs less than an Event's wait, and ``stop`` is looked at when it ends
        time.sleep(max(delay_s, self.MIN_IDLE_S))
        return not stop.is_set()

    def begin(self) -> int:
        """A tick's work begins: account its lateness; returns the clock's time."""
        now = self.clock.now_us
        late = max(now - self._due_us, 0)
        missed = late // self.period_us
        self.ticks += 1
        self.total_late_us += late
        self.max_late_us = max(self.max_late_us, late)
        self.skipped += missed
        self._slot_due_us = self._due_us
        self._running_due_us = self._due_us + missed * self.period_us
        self._due_us = self._running_due_us + self.period_us
        if self._cpu0_ns is None:  # the first tick: its CPU counts from here
            self._cpu0_ns = self.cpu_ns()
        return now

    def end(self, next_due_us: int | None = None) -> None:
        """The tick's work is done (its frames are sent). ``next_due_us``: the earliest
        time any device has work now (None: every slot); the tick overran when it ended
        after the tick that work is due at (see the class)."""
        cpu_ns = self.cpu_ns()
        cpu = max(cpu_ns - self._cpu0_ns, 0) // 1000
        self._cpu0_ns = cpu_ns
        self.cpu_us += cpu
        if cpu > self.max_cpu_us:
            self.max_cpu_us = cpu
        now = self.clock.now_us
        late = now - self._slot_due_us  # >= 0 but for a tick begun a microsecond early
        if late > self.max_finish_late_us:
            self.max_finish_late_us = late
        next_slot = self._due_us
        if next_due_us is not None and next_due_us > next_slot:
            period = self.period_us
            cap = self._running_due_us + self.MAX_IDLE_US
            next_slot = -(-min(next_due_us, cap) // period) * period
        if now > next_slot:
            self.overruns += 1

    def frame_arrived(self, read_us: int, queued_bytes: int = 0) -> None:
        """The calling thread is about to hand the device side a frame it read off its
        transport at ``read_us`` (device time), when ``queued_bytes`` more were waiting
        unread; :meth:`frame_handled` when the side is done with it. A SYNC handled
        meanwhile counts from ``read_us`` (:meth:`arrival_us`), so a SYNC that waited
        behind a backlog overruns although its own handling was short."""
        self._arrival.us = read_us
        if queued_bytes > self.max_rx_queued_bytes:
            self.max_rx_queued_bytes = queued_bytes

    def arrival_us(self) -> int | None:
        """The read time of the frame this thread is handing over (None: not told)."""
        return getattr(self._arrival, "us", None)

    def frame_handled(self) -> None:
        """The frame of :meth:`frame_arrived` is handled: account its wait since read."""
        read_us = self._arrival.us
        self._arrival.us = None
        took = self.clock.now_us - read_us
        with self._rx_lock:
            self.rx_frames += 1
            if took > self.max_rx_wait_us:
                self.max_rx_wait_us = took
            if took > self.sync_period_us:
                self.rx_late += 1

    def sync_handled(self, began_us: int, ended_us: int) -> None:
        """A SYNC was handled from ``began_us`` (its arrival, when the transport told it:
        :meth:`arrival_us`) to ``ended_us`` (device time): it overran when that took
        longer than :attr:`sync_period_us` (the next SYNC was due)."""
        took = max(ended_us - began_us, 0)
        self.syncs += 1
        if took > self.max_sync_us:
            self.max_sync_us = took
        if took > self.sync_period_us:
            self.sync_overruns += 1

    @property
    def slots(self) -> int:
        """Tick slots since the start, from the grid (``ticks + idle + skipped``)."""
        return self._due_us // self.period_us - 1

    def counts(self) -> dict[str, int]:
        """The account as flat integers (status, recording metadata, run summaries)."""
        return {
            "period_us": self.period_us,
            "slots": self.slots,
            "ticks": self.ticks,
            "idle": self.idle,
            "skipped": self.skipped,
            "overruns": self.overruns,
            "max_late_us": self.max_late_us,
            "mean_late_us": self.total_late_us // self.ticks if self.ticks else 0,
            "max_finish_late_us": self.max_finish_late_us,
            "cpu_us": self.cpu_us,
            "max_cpu_us": self.max_cpu_us,
            "syncs": self.syncs,
            "sync_overruns": self.sync_overruns,
            "max_sync_us": self.max_sync_us,
            "rx_frames": self.rx_frames,
            "rx_late": self.rx_late,
            "max_rx_wait_us": self.max_rx_wait_us,
            "max_rx_queued_bytes": self.max_rx_queued_bytes,
        }

    def overrun_warning(self) -> str | None:
        """One line when more than 0.1 % of the ticks and SYNCs handled overran, or of the
        frames read off the bus were handled more than a cycle after they were read, else
        None."""
        handled = self.ticks + self.syncs
        overran = self.overruns + self.sync_overruns
        parts = []
        if handled and overran > OVERRUN_WARN_FRACTION * handled:
            parts.append(
                f"{overran} of {handled} real-time cycles overran "
                f"({100 * overran / handled:.2f} % > {100 * OVERRUN_WARN_FRACTION:g} %: "
                f"{self.overruns} ticks of {self.period_us} us, {self.sync_overruns} SYNCs "
                f"of {self.sync_period_us} us)"
            )
        if self.rx_frames and self.rx_late > OVERRUN_WARN_FRACTION * self.rx_frames:
            parts.append(
                f"{self.rx_late} of {self.rx_frames} frames from the bus were handled more "
                f"than a cycle after they were read (longest {self.max_rx_wait_us} us: a "
                "backlog)"
            )
        if not parts:
            return None
        return (
            "warning: "
            + "; ".join(parts)
            + "; the machine is too loaded for this cell in real time"
        )

    def summary(self) -> str:
        """One line for logs (``hil up`` prints it when it stops; tests parse it)."""
        mean_us = self.total_late_us / self.ticks if self.ticks else 0.0
        return (
            f"{self.ticks} ticks of {self.period_us} us, {self.overruns} overruns, "
            f"{self.skipped} skipped, {self.idle} idle, lateness max {self.max_late_us} us "
            f"(mean {mean_us:.0f} us), finished at most {self.max_finish_late_us} us late, "
            f"CPU {self.cpu_us} us (max {self.max_cpu_us} us a tick); {self.syncs} SYNCs, "
            f"{self.sync_overruns} overruns, longest {self.max_sync_us} us" + self._rx_summary()
        )

    def _rx_summary(self) -> str:
        if not (self.rx_frames or self.max_rx_queued_bytes):
            return ""
        return (
            f"; {self.rx_frames} frames read off the bus, {self.rx_late} handled more than "
            f"a cycle after they were read (longest {self.max_rx_wait_us} us), at most "
            f"{self.max_rx_queued_bytes} bytes left unread"
        )
