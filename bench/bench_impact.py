"""impact_study benchmarks (issue 14): the JR3 host receive path, and the scenarios' cycles.

1. The host's JR3 receive path per force/moment pair: the two data frames sent on the
   in-process bus (``InprocBus.send_frame``, as the device side's dispatcher sends) to
   a host network (``hil.bus.open_network``) with a JR3 driver, and one ``read()`` plus
   ``take_samples()`` per four pairs (what ``impact_study`` does each 1 ms cycle with the
   bridge streaming every 250 us). Old form (``drivers.jr3._Jr3DriverReference``:
   canopen's subscriptions, each pair decoded as it arrives) against new form
   (``Jr3Driver``: raw frames on the bus listener, one batch decode per read),
   interleaved rounds, medians of process CPU.
2. ``--against REV``: ``impact_study`` and ``impact_study_flip`` (stepped, the first
   ``--duration`` s) CPU per cycle in the tree of git revision REV (``git archive``)
   against this tree, one process per run, interleaved, medians.

    python bench/bench_impact.py [--pairs N] [--rounds R] [--against REV] [--duration S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from benchlib import export_revision, tree_cycle_us

from drivers.jr3 import Jr3Driver, _Jr3DriverReference
from hil.bus import open_bus, open_network
from hil.protocols import jr3_can as jr3

ROOT = Path(__file__).resolve().parents[1]
NODE = 0x20
SCENARIOS = ("impact_study", "impact_study_flip")


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _receive_path(cls, channel: str, pairs: int):
    """A sender bus and a host network with one driver of ``cls``; returns a function that
    sends ``pairs`` pairs (four per read, as one impact_study cycle) and takes them."""
    device = open_bus(f"inproc:{channel}")
    network = open_network(f"inproc:{channel}")
    driver = cls(network, NODE)
    driver.full_scale[:] = [200.0, 200.0, 400.0, 20.0, 20.0, 20.0]
    forces_id = jr3.cob_id(jr3.Op.FORCES, NODE)
    moments_id = jr3.cob_id(jr3.Op.MOMENTS, NODE)
    frames = [
        (
            jr3.encode_data((k % 7 - 3, 2 * k % 11, 300 + k % 5), k),
            jr3.encode_data((-(k % 3), k % 4, 1 - k % 2), k),
        )
        for k in range(256)
    ]
    send = device.send_frame

    def run() -> int:
        taken = 0
        for k in range(pairs):
            forces, moments = frames[k & 255]
            send(forces_id, forces)
            send(moments_id, moments)
            if k & 3 == 3:
                driver.read()
                taken += len(driver.take_samples())
        return taken

    def close() -> None:
        network.disconnect()
        device.shutdown()

    return run, close


def receive_costs(pairs: int, rounds: int) -> None:
    forms = {"reference": _Jr3DriverReference, "fast": Jr3Driver}
    paths = {name: _receive_path(cls, f"bimp-{name[:4]}", pairs) for name, cls in forms.items()}
    us = {name: [] for name in forms}
    try:
        for _ in range(rounds):  # interleaved: a busy neighbour slows both alike
            for name, (run, _close) in paths.items():
                start = time.process_time()
                taken = run()
                us[name].append((time.process_time() - start) / pairs * 1e6)
                assert taken == pairs, (name, taken)
    finally:
        for _run, close in paths.values():
            close()
    ref, fast = statistics.median(us["reference"]), statistics.median(us["fast"])
    print(
        f"JR3 host receive path, per force/moment pair ({pairs} pairs x {rounds} interleaved "
        f"rounds, median, process CPU; load {_load()}):"
    )
    print(
        f"  canopen notify + decode per pair (reference) {ref:6.2f} us   "
        f"bus listener + batch decode {fast:6.2f} us   ({ref / fast:.2f}x)"
    )


def against_revision(revision: str, duration_s: float, rounds: int) -> None:
    with tempfile.TemporaryDirectory(prefix="bench_impact_") as tmp:
        old = export_revision(revision, tmp)
        print(
            f"impact scenarios, {duration_s:g} s (the whole run if shorter), CPU per cycle: "
            f"the tree of {revision} against this one ({rounds} interleaved rounds, median, "
            "one process per run):"
        )
        for name in SCENARIOS:
            runs = {"old": [], "new": []}
            for _ in range(rounds):
                runs["old"].append(tree_cycle_us(old, name, duration_s))
                runs["new"].append(tree_cycle_us(ROOT, name, duration_s))
            before, after = statistics.median(runs["old"]), statistics.median(runs["new"])
            print(
                f"  {name:18s} {revision} {before:6.0f} us ({1e3 / before:5.2f}x real time)   "
                f"this tree {after:6.0f} us ({1e3 / after:5.2f}x)   {before / after:.2f}x"
            )
        print(f"  (load {_load()})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    parser.add_argument("--against", metavar="REV", help="also run the scenarios in REV's tree")
    parser.add_argument("--duration", type=float, default=2.0, help="simulated s per run")
    args = parser.parse_args()
    receive_costs(args.pairs, args.rounds)
    if args.against:
        against_revision(args.against, args.duration, args.rounds)


if __name__ == "__main__":
    main()
