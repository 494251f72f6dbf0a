"""Stepped-time cost of the tentacle scenarios, against baselines measured in the same run.

Three comparisons, each interleaved (old, new, new, old, ...) and reported as medians with
the load average, since the machines are shared and noisy:

    python bench/bench_stepped.py [--duration S] [--repeats N]

the stepper cards' firmware: each scenario in-process with ``ReferenceStepperCard`` (every
axis advanced and sampled in full every step, the form before axes at rest were skipped)
against ``StepperCard``; everything else the same. CPU per cycle of the whole run and of
the cards' ``step`` and ``on_sync_latched`` alone.

    python bench/bench_stepped.py --against REV [--duration S] [--repeats N]

the whole tree at git revision REV (``git archive`` into a temporary directory, each run
in its own process) against this tree: everything that changed since REV (firmware,
plants, world, programs and whatever else), e.g. ``--against f8d5d16``, the last commit
before the stepper cards' rest path.

    python bench/bench_stepped.py --bus-per-node [--duration S]

issue 2's architecture check: the lean path (one in-process bus, one dispatcher per
side, no threads) against python-can's ``virtual`` interface with one Bus per node
(each card on its own Bus and dispatcher thread, the naive architecture ARCHITECTURE.md
warns about); target >= 3x.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from benchlib import export_revision

# As the `hil` command does (hil/cli.py), before numpy loads: single-threaded BLAS.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("tentacle", "tentacle_visual_servo")

#: one run in a subprocess of a tree: process CPU and wall of the cycles (run_scenario's)
RUN_ONE = """
import json, sys
from hil.scenario import load_scenario, run_scenario
r = run_scenario(load_scenario(sys.argv[1]), duration_s=float(sys.argv[2]))
print(json.dumps({"cpu_s": r.cpu_s, "wall_s": r.wall_s, "cycles": r.cycles,
                  "simulated_s": r.simulated_s}))
