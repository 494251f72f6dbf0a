"""Scenarios: a cell, a host program and a schedule, run in one process; and their reports.

A scenario file has ``[scenario]`` (name, program, duration_s, seed), the cell
tables of ``hil.cell`` (``[cell]``, ``[[device]]``) and the program's own
tables (validated by the program). Everything is checked before anything
starts. :func:`run_scenario` is ``hil run``: an in-process :class:`hil.daemon.Daemon`
(the device side with its recorder and telemetry) and the host runner (:func:`run_host`)
on one bus (the lean in-process bus by default); it runs the host loop for the
duration and returns the metrics the program computed from the run.
"""

from __future__ import annotations

import json
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from hil.bus import open_network, parse_bus_spec
from hil.cell import CellSpec, parse_cell
from hil.config import REQUIRED, ConfigError, check_table, load_toml
from hil.console import setup_step
from hil.daemon import Daemon
from hil.host.loop import HostLoop
from hil.params import SEED, Param, shown

#: the host loop calls its progress callback every this many cycles (the bar throttles itself)
PROGRESS_EVERY = 50
#: simulated seconds of a run (``[scenario] duration_s`` and ``--duration``): one day at most
DURATION = Param(float, REQUIRED, 0.001, 86_400.0, unit="s", doc="simulated duration")

SCENARIO_SCHEMA = {
    "name": (str, REQUIRED),
    "description": (str, ""),
    "program": (str, REQUIRED),
    "duration_s": DURATION,
    "seed": SEED,
}


@dataclass
class Scenario:
    path: Path
    name: str
    description: str
    program: str
    duration_s: float
    seed: int
    cell: CellSpec
    program_config: dict = field(default_factory=dict)


def programs() -> dict:
    from hil.host.programs import (cell_safety, current_loop, ft_redundancy, impedance,
                              jr3_payload, tentacle)

    return {"cell_safety": cell_safety.CellSafetyProgram,
            "current_loop": current_loop.CurrentLoopProgram,
            "ft_redundancy": ft_redundancy.FtRedundancyProgram,
            "impedance": impedance.ImpedanceProgram,
            "jr3_payload": jr3_payload.Jr3PayloadProgram,
            "tentacle": tentacle.TentacleProgram}


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    data = load_toml(path)
    table = check_table(path, "scenario", data.get("scenario", {}), SCENARIO_SCHEMA)
    registry = programs()
    if table["program"] not in registry:
        raise ConfigError(path, "scenario.program", f"unknown program {shown(table['program'])}; "
                                                    f"accepted values: {', '.join(registry)}")
    program_cls = registry[table["program"]]
    known = {"scenario", "cell", "device", "world", *program_cls.TABLES}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(path, unknown[0], f"unknown table; accepted: {', '.join(sorted(known))}")
    cell = parse_cell(data, path)
    program_config = program_cls.parse(path, data, cell)
    return Scenario(path, table["name"], table["description"], table["program"],
                    table["duration_s"], table["seed"], cell, program_config)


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


