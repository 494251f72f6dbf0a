"""Stepped-time speed of the tentacle scenario: simulated seconds per wall second.

Prints the lean path (one in-process ``inproc`` bus, one dispatcher per side,
no threads) next to a baseline measured in the same run: the same devices
and host on python-can's ``virtual`` interface with one Bus per node (each
card on its own Bus and dispatcher thread, the naive architecture
ARCHITECTURE.md warns about). Target (issue 2): >= 5x real time at a 1 ms
cycle, >= 3x the baseline.

    python bench/bench_stepped.py [--duration S]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hil.bus import open_bus, open_network
from hil.cell import DEVICE_KINDS
from hil.clock import SteppedClock
from hil.device_side import DeviceSide
from hil.host.loop import HostLoop
from hil.host.programs.tentacle import TentacleProgram
from hil.scenario import load_scenario, run_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "tentacle.toml"


def lean(duration_s: float) -> float:
    result = run_scenario(load_scenario(SCENARIO), duration_s=duration_s)
    return result.simulated_s / result.wall_s


def bus_per_node(duration_s: float) -> float:
    """Baseline: one python-can virtual Bus (and receive thread) per node."""
    scenario = load_scenario(SCENARIO)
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
        program = TentacleProgram(scenario.program_config, network, loop, world=world)
        program.setup()
        n = round(duration_s * 1e6 / cell.cycle_us)
        t0 = time.perf_counter()
        loop.run_cycles(n, program.update)
        return n * cell.cycle_us * 1e-6 / (time.perf_counter() - t0)
    finally:
        for side in sides:
            side.stop()
        network.disconnect()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=6.0, help="simulated seconds per run")
    args = parser.parse_args()
    baseline = bus_per_node(args.duration)
    ours = lean(args.duration)
    print(f"tentacle scenario, 1 ms cycle, {args.duration:.1f} s simulated, 3 cards x 4 axes")
    print(f"  baseline (virtual bus per node) : {baseline:6.2f} x real time")
    print(f"  lean in-process path            : {ours:6.2f} x real time")
    print(f"  ratio lean / baseline           : {ours / baseline:6.2f}")


if __name__ == "__main__":
    main()
