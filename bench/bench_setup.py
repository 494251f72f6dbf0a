"""``hil run`` set-up per scenario: CPU and wall time from process start to the first host
cycle, against a baseline tree measured in the same run.

    python bench/bench_setup.py [--baseline REV] [--repeat N] [--only NAME ...]

Each measurement is a fresh interpreter (as ``hil run`` is) that loads the scenario and
runs it up to its first host cycle, then stops: its process CPU then (imports, EDS files,
devices, world, host program and its designs), the run's own ``setup_s`` (wall, from
``run_scenario``'s start: devices, world, host program) and the heavy modules loaded by
then. With ``--baseline REV`` (default ``main``) the tree at that revision (exported with
``git archive``) runs interleaved with this one, ``--repeat`` times each (default 3);
medians, their ratio and the load average are printed. Figures are CPU time on a shared
machine: read the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("scipy.stats", "scipy.signal", "control", "matplotlib")

PROBE = """
import json, sys, time
import hil.host.loop as loop

class FirstCycle(Exception):
    pass

seen = {}

def first_step(self, *args, **kwargs):
    seen["cpu_s"] = time.process_time()
    seen["heavy"] = [m for m in HEAVY if m in sys.modules]
    raise FirstCycle

loop.HostLoop.step = first_step
import hil.host.runner as runner
from hil.scenario import load_scenario, run_scenario

setup = {}
real_run_host = runner.run_host

def run_host(*args, **kwargs):
    setup["started"] = kwargs.get("setup_started")
    return real_run_host(*args, **kwargs)

import hil.scenario
hil.scenario.run_host = run_host
started = time.perf_counter()
try:
    run_scenario(load_scenario(sys.argv[1]), duration_s=0.01)
except FirstCycle:
    pass
seen["setup_s"] = time.perf_counter() - (setup.get("started") or started)
print(json.dumps(seen))
"""


def probe(tree: Path, scenario: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")  # as `hil` sets them
    code = f"HEAVY = {HEAVY!r}\n" + PROBE
    out = subprocess.run(
        [sys.executable, "-c", code, str(scenario)],
        capture_output=True,
        text=True,
        check=True,
        cwd=tree,
        env=env,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", metavar="REV", default="main")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", nargs="*", help="scenario names (file stems)")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "bench"))
    from benchlib import export_revision

    names = args.only or sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))
    with tempfile.TemporaryDirectory(prefix="bench-setup-") as tmp:
        base = Path(tmp) / "baseline"
        base.mkdir()
        export_revision(args.baseline, base)
        trees = {"this": ROOT, "base": base}
        load0 = os.getloadavg()
        results = {name: {label: [] for label in trees} for name in names}
        for _ in range(args.repeat):
            for name in names:
                for label, tree in trees.items():
                    results[name][label].append(probe(tree, tree / "scenarios" / f"{name}.toml"))
        load1 = os.getloadavg()
    print(
        f"hil run set-up to the first cycle, fresh interpreter each, {args.repeat} runs each, "
        f"interleaved with {args.baseline}; load average "
        f"{' '.join(f'{x:.2f}' for x in load0)} before, {' '.join(f'{x:.2f}' for x in load1)} "
        "after (medians; CPU: the process's at the first cycle; set-up: run_scenario's wall):"
    )
    print(
        f"  {'scenario':24s} {'CPU this':>9s} {'CPU base':>9s} {'ratio':>6s}  "
        f"{'set-up this':>11s} {'set-up base':>11s}  heavy modules (this / base)"
    )
    for name, runs in results.items():
        cpu = {k: statistics.median(r["cpu_s"] for r in v) for k, v in runs.items()}
        setup = {k: statistics.median(r["setup_s"] for r in v) for k, v in runs.items()}
        heavy = {k: ",".join(v[-1]["heavy"]) or "-" for k, v in runs.items()}
        print(
            f"  {name:24s} {cpu['this']:8.2f}s {cpu['base']:8.2f}s "
            f"{cpu['base'] / max(cpu['this'], 1e-3):5.2f}x  {setup['this']:10.2f}s "
            f"{setup['base']:10.2f}s  {heavy['this']} / {heavy['base']}"
        )


if __name__ == "__main__":
    main()
