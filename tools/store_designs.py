"""Refresh the checked-in design store (hil/host/programs/designs) from every scenario.

    python tools/store_designs.py [--check]

Runs each scenario in scenarios/ for a few cycles with the store in write mode,
so every design a scenario's host program asks for and the store lacks is
computed here and written to hil/host/programs/designs; then removes stored designs
no scenario uses any more. ``--check`` changes nothing and exits 1 when a
scenario needs a design the store lacks (what the test suite checks too).

Designs are stored because their synthesis depends on the CPU's BLAS kernel
(see hil/host/design_store.py). Re-run this after changing a synthesis module or a
scenario's controller inputs, then re-record the goldens that use the design
(tests/replay/README.md) and commit both.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.host import design_store  # noqa: E402
from hil.scenario import load_scenario, run_scenario  # noqa: E402


def used_designs(write: bool) -> set[str]:
    """Run every scenario briefly; the file names of the designs they used."""
    design_store.write_misses_to_store(write)
    used: set[str] = set()
    real = design_store.stored

    def recording(name, inputs, compute):
        used.add(design_store._file_name(name, design_store.design_key(name, inputs)))
        return real(name, inputs, compute)

    design_store.stored = recording
    try:
        for path in sorted((ROOT / "scenarios").glob("*.toml")):
            scenario = load_scenario(path)
            run_scenario(scenario, duration_s=0.01, seed=0)
            print(f"{path.name}: ok")
    finally:
        design_store.stored = real
        design_store.write_misses_to_store(False)
    return used


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check", action="store_true", help="change nothing; exit 1 if a design is missing"
    )
    args = parser.parse_args(argv)
    used = used_designs(write=not args.check)
    missing = design_store.misses
    if args.check:
        for name, key in missing:
            print(f"missing: {name} {key[:16]}")
        return 1 if missing else 0
    for path in sorted(design_store.STORE_DIR.glob("*.json")):
        if path.name not in used:
            path.unlink()
            print(f"removed unused {path.name}")
    for name in sorted(used):
        print(f"stored: {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
