"""Bus load of the cell's CAN bus, estimated from the frames the device side sees.

Bits per frame (classic CAN data frame, worst-case bit stuffing, after Davis,
Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis:
refuted, revisited and revised", Real-Time Systems 35, 2007)::

    bits(n) = g + 8n + 13 + floor((g + 8n - 1) / 4)

with n data bytes, g = 34 stuffable control bits for an 11-bit identifier
(SOF, ID, RTR, IDE, r0, DLC, CRC) and g = 54 for a 29-bit identifier; the 13
fixed-form bits are CRC delimiter, ACK slot and delimiter, 7-bit EOF and the
3-bit interframe space. An 8-byte standard frame is 135 bits, an empty one 55:
an upper bound, real frames stuff fewer bits. Identifiers above 0x7FF count as
extended; remote frames count as data frames of their (empty) data.

:class:`BusLoadMeter` is a frame tap (``Dispatcher.taps``: called with
``(time_us, direction, can_id, data)``, each frame on the wire exactly once)
that counts frames and bits and keeps a cumulative mark every 100 ms of
*device* time; the rate is taken over the last ~1 s of device time. In stepped
time that is the load the frames would put on a real bus at the cell's cycle
period, however fast the run goes; in real time device time is wall time.
Above 100 % the cell's traffic would not fit a real 1 Mbit/s bus at that cycle
period (three operational stepper cards with their default TPDOs at a 1 ms
SYNC, 10 frames per cycle, come out at ~127 %).
"""

from __future__ import annotations

import collections
from typing import Any

CLASSIC_BITRATE_BPS = 1_000_000
ESTIMATE = (
    "classic CAN data frames, worst-case bit stuffing (Davis et al. 2007), "
    "3-bit interframe space included"
)


def frame_bits(data_len: int, extended: bool = False) -> int:
    """Worst-case bits one classic CAN data frame occupies on the wire (incl. IFS)."""
    g = 54 if extended else 34
    payload = 8 * data_len
    return g + payload + 13 + (g + payload - 1) // 4


_BITS_STD = tuple(frame_bits(n) for n in range(65))
_BITS_EXT = tuple(frame_bits(n, True) for n in range(65))


class BusLoadMeter:
    """Frames/s, bits/s and % of a ``bitrate_bps`` bus over the last ``window_s`` of device time.

    ``clock`` (anything with ``now_us``, e.g. the device-side clock) lets the
    rate fall when the bus goes quiet; without it the rate is taken up to the
    last frame seen.
    """

    def __init__(
        self,
        bitrate_bps: int = CLASSIC_BITRATE_BPS,
        window_s: float = 1.0,
        clock=None,
        mark_us: int = 100_000,
    ):
        self.bitrate_bps = bitrate_bps
        self.window_s = window_s
        self.clock = clock
        self.frames = 0
        self.bits = 0
        self.last_us = 0
        self._mark_us = mark_us
        self._next_mark_us = -1
        self._marks: collections.deque[tuple[int, int, int]] = collections.deque(
            maxlen=max(2, round(window_s * 1e6 / mark_us) + 1)
        )

    def tap(self, time_us: int, direction: str, can_id: int, data: bytes) -> None:
        """A frame on the wire (the ``FrameTap`` signature of ``hil.dispatch``)."""
        n = len(data)
        if n > 64:
            n = 64
        self.frames += 1
        self.bits += _BITS_EXT[n] if can_id > 0x7FF else _BITS_STD[n]
        self.last_us = time_us
        if time_us >= self._next_mark_us:
            self._marks.append((time_us, self.frames, self.bits))
            self._next_mark_us = time_us + self._mark_us

    def snapshot(self) -> dict[str, Any]:
        """The load as JSON-ready numbers (see the module docstring for the estimate)."""
        now_us = self.last_us
        if self.clock is not None:
            now_us = max(now_us, int(self.clock.now_us))
        frames_per_s = bits_per_s = 0.0
        window_s = 0.0
        if self._marks:
            t0, f0, b0 = self._marks[0]
            window_s = (now_us - t0) * 1e-6
            if window_s > 0:
                frames_per_s = (self.frames - f0) / window_s
                bits_per_s = (self.bits - b0) / window_s
        return {
            "frames_per_s": round(frames_per_s, 3),
            "bits_per_s": round(bits_per_s, 1),
            "load_percent": round(100.0 * bits_per_s / self.bitrate_bps, 3),
            "bitrate_bps": self.bitrate_bps,
            "window_s": round(window_s, 6),
            "frames_total": self.frames,
            "bits_total": self.bits,
            "estimate": ESTIMATE,
        }
