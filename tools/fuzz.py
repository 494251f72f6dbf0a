"""Random frames into one device of each kind: handler errors, memory and speed per kind.

    .venv/bin/python tools/fuzz.py [--frames N] [--seed S] [--kind KIND ...]

For each device kind (default: all of ``hil.cell.DEVICE_KINDS``) a device
side hosts that one device at its default node ID on a fresh in-process
channel, and N seeded random frames (default 1,000,000) are fed to its
dispatcher, as from the wire: any CAN-ID with emphasis on the device's own
function codes, any DLC 0..8 and data, SDO requests on the device's real
objects, NMT commands (mostly start, some stop / pre-operational / resets),
JR3 commands, RTR and 29-bit frames, and SYNCs (2 %) that move device time.
Printed per kind: frames, frames/s, handler errors by (node, kind),
frames the device sent, and the tracemalloc peak above the state after the
first 1,000 frames (``--no-tracemalloc`` for the speed without its
overhead). After the run each device must still answer: a CANopen device an
SDO upload of 0x1000 (after an SDO abort and NMT enter pre-operational, so
no open transfer and no NMT stopped hides it), the JR3 a get-state. Exit
status 1 if any device raised or stopped answering.

``tests/test_fuzz_frames.py`` runs the same engine with fewer frames.
"""

from __future__ import annotations

import argparse
import random
import struct
import sys
import time
import tracemalloc
from dataclasses import dataclass, field
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402

from devices.canopen.node import CanopenDevice  # noqa: E402
from hil.bus import open_bus  # noqa: E402
from hil.cell import DEVICE_KINDS, CellSpec, default_cell  # noqa: E402
from hil.clock import SteppedClock  # noqa: E402
from hil.device_side import DeviceSide  # noqa: E402
from hil.protocols import jr3_can as jr3  # noqa: E402

SDO_COMMANDS = (
    0x20,
    0x21,
    0x22,
    0x23,
    0x27,
    0x2B,
    0x2F,
    0x40,
    0x00,
    0x01,
    0x10,
    0x11,
    0x60,
    0x70,
    0x80,
    0xA0,
    0xC0,
    0xC2,
    0xC4,
    0xC6,
    0xC1,
    0xE0,
)
NMT_COMMANDS = (0x01,) * 6 + (0x02, 0x80, 0x81, 0x82)
WARM_UP_FRAMES = 1000


@dataclass
class FuzzResult:
    kind: str
    node_id: int
    frames: int
    seconds: float
    errors: dict = field(default_factory=dict)
    sent: int = 0
    peak_bytes: int | None = None
    answers: bool = False

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())


def _cell(kind: str) -> CellSpec:
    """One device of ``kind`` at its first default node ID, with the default cell's
    parameters (no world)."""
    spec = next(d for d in default_cell().devices if d.kind == kind)
    return CellSpec(f"fuzz-{kind}", devices=[spec])


def _frames(rng: random.Random, device):
    """Endless random frames (can_id, data, flags) aimed at ``device``."""
    node = device.node_id
    canopen = isinstance(device, CanopenDevice)
    keys = sorted(device.store.entries) if canopen else []
    ops = [int(op) for op in jr3.INPUT_OPS]
    rand_bytes = rng.randbytes
    while True:
        r = rng.random()
        if r < 0.02:
            yield 0x080, rand_bytes(rng.choice((0, 0, 1))), None
        elif r < 0.04:
            yield 0x000, bytes((rng.choice(NMT_COMMANDS), rng.choice((0, node)))), None
        elif r < 0.30 and canopen:
            index, sub = rng.choice(keys)
            yield (
                0x600 + node,
                struct.pack("<BHB", rng.choice(SDO_COMMANDS), index, sub) + rand_bytes(4),
                None,
            )
        elif r < 0.30:
            op = rng.choice(ops)
            if op == jr3.Op.RESET and rng.random() < 0.9:
                op = jr3.Op.GET_STATE  # resets are rarer: each starts an initialisation
            yield op | node, rand_bytes(rng.randrange(9)), None
        elif r < 0.75:
            yield (rng.randrange(16) << 7) | node, rand_bytes(rng.randrange(9)), None
        elif r < 0.78:
            yield (
                rng.randrange(0x800),
                rand_bytes(rng.randrange(9)),
                rng.choice(("rtr", "ext", "err")),
            )
        else:
            yield rng.randrange(0x800), rand_bytes(rng.randrange(9)), None


