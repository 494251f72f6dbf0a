"""Idle ``hil up`` of the default cell: CPU share of a core while no host talks, and the
time from process start to the "ready" line, each against a baseline run in the same
invocation.

    python bench/bench_idle.py [--seconds S]

Runs ``hil up --realtime`` in a subprocess on a private local bus port and reads the
process's CPU from /proc/<pid>/stat over S seconds after "ready". Three runs:

    default       as shipped (idle devices sleep, single-threaded BLAS);
    blas threads  OPENBLAS_NUM_THREADS/OMP_NUM_THREADS set to the core count (OpenBLAS's
                  default pool: its idle workers spin after each call);
    every tick    HIL_IDLE_TICK_ALL=1: the device side advances every device every 1 ms
                  (the behaviour before idle devices), the baseline.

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


def run(seconds: float, env_extra: dict, port: int) -> tuple[float, float, str]:
    env = dict(os.environ, **env_extra)
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil.cli", "up", "--bus", f"local:idlebench@{port}"],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )
    for line in proc.stdout:
        if line.startswith("ready"):
            break
    ready_s = time.monotonic() - t0
    tck = os.sysconf("SC_CLK_TCK")

    def cpu() -> float:
        fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / tck

    c0, w0 = cpu(), time.monotonic()
    time.sleep(seconds)
    c1, w1 = cpu(), time.monotonic()
    proc.terminate()
    out = proc.communicate(timeout=30)[0]
    ticker = next((line for line in out.splitlines() if "real-time ticker" in line), "")
    return 100 * (c1 - c0) / (w1 - w0), ready_s, ticker


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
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
