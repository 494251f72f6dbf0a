"""What the benchmarks share: timing a call, a scenario's stepped speed on two buses, and
the sources of an older revision to measure against.

Benchmarks print ratios against a baseline measured in the same run, never
absolute pass/fail: these machines are shared and noisy.
"""

from __future__ import annotations

import os
import subprocess
import sys
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def export_revision(revision: str, into: Path | str) -> Path:
    """The tree of git ``revision`` of this repository (``git archive``) extracted into the
    existing directory ``into``: the baseline a ``--baseline``/``--against`` bench runs in
    its own processes (``PYTHONPATH=into``)."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", revision], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return Path(into)


_CYCLE_CODE = """
import os, sys
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from hil.scenario import load_scenario, run_scenario
scenario = load_scenario("scenarios/" + sys.argv[1] + ".toml")
result = run_scenario(scenario, duration_s=min(float(sys.argv[2]), scenario.duration_s))
print(result.cpu_s * 1e6 / result.cycles)
"""


def tree_cycle_us(tree: Path, name: str, duration_s: float) -> float:
    """CPU µs per cycle of scenario ``name`` stepped for ``duration_s`` with the code of
    ``tree`` (this tree or an :func:`export_revision`), in a fresh interpreter."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", _CYCLE_CODE, name, str(duration_s)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.split()[-1])


def per_call_us(step, calls: int) -> float:
    """Best of three runs of ``calls`` calls, in µs per call."""
    return min(timeit.repeat(step, number=calls, repeat=3)) / calls * 1e6


def stepped_speed_vs_virtual(scenario, duration_s: float, title: str) -> None:
    """Simulated seconds per wall second on the lean in-process bus and on python-can's
    ``virtual`` interface (the baseline), printed with their ratio."""
    from hil.scenario import run_scenario

    results = {}
    for label, bus in (("inproc (lean)", None), ("python-can virtual", "virtual:bench")):
        result = run_scenario(scenario, duration_s=duration_s, bus=bus)
        results[label] = result.simulated_s / result.wall_s
    print(f"{title}, {duration_s:g} s simulated:")
    for label, factor in results.items():
        print(f"  {label:22s} {factor:6.2f}x real time")
    lean, base = results.values()
    print(f"  lean / virtual: {lean / base:.2f}x")