def run_scenario(scenario: Scenario, *, stepped: bool = True, duration_s: float | None = None,
                 seed: int | None = None, bus: str | None = None,
                 report_dir: str | Path | None = None, keep_frames: bool = False,
                 progress=None, record: str | Path | None = None,
                 record_compression: str = "zstd",
                 command_line: list[str] | None = None, telemetry=None,
                 start_paused: bool = False, profile: bool = False) -> RunResult:
    """Run devices and host in one process; returns metrics computed from the run.

    ``record``: write every frame (both directions, device and wall time), the
    host program's values and a metadata record to this MCAP file
    (:mod:`hil.recording.recorder`); the file is finalised even when the run is
    interrupted (KeyboardInterrupt, SystemExit). Frames are recorded on bus
    ``inproc:<cell name>`` unless ``bus`` names one. ``telemetry``: a
    :class:`hil.telemetry.TelemetryConfig` to publish the run over Zenoh;
    ``start_paused`` (with telemetry control on): wait for ``@control/pause`` or
    ``@control/step`` before the first cycle. ``profile``: measure CPU per cycle by
    layer (:mod:`hil.profile`; the result's ``profile``, and ``profile.*`` keys in
    metrics.json); the frames are the same. In real time the result's ``timing``,
    ``timing_lines`` and ``timing_warning`` are the device side's account at stop
    (:class:`hil.clock.Ticker`), as ``hil up`` reports it.
    """
    setup_started = time.perf_counter()
    spec = parse_bus_spec(bus or f"inproc:run-{uuid.uuid4().hex[:8]}")
    cell = scenario.cell
    seed = scenario.seed if seed is None else seed
    metadata = label = None
    if record is not None:
        from hil.recording.metadata import base_metadata

        label = str(spec) if bus else f"inproc:{cell.name}"
        metadata = base_metadata(cell=cell, stepped=stepped, bus=label,
                                 command_line=command_line, scenario=scenario, seed=seed,
                                 duration_s=duration_s)
    with setup_step(f"building cell {cell.name}"):
        daemon = Daemon(spec, cell, stepped, record=record, record_compression=record_compression,
                        record_metadata=metadata, bus_label=label, telemetry=telemetry,
                        seed=seed, keep_frames=keep_frames)
    side = daemon.side
    result = None
    try:
        daemon.start()
        profiler = None
        if profile:
            from hil.profile import Profiler

            profiler = Profiler()
            profiler.attach_device_side(side)
        try:  # MERGE: pass truth=daemon.truth once run_host takes it (hil/host/runner.py)
            result = run_host(scenario, spec, stepped=stepped, duration_s=duration_s,
                              report_dir=report_dir, progress=progress, world=daemon.world,
                              recorder=daemon.recorder, telemetry=daemon.telemetry,
                              start_paused=start_paused, setup_started=setup_started,
                              profiler=profiler)
        finally:
            if profiler is not None:
                profiler.restore()
        errors = side.dispatcher.errors
        if errors.count:
            raise RuntimeError(f"device side raised {errors.count} handler errors; first:\n"
                               f"{errors.first}")
        result.frames = daemon.frames
        return result
    finally:
        daemon.stop(recording_end=None)  # complete, or interrupted while an exception unwinds
        if side.ticker is not None and result is not None:  # real time: the account at stop
            result.timing = side.ticker.counts()
            result.timing_lines = daemon.timing_report()
            result.timing_warning = daemon.timing_warning()


def build_host(scenario: Scenario, network, *, stepped: bool, world=None):
    """The scenario's host loop and program on a host-side ``canopen.Network`` (not set up)."""
    loop = HostLoop(network, scenario.cell.cycle_us, stepped)
    program = programs()[scenario.program](scenario.program_config, network, loop, world=world)
    return loop, program


def host_cycles(scenario: Scenario, duration_s: float | None) -> int:
    duration = scenario.duration_s if duration_s is None else duration_s
    return max(1, round(duration * 1e6 / scenario.cell.cycle_us))


def run_host(scenario: Scenario, bus, *, stepped: bool = True, duration_s: float | None = None,
             report_dir: str | Path | None = None, progress=None, world=None,
             recorder=None, telemetry=None, start_paused: bool = False,
             setup_started: float | None = None, profiler=None) -> RunResult:
    """Run only the scenario's host program against devices on ``bus`` (in-process or a
    daemon elsewhere). Without the world (a remote daemon) the metrics that need the
    physical truth are left out. ``recorder`` (a :class:`hil.recording.recorder.Recorder`) gets the
    program's ``host_values()`` every cycle, if it has them; ``telemetry`` (an open
    :class:`hil.telemetry.Telemetry`) publishes them. ``progress(done, total)`` is called
    every :data:`PROGRESS_EVERY` cycles and at the end; ``setup_started``
    (``time.perf_counter()``) is when set-up began, for the result's ``setup_s``;
    ``profiler`` (a :class:`hil.profile.Profiler`) is attached to the host side after the
    program's set-up and brackets the cycles; its report is the result's ``profile`` and
    its ``profile.*`` keys go into metrics.json (not into the result's ``metrics``)."""
    if setup_started is None:
        setup_started = time.perf_counter()
    network = open_network(bus)
    try:
        loop, program = build_host(scenario, network, stepped=stepped, world=world)
        control = None
        if telemetry is not None:
            from hil.services import publish_host_values, serve_host_control

            publish_host_values(telemetry, loop, program)
            control = serve_host_control(telemetry, program, start_paused)
        if recorder is not None and hasattr(program, "host_values"):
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
            if profiler is not None:
                report = profiler.end(n_cycles)
                profiler.restore()
        if progress is not None:
            progress(n_cycles, n_cycles)
        metrics = program.metrics()
        files: list[Path] = []
        if report_dir is not None:
            report_dir = Path(report_dir)
            report_dir.mkdir(parents=True, exist_ok=True)
            written = metrics if report is None else {**metrics, **report.metrics()}
            (report_path := report_dir / "metrics.json").write_text(
                json.dumps(written, indent=2, sort_keys=True))
            files = [report_path, *program.plots(report_dir)]
        return RunResult(metrics, n_cycles, n_cycles * scenario.cell.cycle_us * 1e-6, wall, None,
                         files, setup_s=t0 - setup_started, profile=report, cpu_s=cpu)
    finally:
        network.disconnect()
