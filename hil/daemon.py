"""The HIL daemon: hosts a cell's virtual devices on a bus until told to stop.

Hosts run elsewhere (another process on ``socketcan:vcan0``: ``hil up``) or in the
same process on an in-process bus (``hil run``: a Daemon and the host runner). In
stepped time the devices wait for the host's SYNCs; in real time they run on the wall
clock like real hardware. The daemon is the one place that wires the services around a
device side: with ``record`` every frame goes to an MCAP file
(:mod:`hil.recording.recorder`), finalised when the daemon stops (``hil up`` stops on
SIGINT/SIGTERM); with ``telemetry`` (a :class:`hil.telemetry.TelemetryConfig`) it
publishes over Zenoh; a world with a camera (``[world.camera]``) gets it wired here too
(its frames over Zenoh, ``camera_endpoint``, and into the recording); with
``keep_frames`` it keeps a frame log (``frames``). It keeps the run's physical truth
(``truth``, a :class:`hil.host.truth.TruthLog`: the world's ``truth()`` after each
cycle), which host metrics read after the run.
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
from hil.host.truth import TruthLog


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
            lines.append(
                f"node {device.node_id} ({device.kind}) timing: "
                + " ".join(f"{k}={v}" for k, v in counts.items())
            )
    return lines


@dataclass
class NodeInfo:
    """One line of ``hil nodes`` and of ``hil up``'s start-up listing."""

    node_id: int
    kind: str
    protocol: str
    description_file: str

    @classmethod
    def of(cls, device) -> NodeInfo:
        return cls(device.node_id, device.kind, device.protocol, str(device.describe_file() or "-"))


def frame_line(t_us: int, direction: str, can_id: int, data: bytes) -> str:
    """One line of a frame log: device time (µs), rx/tx as the device side sees it, id#data."""
    return f"{t_us} {direction} {can_id:03X}#{data.hex()}"


class Daemon:
    """A cell's device side on ``bus`` and the services around it (see the module).

    ``bus_label``: the bus's name in the recording (default: the spec)."""

    def __init__(
        self,
        bus: BusSpec,
        cell: CellSpec,
        stepped: bool,
        *,
        record: str | Path | None = None,
        record_compression: str = "zstd",
        record_metadata: dict | None = None,
        telemetry=None,
        seed: int = 0,
        keep_frames: bool = False,
        bus_label: str | None = None,
    ):
        self.spec = bus
        self.cell = cell
        self.clock = SteppedClock(cell.cycle_us) if stepped else RealTimeClock(cell.cycle_us)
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
        self.side: DeviceSide = cell.build_side(device_bus, self.clock, seed)
        self.devices = self.side.devices
        self.world = self.side.world
        self.stopped = threading.Event()
        #: the world's truth after each cycle (empty without a world)
        self.truth = TruthLog()
        if self.world is not None:
            world_truth, truth = self.side.world_truth, self.truth
            self.side.cycle_observers.append(
                lambda now_us: truth.append(now_us * 1e-6, world_truth(now_us))
            )
        #: the frame log (:func:`frame_line`), with ``keep_frames``
        self.frames: list[str] | None = None
        if keep_frames:
            frames = self.frames = []
            self.side.dispatcher.taps.append(lambda *frame: frames.append(frame_line(*frame)))
        self.telemetry = self.recorder = self.camera = None
        #: the Zenoh endpoint the world's camera publishes on (None: no camera)
        self.camera_endpoint: str | None = None
        try:
            if self.world is not None and self.world.camera_params is not None:
                self._start_camera(seed)
            if telemetry is not None:
                from hil.services import start_device_telemetry

                self.telemetry = start_device_telemetry(telemetry, cell.name, self.side)
            if record is not None:
                self.recorder = self._recorder(
                    record,
                    record_compression,
                    record_metadata,
                    str(bus) if bus_label is None else bus_label,
                )
        except BaseException:
            self.stop()  # what was opened is closed again; nothing was recorded
            raise

    def _start_camera(self, seed: int) -> None:
        """The world's camera (:mod:`hil.worlds.camera`): after each SYNC's step it may
        expose a frame, and the frames whose latency has passed are published over Zenoh
        (:mod:`hil.telemetry.camera`) and recorded (``/camera/<name>``)."""
        from hil.telemetry.camera import CameraPublisher
        from hil.worlds.camera import TipCamera

        params = self.world.camera_params
        camera = TipCamera(params, self.cell.cycle_us, seed, self.world.camera_point_m)
        self.camera = CameraPublisher(params["listen"], self.cell.name, camera.name, params)
        self.camera_endpoint = self.camera.endpoint
        self._camera_writer = None
        publisher = self.camera

        def on_cycle(now_us: int) -> None:
            for observation in camera.step(now_us):
                publisher.publish(observation)
                if self._camera_writer is not None:
                    self._camera_writer(observation.due_us * 1000, observation.encode())

        self.side.cycle_observers.append(on_cycle)

    def _recorder(self, path, compression: str, metadata: dict | None, label: str):
        from hil.recording.metadata import base_metadata
        from hil.recording.recorder import Recorder

        meta = base_metadata(cell=self.cell, stepped=self.clock.stepped, bus=label)
        meta.update(metadata or {})
        recorder = Recorder(path, compression=compression, metadata=meta)
        recorder.attach(self.side, label)
        recorder.record_world(self.side)
        if self.world is not None:
            recorder.record_truth(self.side, self.world)
        if self.camera is not None:
            from hil.recording.schemas import CAMERA_SCHEMA, CAMERA_SCHEMA_NAME

            name = self.world.camera_params["name"]
            self._camera_writer = recorder.channel(
                f"/camera/{name}", CAMERA_SCHEMA_NAME, CAMERA_SCHEMA
            )
        return recorder

    def nodes(self) -> list[NodeInfo]:
        return [NodeInfo.of(d) for d in self.side.devices]

    def start(self) -> None:
        self.side.start()
        if self.local_server is not None and self.side.ticker is not None:
            # real time: the local bus tells the account when each client frame was read
            self.local_server.account = self.side.ticker

    def stop(self, recording_end: str | None = "stopped") -> None:
        """Stop the devices and the services; ``recording_end`` is how the recording ends
        (:data:`hil.recording.schemas.RECORDING_ENDS`; None: complete, or interrupted
        while an exception unwinds)."""
        if not self.stopped.is_set():
            self.stopped.set()
            try:
                try:
                    # the local bus server first: host frames still queued in its connections
                    # would otherwise reach devices whose bus is already shut down (a JR3
                    # took the failed send for a watchdog reset and lost its timing account)
                    if self.local_server is not None:
                        self.local_server.close()
                finally:
                    self.side.stop()
            finally:
                if self.recorder is not None:
                    self.recorder.close(recording_end)  # "stopped": a host may be mid-cycle
                if self.telemetry is not None:
                    self.telemetry.close()
                if self.camera is not None:
                    self.camera.close()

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
            # no polling (an idle daemon wakes only for its devices): a signal handler that
            # sets ``stop`` ends the wait (lock waits are interruptible on POSIX)
            stop.wait()
        finally:
            self.stop()
