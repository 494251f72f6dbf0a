"""The HIL daemon: hosts a cell's virtual devices on a bus until told to stop.

Hosts run elsewhere (another process on ``socketcan:vcan0``, or the same
process on an in-process bus). In stepped time the devices wait for the
host's SYNCs; in real time they run on the wall clock like real hardware.
With ``record`` every frame goes to an MCAP file (:mod:`hil.recording.recorder`),
finalised when the daemon stops (``hil up`` stops on SIGINT/SIGTERM). With
``telemetry`` (a :class:`hil.telemetry.TelemetryConfig`) it publishes over Zenoh.
In real time the device clock starts when the devices power on (t = 0 is their
boot-up), and :meth:`Daemon.timing_report` says how late the device side ran
(the ticker's lateness, CPU and overruns of ticks and SYNCs, each device's late or
skipped work) and :meth:`Daemon.timing_warning` warns when more than 0.1 % of them
overran; ``hil run --realtime`` reports the same (:func:`timing_report`).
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


def timing_report(side: DeviceSide) -> list[str]:
    """A real-time device side's account (``hil up`` and ``hil run --realtime`` print it when
    they stop): the ticker's line, then one line per device with late or skipped work; none
    in stepped time."""
    ticker = side.ticker
    if ticker is None:
        return []
    lines = [f"real-time ticker: {ticker.summary()}"]
    for device in side.devices:
        counts = device.timing_counts()
        if counts:
            lines.append(f"node {device.node_id} ({device.kind}) timing: "
                         + " ".join(f"{k}={v}" for k, v in counts.items()))
    return lines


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
        #: serves the device side to other processes on ``local:`` buses (hil.localbus)
        self.local_server = None
        if bus.kind == "local":
            from hil.bus import BusSpecError
            from hil.localbus import LocalBusError, LocalBusServer

            try:
                self.local_server = LocalBusServer(bus.channel, bus.port)
            except LocalBusError as err:
                raise BusSpecError(str(err)) from None
            device_bus = self.local_server.device_bus()
        else:
            device_bus = open_bus(bus)
        self.side = DeviceSide(device_bus, self.clock, self.devices,
                               self.world.step if self.world else None)
        self.stopped = threading.Event()
        self.recorder = None
        if record is not None:
            from hil.recording.metadata import base_metadata
            from hil.recording.recorder import Recorder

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
                if self.local_server is not None:
                    self.local_server.close()
                if self.recorder is not None:
                    self.recorder.close("stopped")  # a host may be mid-cycle
                if self.telemetry is not None:
                    self.telemetry.close()

    def timing_report(self) -> list[str]:
        """Real time: one line for the ticker's lateness account and one per device with
        late or skipped work (``hil up`` prints them when it stops); none in stepped time,
        where nothing is late by construction."""
        return timing_report(self.side)

    def timing_warning(self) -> str | None:
        """Real time: the warning line when more than 0.1 % of ticks and SYNCs overran."""
        return None if self.side.ticker is None else self.side.ticker.overrun_warning()

    def serve_forever(self, stop: threading.Event, on_ready=None) -> None:
        """Power the devices on, call ``on_ready()`` (their boot-up frames are out), serve
        until ``stop`` is set, then stop."""
        self.start()
        try:
            if on_ready is not None:
                on_ready()
            while not stop.wait(0.2):
                pass
        finally:
            self.stop()
