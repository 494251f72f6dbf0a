"""The import rules of ARCHITECTURE.md, checked on the source tree (the swap-in promise).

- controllers/ and safety/ import no other package of ours;
- drivers/ may import hil.protocols and hil.bus, never devices/;
- devices/ may import hil.protocols, hil.clock, hil.params (the parameter schema type,
  pure), hil.native (which form of a compiled kernel runs, pure) and devices.* (plants
  included),
  and safety/ (the pure safety logic is the safety PLC's firmware: the issue
  that built it says "used by the PLC"), never drivers/ or controllers/;
- hil/host (host loop, host programs) sees the bus only through drivers: it may import
  drivers/ and controllers/, the wire vocabulary (hil.protocols), the bus specs
  (hil.bus), parameter schemas and config files (hil.params, hil.config), progress
  output (hil.console), the host side's telemetry services (hil.services: the runner
  publishes the program's values and serves its control channel), safety/ (the pure safety logic:
  limits and injury criteria a
  cell controller's metrics evaluate, as the PLC's firmware does), and itself; never
  devices/ or hil.worlds (a program that holds a world would not run against a remote
  daemon or real hardware: physical truth reaches it as the recorded truth stream);
- hil/protocols imports nothing of ours but itself.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("hil", "devices", "drivers", "controllers", "safety")

#: package -> allowed module prefixes among ours
RULES = {
    "controllers": ("controllers",),
    "safety": ("safety",),
    "drivers": ("drivers", "hil.protocols", "hil.bus"),
    "devices": ("devices", "hil.protocols", "hil.clock", "hil.params", "hil.native", "safety"),
    "hil/protocols": ("hil.protocols",),
    "hil/host": (
        "hil.host",
        "hil.protocols",
        "hil.bus",
        "hil.params",
        "hil.config",
        "hil.console",
        "hil.services",
        "drivers",
        "controllers",
        "safety",
    ),
}


def imports_of(source: str, module: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import statement in a module's source."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: -node.level]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
    return found


def violations(package: str, allowed: tuple[str, ...]) -> list[str]:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        for line, name in imports_of(path.read_text(), module):
            ours = name.split(".")[0] in OURS
            if ours and not any(name == a or name.startswith(a + ".") for a in allowed):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    return bad


@pytest.mark.parametrize("package", sorted(RULES))
def test_package_imports_only_what_the_architecture_allows(package):
    assert violations(package, RULES[package]) == []


def test_checker_flags_a_forbidden_import(tmp_path, monkeypatch):
    fake = tmp_path / "drivers"
    fake.mkdir()
    (fake / "bad.py").write_text("from devices.stepper.card import StepperCard\nimport hil.bus\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert violations("drivers", RULES["drivers"]) == [
        "drivers/bad.py:1 imports devices.stepper.card"
    ]


def test_checker_keeps_host_programs_off_the_world(tmp_path, monkeypatch):
    fake = tmp_path / "hil" / "host" / "programs"
    fake.mkdir(parents=True)
    (fake / "bad.py").write_text(
        "from hil.worlds import ft\nfrom drivers.jr3 import Jr3Driver\n"
        "from devices.plants.tentacle import TentaclePlant\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert violations("hil/host", RULES["hil/host"]) == [
        "hil/host/programs/bad.py:1 imports hil.worlds",
        "hil/host/programs/bad.py:3 imports devices.plants.tentacle",
    ]
