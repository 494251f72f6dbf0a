"""Runs the vcan tier inside user-mode-linux when this kernel cannot run it itself.

On a host without AF_CAN (or without vcan0) the ``vcan``-marked tests are
skipped at collection (tests/conftest.py); this one test boots the UML kernel
through tools/vcan_uml.py and runs them there with
``python -m pytest -m vcan tests/vcan``, printing the guest's output as it
comes.  It fails when the guest pytest fails, times out, or collects nothing
(exit code 5): the tier must run something.  Where this kernel runs the tier
natively, or user-mode-linux is unusable, it is skipped with the reason.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
GUEST_PYTEST_ARGS = [
    "-m",
    "pytest",
    "-m",
    "vcan",
    "tests/vcan",
    "-p",
    "no:cacheprovider",
    "-ra",
    "-n",
    "0",
]  # one process in the guest (its one CPU), not xdist workers
GUEST_TIMEOUT_S = float(os.environ.get("HIL_VCAN_TIER_TIMEOUT_S", "900"))
PYTEST_NO_TESTS_COLLECTED = 5


def test_vcan_tier_passes_inside_user_mode_linux(vcan_uml):
    if vcan_uml.host_runs_vcan_natively(["vcan0"]):
        pytest.skip("this kernel has AF_CAN and vcan0: the vcan tests run directly in this session")
    available, reason = vcan_uml.uml_available()
    if not available:
        pytest.skip(f"this kernel has no AF_CAN/vcan0 and user-mode-linux is unusable: {reason}")

    result = vcan_uml.run_in_uml(
        [sys.executable, *GUEST_PYTEST_ARGS],
        timeout_s=GUEST_TIMEOUT_S,
        cwd=REPO_ROOT,
        stdout=sys.stdout,
        stderr=sys.stderr,
    )

    assert not result.timed_out, f"the guest pytest did not finish within {GUEST_TIMEOUT_S:g} s"
    print(f"user-mode-linux guest was ready after {result.boot_seconds:.1f} s")
    assert result.returncode != PYTEST_NO_TESTS_COLLECTED, (
        "the guest pytest collected no vcan tests"
    )
    assert result.returncode == 0, f"the guest pytest failed with exit code {result.returncode}"
