"""``hil dump FILE``: a recording printed like candump, with the meaning of each frame.

One line per frame::

    (0.180000) inproc:tentacle  rx  080   [0]                           SYNC
    (0.180000) inproc:tentacle  tx  184   [6]  37 06 37 06 37 06        TPDO1 node 4: ...

device time in seconds (virtual in stepped time), bus, direction as the
device side saw it (``rx``: host to devices, ``tx``: devices to host), CAN
ID, DLC, data and the decoded meaning (:mod:`hil.protocols.canopen_decode`:
NMT, SYNC, EMCY, PDOs by each node's EDS mapping, following remaps the
recording's SDO traffic confirms, SDO requests and responses with abort code
names, heartbeat and boot-up). The nodes' device kinds come from the
recording's metadata, else from ``--scenario``/``--cell``; without either
PDOs are shown undecoded. Lines starting with ``#`` give the metadata.

The recording is untrusted input (:mod:`hil.recording.mcap_reader`): a malformed record
or payload stops the dump with one line naming its byte offset (exit 2), after the
frames before it were printed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TextIO

from hil.protocols.canopen_decode import CanopenDecoder
from hil.recording.mcap_reader import ReadLimits
from hil.recording.sources import open_recording


def dump(
    path: str | Path,
    out: TextIO | None = None,
    *,
    cell_file: str | Path | None = None,
    limit: int | None = None,
    limits: ReadLimits | None = None,
) -> int:
    """Print a recording decoded; returns the number of frames printed."""
    out = sys.stdout if out is None else out
    rec = open_recording(path, limits)
    try:
        nodes = rec.nodes
        if cell_file is not None:
            from hil.cell import parse_cell
            from hil.config import load_toml

            cell = parse_cell(load_toml(cell_file), cell_file)
            nodes = {d.node_id: d.kind for d in cell.devices}
        out.write(f"# {path}: {rec.format}\n")
        for key, value in sorted(rec.metadata.items()):
            if key in ("versions", "command_line"):
                value = " ".join(json.loads(value)) if key == "command_line" else value
            out.write(f"# {key}: {value}\n")
        if not nodes:
            out.write("# no node list (pass --cell FILE): PDOs are not decoded\n")
        decoder = CanopenDecoder(nodes)
        bus = rec.metadata.get("bus", "-")
        n = 0
        for f in rec.frames():
            if limit is not None and n >= limit:
                break
            meaning = decoder.decode(f.can_id, f.data, remote=f.remote, extended=f.extended)
            can_id = f"{f.can_id:08X}" if f.extended else f"{f.can_id:03X}"
            dlc = f.dlc if f.dlc is not None else len(f.data)
            data = " ".join(f"{b:02X}" for b in f.data)
            out.write(
                f"({f.t_us / 1e6:.6f}) {bus}  {f.direction}  {can_id:<8} [{dlc}]  "
                f"{data:<23}  {meaning}\n"
            )
            n += 1
        rec.close()
        if rec.truncated:
            out.write(f"# {path}: {rec.truncated}; printed the frames of its complete chunks\n")
        out.write(f"# {n} frames\n")
        return n
    finally:
        rec.close()
