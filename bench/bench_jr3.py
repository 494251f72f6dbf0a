"""JR3 model benchmarks: CPU per 1 ms cycle of the head and bridge, stepped speed of jr3_payload.

1. The JR3 model alone (``Jr3Bridge`` streaming async with a 50 Hz cut-off, no
   bus attached): process CPU per 1 ms cycle (8 head samples at 8 kHz, the DSP
   cascade, the bridge's filter; with a pair every 60 ms, every 1 ms, every 250 us)
   over many cycles, for the sample-by-sample reference (``_Jr3BridgeReference``:
   every sample one by one, as the model was first written) and the block model, and
   their ratio. The wrench source is a table look-up, so the world's cost is left
   out: asked sample by sample (a plain callable), and as a block (a source with
   ``block(times_s)``, as every shipped JR3 world offers).
2. The jr3_payload world's own wrench per 1 ms cycle: 8 scalar calls
   (``PayloadSchedule.wrench``, before) against one block of 8 instants
   (``PayloadSchedule.block``, after: the same bits), best of 3.
3. ``hil run scenarios/jr3_payload.toml`` (stepped): simulated seconds per wall
   second and CPU per cycle with the reference bridge, with the block model
   asking the world sample by sample (before), and with the block model asking
   the world for each cycle's block (after).

    python bench/bench_jr3.py [--cycles N] [--duration S]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from devices.jr3.bridge import Jr3Bridge, _Jr3BridgeReference
from hil import cell as hil_cell
from hil.clock import SteppedClock
from hil.protocols import jr3_can as jr3
from hil.scenario import load_scenario, run_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "jr3_payload.toml"
NODE = 0x20


class TableSource:
    """A wrench table indexed by the sample (64 rows, repeating): ``__call__`` per
    sample, ``block`` for a block of instants (the same rows)."""

    def __init__(self):
        table = np.random.default_rng(1).standard_normal((64, 6)) * [40, 40, 80, 4, 4, 4]
        self.rows = [row for row in table]
        self.table = np.concatenate([table, table])

    def __call__(self, t_s: float) -> np.ndarray:
        return self.rows[int(t_s * 8000.0 + 0.5) & 63]

    def block(self, times_s) -> np.ndarray:
        first = int(times_s[0] * 8000.0 + 0.5) & 63
        return self.table[first : first + len(times_s)]


def model_cpu_per_cycle_us(cls, cycles: int, period_us: int = 1000, block: bool = False) -> float:
    """Process CPU per 1 ms cycle of a bridge streaming async every ``period_us`` (best of
    3); ``block``: the source offers its block."""
    source = TableSource()
    best = float("inf")
    for _ in range(3):
        clock = SteppedClock(1000)
        bridge = cls(NODE, clock)
        bridge.wrench_source = source if block else source.__call__
        bridge.start()
        for _ in range(110):  # past the 100 ms initialisation
            clock.step()
            bridge.on_sync(None)
        bridge._on_frame(
            jr3.cob_id(jr3.Op.START_ASYNC, NODE), jr3.encode_start_async(50.0, period_us)
        )
        start = time.process_time()
        for _ in range(cycles):
            clock.step()
            bridge.on_sync(None)
        best = min(best, (time.process_time() - start) / cycles * 1e6)
    return best


def world_wrench_cpu_per_cycle_us(cycles: int, block: bool) -> float:
    """CPU per cycle of the world's wrench at a cycle's 8 sample instants, over 1 s of the
    schedule from 1.0 s on (swinging, a push at 2.0 s), best of 3."""
    from hil.worlds.jr3_payload import PayloadSchedule

    schedule = PayloadSchedule(_payload_params())
    cycle_times = [(1_000_000 + c * 1000 + np.arange(8) * 125) * 1e-6 for c in range(cycles)]
    best = float("inf")
    for _ in range(3):
        start = time.process_time()
        if block:
            for times in cycle_times:
                schedule.block(times)
        else:
            for times in cycle_times:
                for t_s in times.tolist():
                    schedule.wrench(t_s)
        best = min(best, (time.process_time() - start) / cycles * 1e6)
    return best


def _payload_params() -> dict:
    import tomllib

    from hil.worlds.jr3_payload import Jr3PayloadWorld

    world = tomllib.loads(SCENARIO.read_text())["world"]
    world.setdefault("push", [])
    return Jr3PayloadWorld.parse(SCENARIO, world)


def scenario_speed(cls, duration_s: float, world_block: bool = True) -> tuple[float, float]:
    """(simulated s per wall s, CPU us per cycle) of jr3_payload with ``cls`` as its bridge;
    ``world_block`` False: the world offers only its scalar wrench (the bridge asks it
    sample by sample, as before ``PayloadSchedule.block``)."""
    from hil.worlds.jr3_payload import Jr3PayloadWorld

    kinds = hil_cell.DEVICE_KINDS
    saved = kinds["jr3_bridge"]
    saved_init = Jr3PayloadWorld.__init__

    def scalar_only(world, devices, params, seed=0):
        saved_init(world, devices, params, seed)
        world.bridge.wrench_source = world.schedule.wrench  # a bound method: no block

    kinds["jr3_bridge"] = cls
    if not world_block:
        Jr3PayloadWorld.__init__ = scalar_only
    try:
        start = time.process_time()
        result = run_scenario(load_scenario(SCENARIO), duration_s=duration_s)
        cpu = time.process_time() - start
    finally:
        kinds["jr3_bridge"] = saved
        Jr3PayloadWorld.__init__ = saved_init
    return result.simulated_s / result.wall_s, cpu / (duration_s * 1000.0) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2000)
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    print(
        f"JR3 model, CPU per 1 ms cycle, {args.cycles} cycles, best of 3 "
        "(reference = sample by sample):"
    )
    for label, period in (
        ("head 8 kHz + DSP cascade + bridge filter", 60_000),
        ("the same + a pair every 1 ms (async 1 kHz)", 1000),
        ("the same + a pair every 250 us (async 4 kHz)", 250),
    ):
        reference = model_cpu_per_cycle_us(_Jr3BridgeReference, args.cycles, period)
        block = model_cpu_per_cycle_us(Jr3Bridge, args.cycles, period)
        blocked = model_cpu_per_cycle_us(Jr3Bridge, args.cycles, period, block=True)
        print(f"  {label}:")
        print(
            f"    reference {reference:7.1f} us, block model {block:6.1f} us "
            f"({reference / block:.1f}x less); source as a block {blocked:6.1f} us"
        )
    scalar = world_wrench_cpu_per_cycle_us(args.cycles, block=False)
    block = world_wrench_cpu_per_cycle_us(args.cycles, block=True)
    print(
        f"jr3_payload world's wrench per 1 ms cycle (8 instants), {args.cycles} cycles, best of 3:"
    )
    print(
        f"  before: 8 x PayloadSchedule.wrench {scalar:6.1f} us; after: PayloadSchedule.block "
        f"{block:5.1f} us ({scalar / block:.1f}x less, the same bits)"
    )
    print(f"jr3_payload, {args.duration:g} s simulated, stepped:")
    runs = (
        ("reference bridge", _Jr3BridgeReference, False),
        ("block model, world sample by sample (before)", Jr3Bridge, False),
        ("block model, world block (after)", Jr3Bridge, True),
    )
    speeds = []
    for label, cls, world_block in runs:
        factor, cpu = scenario_speed(cls, args.duration, world_block)
        speeds.append(factor)
        print(
            f"  {label:46s} {factor:6.2f}x real time ({1000.0 / factor:5.1f} us wall per "
            f"cycle), {cpu:6.1f} us CPU per cycle incl. set-up"
        )
    print(
        f"  after / before: {speeds[2] / speeds[1]:.2f}x real time "
        f"(after / reference bridge: {speeds[2] / speeds[0]:.2f}x)"
    )


if __name__ == "__main__":
    main()
