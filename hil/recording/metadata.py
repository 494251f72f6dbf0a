"""The ``hil.recording`` metadata: what a replay needs to rebuild the run, and where from.

Paths are recorded relative to the repository (:func:`portable_path`) so a recording made
in one checkout replays in another; the versions say which code and libraries made it.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def package_version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


REPO_ROOT = Path(__file__).resolve().parents[2]


def portable_path(path: str | Path) -> str:
    """A path as recorded: relative to the repository when inside it, else absolute."""
    p = Path(path).resolve()
    try:
        return p.relative_to(REPO_ROOT).as_posix()
    except ValueError:
        return str(p)


def base_metadata(
    *,
    cell,
    stepped: bool,
    bus: str,
    command_line: list[str] | None = None,
    scenario=None,
    cell_file: str | Path | None = None,
    seed: int | None = None,
    duration_s: float | None = None,
) -> dict[str, str]:
    """The ``hil.recording`` metadata: what a replay needs to rebuild the run."""
    import hashlib
    import platform

    meta = {
        "cell": cell.name,
        "cycle_us": str(cell.cycle_us),
        "time_mode": "stepped" if stepped else "realtime",
        "bus": bus,
        "nodes": json.dumps({str(d.node_id): d.kind for d in cell.devices}),
        "command_line": json.dumps(sys.argv if command_line is None else command_line),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "versions": json.dumps(
            {
                "hil-fieldbus": package_version("hil-fieldbus"),
                "python": platform.python_version(),
                **{
                    dist: package_version(dist)
                    for dist in ("python-can", "canopen", "foxglove-sdk", "zstandard", "numpy")
                },
            }
        ),
    }
    source = scenario.path if scenario is not None else cell_file
    if source is not None:
        meta["scenario" if scenario is not None else "cell_file"] = portable_path(source)
        meta["source_sha256"] = hashlib.sha256(Path(source).read_bytes()).hexdigest()
    if scenario is not None:
        meta["scenario_name"] = scenario.name
        meta["program"] = scenario.program
        meta["seed"] = str(scenario.seed if seed is None else seed)
        meta["duration_s"] = repr(float(scenario.duration_s if duration_s is None else duration_s))
    return meta