"""


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def scenario_path(name: str, root: Path = ROOT) -> Path:
    return root / "scenarios" / f"{name}.toml"


def summary(label: str, per_cycle_us: list[float], cycle_us: int) -> str:
    med = statistics.median(per_cycle_us)
    return (
        f"  {label:34s} {med:7.1f} us per cycle (median of {len(per_cycle_us)}; "
        f"{min(per_cycle_us):.1f}..{max(per_cycle_us):.1f}), {cycle_us / med:5.1f}x real time"
    )


def ratio_line(old: list[float], new: list[float]) -> str:
    ratios = [o / n for o, n in zip(old, new)]
    return (
        f"  ratio old / new: {statistics.median(ratios):.2f} (median of the pairs; "
        f"{min(ratios):.2f}..{max(ratios):.2f})"
    )


# --- firmware: reference card against the card, in-process ----------------------------------


def firmware_run(name: str, duration_s: float, card_class) -> tuple[float, float, int]:
    """One in-process run with ``card_class`` as the stepper card kind: (CPU us per cycle of
    the run, of the cards' step and on_sync_latched, the cycle)."""
    from hil import cell as cell_module
    from hil.scenario import load_scenario, run_scenario

    kinds = cell_module.DEVICE_KINDS
    original = kinds["stepper_card"]
    spent = [0]

    def timed(method):
        def run(self, *args):
            t0 = time.thread_time_ns()
            try:
                return method(self, *args)
            finally:
                spent[0] += time.thread_time_ns() - t0

        return run

    timed_class = type(
        card_class.__name__,
        (card_class,),
        {
            "step": timed(card_class.step),
            "on_sync_latched": timed(card_class.on_sync_latched),
        },
    )
    kinds["stepper_card"] = timed_class
    try:
        scenario = load_scenario(scenario_path(name))
        result = run_scenario(scenario, duration_s=min(duration_s, scenario.duration_s))
    finally:
        kinds["stepper_card"] = original
    cycles = result.cycles
    return result.cpu_s * 1e6 / cycles, spent[0] / 1e3 / cycles, scenario.cell.cycle_us


def firmware(duration_s: float, repeats: int) -> None:
    from devices.stepper.card import ReferenceStepperCard, StepperCard

    print(f"stepper cards' firmware, {duration_s:g} s simulated per run, load {load()}")
    for name in SCENARIOS:
        runs = {"reference": ([], []), "fast": ([], [])}
        cycle_us = 0
        for r in range(repeats):
            order = (("reference", ReferenceStepperCard), ("fast", StepperCard))
            for label, cls in order if r % 2 == 0 else order[::-1]:
                total, cards, cycle_us = firmware_run(name, duration_s, cls)
                runs[label][0].append(total)
                runs[label][1].append(cards)
        print(f"{name} ({cycle_us} us cycle, 3 cards x 4 axes):")
        for label in runs:
            print(summary(f"{label} card, whole run", runs[label][0], cycle_us))
        for label in runs:
            cards = runs[label][1]
            print(f"  {label + ' card, the 3 cards alone':34s} {statistics.median(cards):7.1f} us")
        print("  whole run:", ratio_line(*(runs[k][0] for k in runs)).strip())
        print("  the cards:", ratio_line(*(runs[k][1] for k in runs)).strip())
    print(f"load at the end {load()}")


# --- the whole tree at a revision against this one ----------------------------------------------


def tree_run(root: Path, name: str, duration_s: float) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run(
        [sys.executable, "-c", RUN_ONE, str(scenario_path(name, root)), str(duration_s)],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def against(revision: str, duration_s: float, repeats: int) -> None:
    with tempfile.TemporaryDirectory(prefix="bench_stepped_") as tmp:
        old_root = export_revision(revision, tmp)
        print(
            f"the tree at {revision} (old) against this tree (new), {duration_s:g} s simulated "
            f"per run, each run its own process, load {load()}"
        )
        for name in SCENARIOS:
            per_cycle = {"old": [], "new": []}
            cycle_us = 0
            for r in range(repeats):
                order = (("old", old_root), ("new", ROOT))
                for label, root in order if r % 2 == 0 else order[::-1]:
                    run = tree_run(root, name, duration_s)
                    per_cycle[label].append(run["cpu_s"] * 1e6 / run["cycles"])
                    cycle_us = round(run["simulated_s"] * 1e6 / run["cycles"])
            print(f"{name} ({cycle_us} us cycle):")
            for label, values in per_cycle.items():
                print(summary(f"{label} tree", values, cycle_us))
            print(ratio_line(per_cycle["old"], per_cycle["new"]))
        print(f"load at the end {load()}")


# --- issue 2: one bus per node ------------------------------------------------------------------


def lean(duration_s: float) -> float:
    from hil.scenario import load_scenario, run_scenario

    result = run_scenario(load_scenario(scenario_path("tentacle")), duration_s=duration_s)
    return result.simulated_s / result.wall_s


def bus_per_node(duration_s: float) -> float:
    """Baseline: one python-can virtual Bus (and receive thread) per node."""
    from hil.bus import open_bus, open_network
    from hil.cell import DEVICE_KINDS
    from hil.clock import SteppedClock
    from hil.device_side import DeviceSide
    from hil.host.loop import HostLoop
    from hil.host.programs.tentacle import TentacleProgram
    from hil.scenario import load_scenario

    scenario = load_scenario(scenario_path("tentacle"))
    cell = scenario.cell
    channel = "naive"
    clocks = [SteppedClock(cell.cycle_us) for _ in cell.devices]
    devices = [
        DEVICE_KINDS[spec.kind](spec.node_id, clock, **spec.params)
        for spec, clock in zip(cell.devices, clocks)
    ]
    world = cell.build_world(devices, scenario.seed)
    sides = [
        DeviceSide(
            open_bus(f"virtual:{channel}"),
            clock,
            [device],
            world if i == len(devices) - 1 else None,
        )
        for i, (device, clock) in enumerate(zip(devices, clocks))
    ]
    network = open_network(f"virtual:{channel}")
    try:
        for side in sides:
            side.start()
        loop = HostLoop(network, cell.cycle_us, stepped=True)
        program = TentacleProgram(scenario.program_config, network, loop)
        program.setup()
        n = round(duration_s * 1e6 / cell.cycle_us)
        t0 = time.perf_counter()
        loop.run_cycles(n, program.update)
        return n * cell.cycle_us * 1e-6 / (time.perf_counter() - t0)
    finally:
        for side in sides:
            side.stop()
        network.disconnect()


def architecture(duration_s: float) -> None:
    baseline = bus_per_node(duration_s)
    ours = lean(duration_s)
    print(f"tentacle scenario, 2 ms cycle, {duration_s:.1f} s simulated, 3 cards x 4 axes")
    print(f"  baseline (virtual bus per node) : {baseline:6.2f} x real time (wall)")
    print(f"  lean in-process path            : {ours:6.2f} x real time (wall)")
    print(f"  ratio lean / baseline           : {ours / baseline:6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=5, help="runs of each form (default 5)")
    how = parser.add_mutually_exclusive_group()
    how.add_argument("--against", metavar="REV", help="compare with the tree at git revision REV")
    how.add_argument(
        "--bus-per-node", action="store_true", help="issue 2: lean path vs a virtual bus per node"
    )
    args = parser.parse_args()
    if args.bus_per_node:
        architecture(args.duration)
    elif args.against:
        against(args.against, args.duration, args.repeats)
    else:
        firmware(args.duration, args.repeats)


if __name__ == "__main__":
    main()
