"""The installed numeric stack is the one constraints.txt pins (the goldens hold for it)."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: packages whose version decides the bits of a stepped run or of a stored design
NUMERIC = ("numpy", "scipy", "control", "slycot", "python-can", "canopen")


def pinned() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            pins[name.lower()] = version
    return pins


def test_numeric_packages_are_the_pinned_versions():
    pins = pinned()
    wrong = {
        name: (metadata.version(name), pins[name])
        for name in NUMERIC
        if metadata.version(name) != pins[name]
    }
    assert not wrong, (
        f"installed (got, pinned): {wrong}; the golden recordings hold for the "
        f"pinned versions: pip install -c constraints.txt -e '.[test]'"
    )
