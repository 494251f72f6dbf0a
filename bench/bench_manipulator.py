"""The manipulator scenarios stepped: this tree against a baseline revision, interleaved.

Two measurements, each printed as a ratio against a baseline measured in the same run:

1. The arm plant alone: ``TwoLinkArm.step`` (the RK4 stages written out) against its
   reference form ``rk4_reference`` plus the acceleration the old step computed at the
   end of every step, on the same state and torques, interleaved, best of each round.
2. Every ``manipulator_*`` scenario stepped on the in-process bus, once with this tree
   and once with the baseline revision (``git archive`` into a temporary directory),
   alternately, each run in its own subprocess (fresh imports, single-threaded BLAS, as
   the ``hil`` command). Per run: the process CPU per cycle of the cycles and the best
   50-cycle chunk (thread CPU between two progress calls: the least a cycle costs, far
   less disturbed by other processes on a shared machine than the whole run's CPU).

3. With ``--instructions``: the CPU instructions per cycle of each tree, counted by
   valgrind (``cachegrind --cache-sim=no``) as the difference between a run of
   ``--duration`` and one of 0.1 s (both without the program's metrics, so only the
   cycles differ), divided by the cycles between them. A count does
   not depend on what else the machine runs (it leaves out cache misses and branch
   mispredictions, which it does not see); each run takes one to three minutes.

    python bench/bench_manipulator.py [--baseline REV] [--rounds N] [--duration S]
                                      [--only NAME ...] [--instructions]

``--baseline``: a git revision of this repository (default: where this branch left
``main``, ``git merge-base HEAD main``); ``--rounds``:
interleaved runs per tree and scenario (default 3); figures are medians over the rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path
from benchlib import export_revision

ROOT = Path(__file__).resolve().parents[1]

# One run of a scenario in a subprocess: prints {"cpu_us": .., "chunk_us": ..} as JSON.
WORKER = r"""
import json, os, sys, time
for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")
from hil.host.runner import PROGRESS_EVERY
from hil.scenario import load_scenario, run_scenario
path, duration = sys.argv[1], float(sys.argv[2])
if os.environ.get("BENCH_CYCLES_ONLY"):  # counting instructions: no metrics after the cycles
    from hil.host.programs import PROGRAMS
    for program in PROGRAMS.values():
        program.metrics = lambda self, truth=None: {}
marks = []
def progress(done, total):
    marks.append((done, time.thread_time_ns()))
result = run_scenario(load_scenario(path), duration_s=duration, progress=progress)
chunks = [
    (t1 - t0) / (k1 - k0) / 1e3
    for (k0, t0), (k1, t1) in zip(marks, marks[1:])
    if k1 - k0 == PROGRESS_EVERY
]
print(json.dumps({
    "cpu_us": result.cpu_s * 1e6 / result.cycles,
    "chunk_us": min(chunks) if chunks else None,
    "rtf_cpu": result.simulated_s / result.cpu_s,
    "cycles": result.cycles,
}))
"""


def run_once(tree: Path, scenario: Path, duration_s: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", WORKER, str(scenario), str(duration_s)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def instructions(tree: Path, scenario: Path, duration_s: float) -> dict:
    """valgrind's instruction count of a run of ``duration_s`` and of 0.1 s: per cycle."""
    counts = []
    for duration in (0.1, duration_s):
        out = subprocess.run(
            [
                "valgrind",
                "--tool=cachegrind",
                "--cache-sim=no",
                "--cachegrind-out-file=/dev/null",
                sys.executable,
                "-c",
                WORKER,
                str(scenario),
                str(duration),
            ],
            cwd=tree,
            env=dict(os.environ, PYTHONPATH=str(tree), BENCH_CYCLES_ONLY="1"),
            capture_output=True,
            text=True,
            check=True,
            timeout=3600,
        )
        refs = [
            line for line in out.stderr.splitlines() if "I   refs:" in line or "I refs:" in line
        ]
        cycles = json.loads(out.stdout.strip().splitlines()[-1])["cycles"]
        counts.append((cycles, int(refs[-1].split(":")[1].replace(",", ""))))
    (c0, i0), (c1, i1) = counts
    return {"ir_per_cycle": (i1 - i0) / (c1 - c0)}


