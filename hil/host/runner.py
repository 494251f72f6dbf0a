"""The host runner: a scenario's host program on a bus, cycle by cycle, and its report.

:func:`run_host` runs the program against devices on any bus (the in-process
device side of ``hil run``, or a daemon elsewhere for ``hil host``); the
metrics that need the physical truth read the ``truth`` log, left empty when
the world is not in this process. ``scenario`` is a loaded :class:`hil.scenario.Scenario`
(its cell's cycle, its program and the program's config).

The cycles run with the heap as set-up left it frozen (``gc.freeze``): a full collection
in the middle of the run then walks only what the cycles allocated, not the libraries,
designs and dictionaries of set-up (a full collection of everything took 60-140 ms in a
process that had run other scenarios before: a sweep worker, bench_scenarios). The heap
is unfrozen when the cycles end, so a reused process collects what a point left behind.
"""

from __future__ import annotations

import gc
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from hil.bus import open_network
from hil.console import setup_step
from hil.host.loop import HostLoop
from hil.host.programs import PROGRAMS
from hil.host.truth import TruthLog

from hil.host.program import HostProgram

#: the host loop calls its progress callback every this many cycles (the bar throttles itself)
PROGRESS_EVERY = 50


@dataclass
class RunResult:
    metrics: dict
    cycles: int
    simulated_s: float
    wall_s: float
    frames: list[str] | None
    report_files: list[Path]
    #: wall seconds from the start of set-up (devices, world, host program) to the first cycle
    setup_s: float = 0.0
    #: per-layer CPU per cycle (a :class:`hil.profile.ProfileReport`), only with ``profile``
    profile: object = None
    #: process CPU seconds of the cycles (all threads of the process)
    cpu_s: float = 0.0
    #: real time: the device side's account (:meth:`hil.clock.Ticker.counts`; None stepped)
    timing: dict | None = None
    #: real time: its lines, as ``hil up`` prints them (:func:`hil.daemon.timing_report`)
    timing_lines: list[str] = field(default_factory=list)
    #: real time: the overrun warning (more than 0.1 % of ticks and SYNCs), else None
    timing_warning: str | None = None

    @property
    def realtime_factor(self) -> float:
        return 0.0 if self.wall_s <= 0 else self.simulated_s / self.wall_s


def build_host(scenario, network, *, stepped: bool) -> tuple[HostLoop, HostProgram]:
    """The scenario's host loop and program on a host-side ``canopen.Network`` (not set up)."""
    loop = HostLoop(network, scenario.cell.cycle_us, stepped)
    program = PROGRAMS[scenario.program](scenario.program_config, network, loop)
    return loop, program


def host_cycles(scenario, duration_s: float | None) -> int:
    duration = scenario.duration_s if duration_s is None else duration_s
    return max(1, round(duration * 1e6 / scenario.cell.cycle_us))


def run_host(
    scenario,
    bus,
    *,
    stepped: bool = True,
    duration_s: float | None = None,
    report_dir: str | Path | None = None,
    progress=None,
    truth: TruthLog | None = None,
    recorder=None,
    telemetry=None,
    start_paused: bool = False,
    setup_started: float | None = None,
    profiler=None,
    camera_endpoint: str | None = None,
) -> RunResult:
    """Run only the scenario's host program against devices on ``bus`` (in-process or a
    daemon elsewhere). ``truth``: the world's recorded truth stream, filled while the
    run goes on and read by the program's metrics after it; without it (a remote daemon)
    the metrics that need the physical truth are left out. ``recorder`` (a
    :class:`hil.recording.record.Recorder`) gets the
    program's ``host_values()`` every cycle, if it has them; ``telemetry`` (an open
    :class:`hil.telemetry.Telemetry`) publishes them. ``progress(done, total)`` is called
    every :data:`PROGRESS_EVERY` cycles and at the end; ``setup_started``
    (``time.perf_counter()``) is when set-up began, for the result's ``setup_s``;
    ``profiler`` (a :class:`hil.profile.Profiler`) is attached to the host side after the
    program's set-up and brackets the cycles; its report is the result's ``profile`` and
    its ``profile.*`` keys go into metrics.json (not into the result's ``metrics``).
    ``camera_endpoint``: where the in-process daemon's camera publishes (``hil run``); a
    program with ``attach_camera`` gets a Zenoh subscriber to it (else to its configured
    endpoint, :func:`camera_endpoint_of`)."""
    if setup_started is None:
        setup_started = time.perf_counter()
    network = open_network(bus)
    camera = None
    try:
        loop, program = build_host(scenario, network, stepped=stepped)
        if hasattr(program, "attach_camera"):
            from hil.services import open_camera

            endpoint = camera_endpoint or camera_endpoint_of(scenario)
            with setup_step(f"connecting to the camera at {endpoint}"):
                camera = open_camera(endpoint, scenario.cell.name, program.camera_name)
                program.attach_camera(camera)
        control = None
        if telemetry is not None:
            from hil.services import publish_host_values, serve_host_control

            publish_host_values(telemetry, loop, program)
            control = serve_host_control(telemetry, program, start_paused)
        if recorder is not None:
            write = recorder.host_values_writer()
            loop.observers.append(lambda cycle, t_s: write(cycle, t_s, program.host_values()))
        with setup_step(f"setting up {scenario.program} (host program)"):
            program.setup()
        n_cycles = host_cycles(scenario, duration_s)
        report = None
        if profiler is not None:
            profiler.attach_host(loop, program, network)
            profiler.begin()
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        gc.freeze()  # set-up's objects out of the collector's way for the cycles (see below)
        try:
            for k in range(n_cycles):
                if control is not None:
                    control.wait_turn()
                loop.step(program.update)
                if progress is not None and k % PROGRESS_EVERY == 0:
                    progress(k, n_cycles)
            wall = time.perf_counter() - t0
            cpu = time.process_time() - cpu0
        finally:
            gc.unfreeze()
            if profiler is not None:
                report = profiler.end(n_cycles)
                profiler.restore()
        if progress is not None:
            progress(n_cycles, n_cycles)
        truth = TruthLog() if truth is None else truth
        metrics = program.metrics(truth)
        files: list[Path] = []
        if report_dir is not None:
            report_dir = Path(report_dir)
            report_dir.mkdir(parents=True, exist_ok=True)
            written = metrics if report is None else {**metrics, **report.metrics()}
            (report_path := report_dir / "metrics.json").write_text(
                json.dumps(written, indent=2, sort_keys=True)
            )
            files = [report_path, *program.plots(report_dir, truth)]
        return RunResult(
            metrics,
            n_cycles,
            n_cycles * scenario.cell.cycle_us * 1e-6,
            wall,
            None,
            files,
            setup_s=t0 - setup_started,
            profile=report,
            cpu_s=cpu,
        )
    finally:
        if camera is not None:
            camera.close()
        network.disconnect()


def camera_endpoint_of(scenario) -> str:
    """Where a host in another process finds the scenario's camera: ``[program]
    camera_connect``, else ``[world.camera] listen`` when it names a fixed port."""
    config = scenario.program_config
    if config.get("camera_connect"):
        return config["camera_connect"]
    listen = scenario.cell.world_params["camera"]["listen"]
    if listen.endswith(":0"):
        from hil.config import ConfigError

        raise ConfigError(
            scenario.path,
            "world.camera.listen",
            f"{listen} (a port chosen at start) is known only to an in-process daemon; "
            "give a fixed port, or [program] camera_connect",
        )
    return listen.replace("0.0.0.0", "127.0.0.1")