def _answers(side: DeviceSide, device) -> bool:
    """The device still answers its protocol's simplest query."""
    got: list[tuple[int, bytes]] = []
    side.dispatcher.taps.append(
        lambda t, d, can_id, data: got.append((can_id, data)) if d == "tx" else None
    )
    feed = side.dispatcher.feed
    node = device.node_id
    if isinstance(device, CanopenDevice):
        feed(
            can.Message(arbitration_id=0x600 + node, data=b"\x80" + bytes(7), is_extended_id=False)
        )  # client abort (ends a block download too)
        feed(can.Message(arbitration_id=0x000, data=bytes((0x80, node)), is_extended_id=False))
        got.clear()
        feed(
            can.Message(
                arbitration_id=0x600 + node,
                data=struct.pack("<BHB", 0x40, 0x1000, 0) + bytes(4),
                is_extended_id=False,
            )
        )
        return [(i, d[:4]) for i, d in got] == [(0x580 + node, b"\x43\x00\x10\x00")]
    got.clear()
    feed(
        can.Message(
            arbitration_id=jr3.cob_id(jr3.Op.GET_STATE, node), data=b"", is_extended_id=False
        )
    )
    return [i for i, _ in got] == [jr3.cob_id(jr3.Op.ACK, node)]


def fuzz_kind(kind: str, frames: int, seed: int = 0, measure_memory: bool = True) -> FuzzResult:
    """Feed ``frames`` random frames to one device of ``kind``; what it cost and whether it
    lives."""
    channel = f"fz{kind[:6]}{seed % 10000}"
    clock = SteppedClock(1000)
    side = _cell(kind).build_side(open_bus(f"inproc:{channel}"), clock)
    device = side.devices[0]
    sent = [0]
    side.dispatcher.taps.append(
        lambda t, d, i, data: sent.__setitem__(0, sent[0] + 1) if d == "tx" else None
    )
    side.start()
    rng = random.Random(f"{seed}:{kind}")
    source = _frames(rng, device)
    feed = side.dispatcher.feed
    Message = can.Message
    try:

        def run(n: int) -> None:
            for _ in range(n):
                can_id, data, flag = next(source)
                if flag is None:
                    feed(Message(arbitration_id=can_id, data=data, is_extended_id=False))
                else:
                    feed(
                        Message(
                            arbitration_id=can_id,
                            data=data,
                            is_extended_id=flag == "ext",
                            is_remote_frame=flag == "rtr",
                            is_error_frame=flag == "err",
                            dlc=len(data),
                        )
                    )

        warm = min(WARM_UP_FRAMES, frames)
        run(warm)
        peak = None
        if measure_memory:
            tracemalloc.start()
            base, _ = tracemalloc.get_traced_memory()
        t0 = time.perf_counter()
        run(frames - warm)
        seconds = time.perf_counter() - t0
        if measure_memory:
            _, top = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            peak = top - base
        result = FuzzResult(
            kind,
            device.node_id,
            frames - warm,
            seconds,
            dict(side.dispatcher.errors.by_source),
            sent[0],
            peak,
        )
        result.answers = _answers(side, device)
        return result
    finally:
        side.stop()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000, help="per kind (default 1e6)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--kind",
        action="append",
        choices=sorted(DEVICE_KINDS),
        help="only this kind (repeatable; default: every kind)",
    )
    parser.add_argument(
        "--no-tracemalloc",
        action="store_true",
        help="no memory measurement (its overhead off the frames/s)",
    )
    args = parser.parse_args(argv)
    if args.frames < WARM_UP_FRAMES + 1:
        parser.error(f"--frames: expected more than {WARM_UP_FRAMES}, got {args.frames}")
    ok = True
    print(
        f"{'kind':<14}{'node':>5}{'frames':>10}{'frames/s':>10}{'sent':>10}"
        f"{'peak KiB':>10}  answers  handler errors"
    )
    for kind in args.kind or list(DEVICE_KINDS):
        r = fuzz_kind(kind, args.frames, args.seed, not args.no_tracemalloc)
        errors = ", ".join(f"{k}: {n}" for (_, k), n in sorted(r.errors.items(), key=str)) or "0"
        peak = "-" if r.peak_bytes is None else f"{r.peak_bytes / 1024:.0f}"
        print(
            f"{kind:<14}{r.node_id:>5}{r.frames:>10}{r.frames / r.seconds:>10.0f}{r.sent:>10}"
            f"{peak:>10}  {'yes' if r.answers else 'NO':<8} {errors}",
            flush=True,
        )
        ok = ok and r.answers and not r.errors
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
