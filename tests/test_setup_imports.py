"""Set-up loads only what the cycles need: no scipy.stats (its distributions build their
docstrings at import, about 1.8 s of CPU), no python-control or scipy.signal (design time:
the designs on the bus are stored), no matplotlib (report time), for every shipped
scenario's set-up and for ``hil up``'s default cell.

Each check runs in a fresh interpreter: the scenarios' set-ups one after the other up to
their first host cycle (stopped there, so no metrics or plots run, which may import what
they use), and the daemon of ``hil up`` up to "ready".
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: never loaded by set-up (the analysis, synthesis and report modules import them inside)
NOT_AT_SETUP = ("scipy.stats", "scipy.signal", "control", "matplotlib")

SCENARIO_SETUPS = f"""
import json, sys
from pathlib import Path
import hil.host.loop as loop
from hil.scenario import load_scenario, run_scenario

class FirstCycle(Exception):
    pass

def first_step(self, *args, **kwargs):
    raise FirstCycle

loop.HostLoop.step = first_step
heavy = {NOT_AT_SETUP!r}
seen = {{}}
for path in sorted(Path("scenarios").glob("*.toml")):
    try:
        run_scenario(load_scenario(path), duration_s=0.01)
    except FirstCycle:
        pass
    loaded = [m for m in heavy if m in sys.modules and m not in seen]
    for m in loaded:
        seen[m] = path.stem
print(json.dumps(seen))
"""

HIL_UP = f"""
import sys
import hil.cli
from hil.bus import BusSpec
from hil.cell import default_cell
from hil.daemon import Daemon

daemon = Daemon(BusSpec("inproc", "setup-imports"), default_cell(), stepped=False)
daemon.start()
try:
    print(sorted(m for m in {NOT_AT_SETUP + ("zenoh", "scipy.optimize")!r} if m in sys.modules))
finally:
    daemon.stop()
"""


def _run(code: str) -> str:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout.strip()


def test_no_scenario_set_up_loads_analysis_synthesis_or_plotting():
    first_loaded_by = json.loads(_run(SCENARIO_SETUPS).splitlines()[-1])
    assert first_loaded_by == {}


def test_hil_up_of_the_default_cell_loads_none_of_them():
    assert _run(HIL_UP).splitlines()[-1] == "[]"


def test_a_scenario_loads_only_its_own_host_program():
    code = (
        "import sys; from hil.scenario import load_scenario; "
        "load_scenario('scenarios/jr3_payload.toml'); "
        "print(sorted(m for m in sys.modules if m.startswith('hil.host.programs.')))"
    )
    loaded = _run(code).splitlines()[-1]
    assert "hil.host.programs.jr3_payload" in loaded
    for other in ("cell_safety", "current_loop", "impedance", "manipulator", "tentacle"):
        assert f"hil.host.programs.{other}'" not in loaded


def test_the_program_registry_lists_every_program_module_by_its_kind():
    """Every module in hil/host/programs that defines a HostProgram is listed, under the
    kind its class names (the registry checks the kind when it loads the class)."""
    import importlib
    import inspect
    import pkgutil

    import hil.host.programs as package
    from hil.host.program import HostProgram
    from hil.host.programs import PROGRAMS

    defined = {}
    for info in pkgutil.iter_modules(package.__path__):
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, HostProgram) and cls.__module__ == module.__name__:
                defined[cls.kind] = cls
    assert {kind: PROGRAMS[kind] for kind in PROGRAMS} == defined