def bench_arm(rounds: int) -> None:
    """The arm plant's step, fast form against the reference form."""
    from devices.plants import two_link_arm as tla

    arm = tla.TwoLinkArm(tla.TwoLinkArmParameters(payload_kg=1.0), theta=(-1.2, 0.3))
    lumped, friction = arm._lumped, arm.params.friction_nms
    tau = (40.0, 12.0)
    state = (arm.theta, arm.omega)

    def reference() -> None:  # what step did before: 4 RK4 sub-steps, then alpha
        theta, omega = tla.rk4_reference(lumped, friction, *state, tau, 4, 2.5e-4)
        tla._acceleration(lumped, friction, *theta, *omega, *tau)

    def fast() -> None:
        arm._theta, arm._omega = state
        arm.step(1e-3, tau)

    kernel = tla.KERNEL

    def python() -> None:  # the fast form with the Python rk4_steps (no compiled kernel)
        tla.KERNEL = tla
        try:
            fast()
        finally:
            tla.KERNEL = kernel

    calls = 500
    new, py, old = [], [], []
    for _ in range(rounds * 5):
        new.append(min(timeit.repeat(fast, number=calls, repeat=3)) / calls * 1e6)
        py.append(min(timeit.repeat(python, number=calls, repeat=3)) / calls * 1e6)
        old.append(min(timeit.repeat(reference, number=calls, repeat=3)) / calls * 1e6)
    n, y, o = statistics.median(new), statistics.median(py), statistics.median(old)
    form = "compiled" if kernel is not tla else "Python (kernel not built)"
    print("two-link arm, one 1 ms step (4 RK4 sub-steps), us per call (median of best-of-3):")
    print(
        f"  reference form {o:6.1f}   fast form, Python {y:6.1f} ({o / y:.2f}x)   "
        f"as run ({form}) {n:6.1f} ({o / n:.2f}x)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", help="git revision (default: merge-base HEAD main)")
    parser.add_argument("--rounds", type=int, default=3, help="runs per tree (default 3)")
    parser.add_argument("--duration", type=float, default=1.0, help="simulated s (default 1)")
    parser.add_argument("--only", nargs="*", help="scenario names (file stems)")
    parser.add_argument(
        "--instructions", action="store_true", help="also count instructions per cycle (valgrind)"
    )
    args = parser.parse_args()
    if args.baseline is None:
        args.baseline = subprocess.run(
            ["git", "-C", str(ROOT), "merge-base", "HEAD", "main"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()[:12]
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    bench_arm(args.rounds)
    scenarios = sorted((ROOT / "scenarios").glob("manipulator_*.toml"))
    if args.only:
        scenarios = [s for s in scenarios if s.stem in args.only]
    with tempfile.TemporaryDirectory(prefix="bench_manipulator_") as tmp:
        base = Path(tmp)
        export_revision(args.baseline, base)
        trees = (("base", base), ("new", ROOT))
        results = {s.stem: {"base": [], "new": []} for s in scenarios}
        for _ in range(args.rounds):
            for scenario in scenarios:
                for label, tree in trees:
                    results[scenario.stem][label].append(
                        run_once(tree, tree / "scenarios" / scenario.name, args.duration)
                    )
        counted = {}
        if args.instructions:
            for scenario in scenarios:
                counted[scenario.stem] = {
                    label: instructions(tree, tree / "scenarios" / scenario.name, args.duration)
                    for label, tree in trees
                }
    print()
    print(
        f"manipulator scenarios, {args.duration:g} s stepped, {args.rounds} interleaved runs "
        f"per tree; baseline {args.baseline}; us of CPU per cycle (median):"
    )
    print(
        "| scenario | baseline CPU/cycle | this tree | ratio | baseline best chunk | "
        "this tree | ratio | real-time factor (CPU, this tree) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, runs in results.items():
        b = statistics.median(r["cpu_us"] for r in runs["base"])
        n = statistics.median(r["cpu_us"] for r in runs["new"])
        bc = statistics.median(r["chunk_us"] for r in runs["base"])
        nc = statistics.median(r["chunk_us"] for r in runs["new"])
        print(
            f"| {name} | {b:.0f} | {n:.0f} | {b / n:.2f}x | {bc:.0f} | {nc:.0f} | "
            f"{bc / nc:.2f}x | {statistics.median(r['rtf_cpu'] for r in runs['new']):.1f}x |"
        )
    if counted:
        print()
        print("instructions per cycle (valgrind), baseline and this tree:")
        print("| scenario | baseline | this tree | ratio |")
        print("|---|---|---|---|")
        for name, trees_ir in counted.items():
            b, n = trees_ir["base"]["ir_per_cycle"], trees_ir["new"]["ir_per_cycle"]
            print(f"| {name} | {b / 1e6:.3f} M | {n / 1e6:.3f} M | {b / n:.2f}x |")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
