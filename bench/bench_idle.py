"""Idle ``hil up`` of the default cell: CPU share of a core while no host talks, and the
time from process start to the "ready" line, each against a baseline run in the same
invocation.

    python bench/bench_idle.py [--seconds S] [--simulated] [--baseline REV [--repeat N]]

Runs ``hil up --realtime`` in a subprocess on a private local bus port and reads the
process's CPU from /proc/<pid>/stat over S seconds after "ready". Three runs:

    default       as shipped (idle devices sleep, single-threaded BLAS);
    blas threads  OPENBLAS_NUM_THREADS/OMP_NUM_THREADS set to the core count (OpenBLAS's
                  default pool: its idle workers spin after each call);
    every tick    HIL_IDLE_TICK_ALL=1: the device side advances every device every 1 ms
                  (the behaviour before idle devices), the baseline.

With ``--baseline REV`` (e.g. ``main``): the tree at that git revision is exported to a
temporary directory and its ``hil up`` runs interleaved with this tree's, ``--repeat``
times each (default 5), printing each one's median CPU share, ready time and wake-ups a
second (voluntary context switches of all the daemon's threads), their ratios, and the
load average before and after: the comparison for a change to the idle path measured in
the same run.

With ``--simulated``: the same idle cell in-process on a clock that jumps from tick to
tick (the ticker's grid and due times, no sleeping, no process around it), so the CPU
per simulated second is split by device and does not depend on how loaded the machine
is while it sleeps; baselines: heartbeats sent by the device's full advance
(``heartbeat_fast`` off), and every device every tick (HIL_IDLE_TICK_ALL's behaviour).
The ready line of ``--baseline`` also gives the process's CPU seconds at "ready": on a
loaded machine the wall time to ready mostly measures the load.

Target (issue items 2 and 6): idle default cell <= 2 % of a core; ready <= 1 s.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _wakeups(pid: int) -> int:
    """Voluntary context switches of all the process's threads so far (one per sleep)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            status = (task / "status").read_text()
        except OSError:
            continue  # a thread that ended meanwhile
        total += int(status.split("\nvoluntary_ctxt_switches:")[1].split()[0])
    return total


def run(
    seconds: float, env_extra: dict, port: int, tree: Path = ROOT, counts: dict | None = None
) -> tuple[float, float, str]:
    """``hil up`` of the code in ``tree``: (% of a core after ready, ready s, ticker line);
    ``counts`` gets ``wakeups_per_s`` and ``ready_cpu_s`` (the process's CPU at "ready")."""
    env = dict(os.environ, **env_extra)
    env["PYTHONPATH"] = str(tree)
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "up", "--bus", f"local:idlebench@{port}"],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tree,
    )
    tck = os.sysconf("SC_CLK_TCK")

    def cpu() -> float:
        fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / tck

    for line in proc.stdout:
        if line.startswith("ready"):
            break
    ready_s = time.monotonic() - t0
    ready_cpu_s = cpu()  # what start-up cost, less dependent on the machine's load
    c0, w0, s0 = ready_cpu_s, time.monotonic(), _wakeups(proc.pid)
    time.sleep(seconds)
    c1, w1, s1 = cpu(), time.monotonic(), _wakeups(proc.pid)
    if counts is not None:
        counts["wakeups_per_s"] = (s1 - s0) / (w1 - w0)
        counts["ready_cpu_s"] = ready_cpu_s
    proc.terminate()
    out = proc.communicate(timeout=30)[0]
    ticker = next((line for line in out.splitlines() if "real-time ticker" in line), "")
    return 100 * (c1 - c0) / (w1 - w0), ready_s, ticker


