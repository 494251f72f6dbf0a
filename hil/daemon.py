"""The HIL daemon: hosts a cell's virtual devices on a bus until told to stop.

Hosts run elsewhere (another process on ``socketcan:vcan0``, or the same
process on an in-process bus). In stepped time the devices wait for the
host's SYNCs; in real time they run on the wall clock like real hardware.
With ``record`` every frame goes to an MCAP file (:mod:`hil.record`),
finalised when the daemon stops (``hil up`` stops on SIGINT/SIGTERM). With
``telemetry`` (a :class:`hil.telemetry.TelemetryConfig`) it publishes over Zenoh.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

from hil.bus import BusSpec, open_bus
from hil.cell import CellSpec
from hil.clock import RealTimeClock, SteppedClock
from hil.device_side import DeviceSide
from hil.worlds import build_world


@dataclass
class NodeInfo:
    node_id: int
    kind: str
    protocol: str
    description_file: str


class Daemon:
    def __init__(self, bus: BusSpec, cell: CellSpec, stepped: bool, *,
                 record: str | Path | None = None, record_compression: str = "zstd",
                 record_metadata: dict | None = None, telemetry=None, seed: int = 0):
        self.spec = bus
        self.cell = cell
        self.clock = SteppedClock(cell.cycle_us) if stepped else RealTimeClock(cell.cycle_us)
        self.devices = cell.build(self.clock)
        self.world = build_world(cell.world, self.devices, seed, cell.world_params)
        self.side = DeviceSide(open_bus(bus), self.clock, self.devices,
                               self.world.step if self.world else None)
        self.stopped = threading.Event()
        self.recorder = None
        if record is not None:
            from hil.record import Recorder, base_metadata

            meta = base_metadata(cell=cell, stepped=stepped, bus=str(bus))
            meta.update(record_metadata or {})
            self.recorder = Recorder(record, compression=record_compression, metadata=meta)
            self.recorder.attach(self.side, str(bus))
            self.recorder.record_world(self.side)
        self.telemetry = None
        if telemetry is not None:
            from hil.services import start_device_telemetry

            self.telemetry = start_device_telemetry(telemetry, cell.name, self.side)

    def nodes(self) -> list[NodeInfo]:
        return [NodeInfo(d.node_id, d.kind, d.protocol, str(d.describe_file() or "-"))
                for d in self.side.devices]

    def start(self) -> None:
        self.side.start()

    def stop(self) -> None:
        if not self.stopped.is_set():
            self.stopped.set()
            try:
                self.side.stop()
            finally:
                if self.recorder is not None:
                    self.recorder.close()
                if self.telemetry is not None:
                    self.telemetry.close()

    def serve_forever(self, stop: threading.Event) -> None:
        self.start()
        try:
            while not stop.wait(0.2):
                pass
        finally:
            self.stop()
