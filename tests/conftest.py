"""Session-wide pytest plumbing for the real-kernel SocketCAN (``vcan``) tier.

Tests marked ``vcan`` need a kernel with AF_CAN and a ``vcan0`` interface.
They run where the current kernel has both: inside the user-mode-linux guest
that ``tools/vcan_uml.py`` boots (``HIL_IN_UML=1``), or on a Linux host with
vcan.  Anywhere else they are skipped with the reason, and the single test in
``tests/vcan/test_vcan_tier.py`` runs them inside user-mode-linux instead, so a
plain ``python -m pytest`` runs each of them exactly once and never fails for
lack of a kernel.  Inside the guest they are never skipped for that reason: a
guest without AF_CAN or vcan0 must fail loudly, not pass with nothing run.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
VCAN_IFACE = "vcan0"


def _load_vcan_uml():
    """Import tools/vcan_uml.py by path: tools/ is a script directory, not a package."""
    spec = importlib.util.spec_from_file_location("vcan_uml", REPO_ROOT / "tools" / "vcan_uml.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


vcan_uml_module = _load_vcan_uml()


def why_vcan_tests_cannot_run_here() -> str | None:
    """None when this kernel can run the vcan tier, else why not."""
    elsewhere = "the vcan tier runs inside user-mode-linux via tests/vcan/test_vcan_tier.py"
    if not vcan_uml_module.host_has_af_can():
        return f"this kernel has no AF_CAN; {elsewhere}"
    if not vcan_uml_module.host_has_ifaces([VCAN_IFACE]):
        return f"this kernel has AF_CAN but no {VCAN_IFACE} interface; {elsewhere}"
    return None


#: test files that run scenarios, subprocesses, Zenoh sessions or user-mode-linux: the
#: ``slow`` marker (``python -m pytest -m "not slow"`` is the edit-test loop, under a minute)
SLOW_FILES = {
    "test_scenario_manipulator.py",
    "test_vcan_tier.py",
    "test_replay.py",
    "test_cross_cpu.py",
    "test_record.py",
    "test_untrusted_recordings.py",
    "test_telemetry.py",
    "test_telemetry_auth.py",
    "test_run_control.py",
    "test_fuzz_frames.py",
    "test_localbus.py",
    "test_design_store.py",
    "test_profile.py",
    "test_realtime_account.py",
    "test_safety_cell.py",
    "test_plc_watchdog.py",
    "test_scenario_machining.py",
}


def _is_slow(item) -> bool:
    name = item.path.name
    if name in SLOW_FILES or name.startswith("test_scenario_"):
        return True
    # hypothesis property tests run hundreds of examples
    return bool(getattr(getattr(item, "function", None), "is_hypothesis_test", False))


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _is_slow(item):
            item.add_marker(pytest.mark.slow)
    if os.environ.get("HIL_IN_UML") == "1":
        return
    reason = why_vcan_tests_cannot_run_here()
    if reason is None:
        return
    skip = pytest.mark.skip(reason=reason)
    for item in items:
        if item.get_closest_marker("vcan"):
            item.add_marker(skip)


@pytest.fixture(scope="session")
def vcan_uml():
    """The tools/vcan_uml.py module (run_in_uml, uml_available, host_has_af_can, ...)."""
    return vcan_uml_module