def simulated(
    seconds: float, tick_all: bool, heartbeat_fast: bool = True
) -> tuple[float, float, dict]:
    """The idle default cell on a jumping clock: (% of a core, ticks/s, {(node, kind):
    (advances/s, heartbeat-only ticks/s, ms/s)}) over ``seconds`` of device time after 10 s
    of warm-up."""
    import random
    import time as clock_time

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):  # as `hil` sets them
        os.environ.setdefault(var, "1")

    from hil.cell import default_cell
    from hil.clock import DeviceClock, Ticker
    from hil.device_side import TICK_US
    from hil.inproc import InprocBus

    class JumpClock(DeviceClock):
        stepped = False
        period_us = TICK_US
        cycle = 0
        t = 0

        @property
        def now_us(self) -> int:
            return self.t

    clock = JumpClock()
    channel = f"idle-sim-{tick_all}"
    host = InprocBus(channel=channel)  # the frames' other end (queued, never read)
    side = default_cell().build_side(InprocBus(channel=channel), clock)
    side.tick_all = tick_all
    side.heartbeat_fast = heartbeat_fast
    cost: dict[int, int] = dict.fromkeys(range(len(side.devices)), 0)
    calls = dict(cost)
    beats = dict(cost)  # heartbeat-only ticks (CanopenDevice.heartbeat_tick that sent)
    for i, device in enumerate(side.devices):

        def timed(now_us, i=i, advance=device.advance_to):
            began = clock_time.thread_time_ns()
            advance(now_us)
            cost[i] += clock_time.thread_time_ns() - began
            calls[i] += 1

        device.advance_to = timed
        if side._heartbeat_tick[i] is not None:

            def timed_beat(now_us, i=i, beat=side._heartbeat_tick[i]):
                began = clock_time.thread_time_ns()
                sent = beat(now_us)
                cost[i] += clock_time.thread_time_ns() - began
                beats[i] += sent is not None
                return sent

            side._heartbeat_tick[i] = timed_beat
    side.dispatcher.run_locked(lambda: [d.start() for d in side.devices])
    side.ticker = ticker = Ticker(clock, TICK_US)
    side.dispatcher.start()
    late = random.Random(0)

    def run(until_us: int) -> None:
        while True:
            slot, due = ticker._due_us, side._next_due_us
            if due > slot:  # idle slots: the grid slot at or after the due time
                slot = min(-(-due // TICK_US), -(-(clock.t + Ticker.MAX_IDLE_US) // TICK_US))
                ticker._due_us = slot = slot * TICK_US
            if slot > until_us:
                return
            clock.t = slot + late.randrange(30, 300)  # a tick begins a little late
            side.dispatcher.run_locked(side._tick)

    run(10_000_000)  # warm-up: the drives' coast steps of new lengths (ZOH maps, once each)
    for i in cost:
        cost[i] = calls[i] = beats[i] = 0
    cpu0, t0, ticks0 = clock_time.process_time(), clock.t, ticker.ticks
    run(t0 + int(seconds * 1e6))
    cpu = clock_time.process_time() - cpu0
    side.bus.shutdown()
    host.shutdown()
    by_device = {
        (d.node_id, d.kind): (calls[i] / seconds, beats[i] / seconds, cost[i] / 1e6 / seconds)
        for i, d in enumerate(side.devices)
    }
    return 100 * cpu / seconds, (ticker.ticks - ticks0) / seconds, by_device


def main_simulated(seconds: float) -> None:
    idle, ticks, by_device = simulated(seconds, tick_all=False)
    full, _, _ = simulated(seconds, tick_all=False, heartbeat_fast=False)
    base, base_ticks, _ = simulated(min(seconds, 5.0), tick_all=True)
    print(f"idle default cell in-process, jumping clock, {seconds:g} s of device time:")
    print(f"  idle devices  {idle:5.2f} % of a core, {ticks:.0f} ticks/s")
    for (node, kind), (advances, beats, ms) in by_device.items():
        print(
            f"    node {node:3d} {kind:13s} {advances:6.1f} advances/s {beats:6.1f} "
            f"heartbeat-only/s {ms:6.2f} ms/s"
        )
    print(f"  heartbeats by full advance {full:5.2f} % of a core (heartbeat_fast off)")
    print(f"  every tick    {base:5.2f} % of a core, {base_ticks:.0f} ticks/s")
    print(f"  every tick / idle devices CPU: {base / max(idle, 0.01):.1f}x")


def main_baseline(seconds: float, rev: str, repeat: int) -> None:
    """This tree's ``hil up`` against the tree at ``rev``, interleaved, medians."""
    import statistics
    import tempfile

    from benchlib import export_revision

    with tempfile.TemporaryDirectory(prefix="bench-idle-") as tmp:
        base = Path(tmp) / "baseline"
        base.mkdir()
        export_revision(rev, base)
        trees = {"this tree": ROOT, f"baseline {rev}": base}
        results: dict[str, list[tuple[float, float, float]]] = {label: [] for label in trees}
        load0 = os.getloadavg()
        for i in range(repeat):
            for j, (label, tree) in enumerate(trees.items()):
                counts: dict = {}
                cpu, ready, _ = run(seconds, {}, 29880 + 2 * i + j, tree, counts)
                results[label].append((cpu, ready, counts["wakeups_per_s"], counts["ready_cpu_s"]))
        load1 = os.getloadavg()
    print(
        f"idle hil up, default cell, {seconds:g} s after ready, {repeat} runs each, "
        f"interleaved; load average {' '.join(f'{x:.2f}' for x in load0)} before, "
        f"{' '.join(f'{x:.2f}' for x in load1)} after:"
    )
    medians = {}
    for label, runs in results.items():
        cpu, ready, wake, ready_cpu = (statistics.median(r[k] for r in runs) for k in range(4))
        medians[label] = (cpu, ready, wake, ready_cpu)
        each = " ".join(f"{r[0]:.2f}" for r in runs)
        print(
            f"  {label:18s} {cpu:5.2f} % of a core (runs: {each}), ready {ready:.2f} s "
            f"({ready_cpu:.2f} s CPU), {wake:.0f} wake-ups/s"
        )
    (cpu, ready, wake, ready_cpu), (bcpu, bready, bwake, bready_cpu) = medians.values()
    print(
        f"  baseline / this tree: CPU {bcpu / max(cpu, 0.01):.2f}x, ready "
        f"{bready / max(ready, 0.01):.2f}x (CPU to ready "
        f"{bready_cpu / max(ready_cpu, 0.01):.2f}x), "
        f"wake-ups {bwake / max(wake, 0.01):.2f}x"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--simulated", action="store_true", help="in-process, jumping clock")
    parser.add_argument("--baseline", metavar="REV", help="compare with the tree at REV")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each with --baseline")
    args = parser.parse_args()
    if args.simulated:
        main_simulated(args.seconds)
        return
    if args.baseline:
        main_baseline(args.seconds, args.baseline, args.repeat)
        return
    cores = str(os.cpu_count() or 2)
    runs = {
        "default": {},
        "blas threads": {"OPENBLAS_NUM_THREADS": cores, "OMP_NUM_THREADS": cores},
        "every tick": {"HIL_IDLE_TICK_ALL": "1"},
    }
    results = {}
    for i, (label, env) in enumerate(runs.items()):
        results[label] = run(args.seconds, env, 29870 + i)
    print(f"idle hil up, default cell, {args.seconds:g} s after ready:")
    for label, (cpu, ready, ticker) in results.items():
        print(f"  {label:13s} {cpu:5.1f} % of a core, ready after {ready:.2f} s")
        print(f"  {'':13s} {ticker.split('ticker: ', 1)[-1]}")
    base = results["every tick"][0]
    print(f"  every tick / default CPU: {base / max(results['default'][0], 0.01):.1f}x")


if __name__ == "__main__":
    main()
