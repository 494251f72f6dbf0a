"""Goldens replay on other CPUs: every golden under the numeric code paths another CPU would take.

A stepped run must give the same bits on any x86-64 or arm64 CPU with the
pinned dependency versions. This machine cannot become another CPU, but it can
take the code paths one would: numpy's runtime-dispatched SIMD loops switched
off (``NPY_DISABLE_CPU_FEATURES``), other OpenBLAS kernels
(``OPENBLAS_CORETYPE``), and on x86-64 glibc's libm variants without FMA and
AVX (``GLIBC_TUNABLES``; sin, exp, log... differ in the last bit there). Each
environment runs ``golden_check.py`` in a subprocess; the two run side by side.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def numpy_dispatch_features() -> str:
    """The SIMD targets numpy dispatches to at run time on this CPU (beyond its baseline)."""
    from numpy._core import _multiarray_umath as umath

    available = umath.__cpu_features__
    return " ".join(f for f in umath.__cpu_dispatch__ if available.get(f))


def environments() -> dict[str, dict[str, str]]:
    x86 = platform.machine() in ("x86_64", "AMD64")
    core_types = ("Nehalem", "Sandybridge") if x86 else ("ARMV8", "CORTEXA53")
    first = {"OPENBLAS_CORETYPE": core_types[0]}
    features = numpy_dispatch_features()
    if features:
        first["NPY_DISABLE_CPU_FEATURES"] = features
    if x86:
        first["GLIBC_TUNABLES"] = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX"
    return {
        " ".join(f"{k}={v}" for k, v in first.items()): first,
        f"OPENBLAS_CORETYPE={core_types[1]}": {"OPENBLAS_CORETYPE": core_types[1]},
    }


def test_every_golden_gives_the_same_frames_under_other_cpu_code_paths():
    runs = {}
    for name, extra in environments().items():
        env = {**os.environ, **extra, "PYTHONPATH": str(ROOT)}
        runs[name] = (
            extra,
            subprocess.Popen(
                [sys.executable, str(HERE / "golden_check.py")],
                cwd=ROOT,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            ),
        )
    failures = []
    for name, (extra, proc) in runs.items():
        out, _ = proc.communicate(timeout=600)
        if proc.returncode != 0:
            failures.append(f"under {name}:\n{out}")
            continue
        assert "designs computed afresh: none" in out, out
        assert out.count("same frames") == len(list(HERE.glob("*_stepped.mcap"))), out
        # the switches took effect (a misspelt core type or feature would test nothing)
        environment = out.splitlines()[0]
        core = extra["OPENBLAS_CORETYPE"]
        assert f"openblas core {core}" in environment, f"{name}: {environment}"
        if "NPY_DISABLE_CPU_FEATURES" in extra:
            assert environment.endswith("active: none"), f"{name}: {environment}"
    assert not failures, "\n".join(failures)
