"""The host program registry: one class per kind, cheap to import, the HostProgram base."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from hil.host.program import HostProgram
from hil.host.programs import PROGRAMS
from hil.host.truth import TruthLog, crossings


def test_every_program_is_a_host_program_registered_by_its_kind():
    assert sorted(PROGRAMS) == [
        "cell_safety",
        "current_loop",
        "ft_redundancy",
        "impedance",
        "jr3_payload",
        "manipulator",
        "tentacle",
    ]
    for kind, cls in PROGRAMS.items():
        assert issubclass(cls, HostProgram) and cls.kind == kind
        assert "program" in cls.TABLES and cls.PARAMS


def test_importing_the_registry_leaves_synthesis_and_signal_processing_out():
    code = (
        "import sys, hil.host.programs; "
        "print(sorted(m for m in ('control', 'scipy.signal') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"


def test_crossings_of_a_sampled_signal_interpolate_between_rows():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    d = np.array([2.0, 1.0, 1.0, 0.5, 2.0])
    assert crossings(t, d, 1.5) == [(0.5, "in"), (pytest.approx(3 + 1 / 1.5), "out")]
    # dwelling on the level: it crosses where it leaves it
    assert crossings(t, d, 1.0) == [(2.0, "in"), (pytest.approx(3 + 0.5 / 1.5), "out")]


def test_truth_vectors_at_host_times_take_the_last_row_at_or_before():
    log = TruthLog()
    for k in range(4):
        log.append(k * 0.001, {"w.0": float(k), "w.1": float(-k)})
    assert log.vector_at("w", 2, 0.0025).tolist() == [2.0, -2.0]
    assert log.vector_at("w", 2, np.array([0.0, 0.003, 9.0])).tolist() == [
        [0.0, 0.0],
        [3.0, -3.0],
        [3.0, -3.0],
    ]
