"""The ``hil`` command line (ARCHITECTURE.md, "Cells, scenarios, host loop").

    hil up     [--bus SPEC] [--cell FILE] [--stepped|--realtime] [--frame-log FILE]
               [--record FILE.mcap [--record-compression zstd|none]]
    hil run    SCENARIO [--stepped|--realtime] [--duration S] [--seed N] [--report DIR]
               [--bus SPEC] [--frame-log FILE] [--record FILE.mcap [--record-compression ...]]
    hil host   SCENARIO [--bus SPEC] [--stepped|--realtime] [--duration S] [--report DIR]
    hil nodes  [--cell FILE] [--params]
    hil replay FILE [--against devices|host] [--timing fast|original] [--scenario FILE]
               [--window-us N] [--max-chunk-mib N] [--max-record-mib N]
    hil dump   FILE [--cell FILE] [--limit N] [--max-chunk-mib N] [--max-record-mib N]
    hil sweep  SCENARIO [--set KEY=V1,V2,...] [--grid|--zip] [--seeds N] [--workers N]
               [--cluster ADDRESS] [--out DIR] [--resume DIR] ... (hil.sweep.command)

``hil host`` runs only a scenario's host program, against a daemon started with
``hil up --cell SCENARIO`` (a scenario file is also a cell file). Both default to
the local bus ``local:cell`` (hil.localbus: loopback TCP, no root), so a daemon
and a host in two terminals find each other with no flags.

Usage errors (bad flags, unknown bus spec, bad cell or scenario file, a
recording that is missing, in no known format or malformed: recordings are
untrusted, see hil.recording.mcap_reader and hil.recording.sources) exit with code 2 and a
message naming the file, key and accepted values, before anything runs:
``--duration`` is 0.001..86400 s (finite), ``--seed`` 0..2**32-1, and the
outputs (``--report DIR``, ``--frame-log FILE``, ``--record FILE``) are checked
writable at start (a missing ``--report`` directory is created at the end).
``hil replay`` exits 1 at the first divergence, 0 when the replay is clean.
``hil run --profile`` prints CPU per cycle by layer after the summary and adds
``profile.<layer>_us_per_cycle`` keys (and ``profile.total_us_per_cycle``,
``profile.unattributed_us_per_cycle``, ``profile.process_us_per_cycle``) to
metrics.json; without it they are absent (hil.profile).
``hil run --record`` and ``hil up --record`` finalise the MCAP file on SIGINT
and SIGTERM.
``hil up`` and ``hil run --realtime`` print the real-time account when they stop
(the ticker's ticks, lateness, CPU and overruns, the SYNCs handled and theirs, each
device's late or skipped work; hil.clock.Ticker) and warn on stderr when more than
0.1 % of the ticks and SYNCs overran.

``hil run``, ``hil host`` and ``hil replay`` show a progress bar (simulated
time, real-time factor, ETA) and spinners for slow set-up steps on stderr when
it is a terminal (hil.console; ``--progress``/``--no-progress`` or
``HIL_PROGRESS=1``/``0`` force it). The run summary gives run time (the
cycles) and set-up time (devices, world, host program) apart.
"""

from __future__ import annotations

import os

# Single-threaded BLAS (set before numpy loads; a user's own setting wins): the start-up
# algebra is small (H-infinity synthesis, ZOH maps), where OpenBLAS's thread pool costs
# 5x the CPU on a 2-core machine, and its idle workers spin after each call, which an
# idle real-time daemon paid as tens of per cent of a core.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import signal
import sys
import threading
from pathlib import Path

from hil.bus import ACCEPTED_FORMS, DEFAULT_BUS, BusSpecError, parse_bus_spec
from hil.cell import CellSpec, default_cell, parse_cell
from hil.config import (
    ConfigError,
    check_output_dir,
    check_output_file,
    check_value,
    flag_error,
    load_toml,
)
from hil.params import SEED
from hil.services import add_pause_flag, add_telemetry_flags, telemetry_config
from hil.sweep.command import add_cli as add_sweep_cli
from hil.telemetry.cli import add_cli as add_telemetry_cli

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Terminated(BaseException):
    """SIGTERM during ``hil run``: unwinds like Ctrl-C (not caught as an Exception by device
    handlers), so recordings are finalised."""


def _cell(path: str | None) -> CellSpec:
    if path is None:
        return default_cell()
    return parse_cell(load_toml(path), path)


def _scenario_seed(path: str | None) -> int:
    """A scenario file used as a cell seeds the world as ``hil run`` does (same frames)."""
    if path is None:
        return 0
    scenario = load_toml(path).get("scenario", {})
    if not isinstance(scenario, dict):
        raise ConfigError(path, "scenario", "must be a table")
    return check_value(path, "scenario.seed", scenario.get("seed", 0), SEED)


def _check_flags(args) -> None:
    """The flags every command shares, checked before anything starts: numbers in range,
    output paths writable (nothing is created here)."""
    if getattr(args, "duration", None) is not None:
        from hil.scenario import DURATION  # here: hil up has no --duration (start-up time)

        check_value(None, "--duration", args.duration, DURATION)
    if getattr(args, "seed", None) is not None:
        check_value(None, "--seed", args.seed, SEED)
    if getattr(args, "report", None) is not None:
        check_output_dir("--report", args.report)
    if getattr(args, "frame_log", None) is not None:
        check_output_file("--frame-log", args.frame_log, "frame log")
    if getattr(args, "record", None) is not None:
        check_output_file("--record", args.record, "recording")


def _print_nodes(nodes) -> None:
    nodes = list(nodes)
    width = max([len("protocol")] + [len(n.protocol) for n in nodes])
    print(f"{'node':<10}  {'kind':<14} {'protocol':<{width}} description file")
    for n in nodes:
        print(
            f"{n.node_id:>3} (0x{n.node_id:02X})  {n.kind:<14} {n.protocol:<{width}} "
            f"{n.description_file}"
        )


def cmd_nodes(args) -> int:
    from hil.clock import SteppedClock
    from hil.daemon import NodeInfo

    cell = _cell(args.cell)
    devices = cell.build(SteppedClock(cell.cycle_us))
    _print_nodes(NodeInfo.of(d) for d in sorted(devices, key=lambda d: d.node_id))
    if args.params:
        from hil.reference import node_parameters

        print("\n".join(["", *node_parameters(cell)]))
    return 0


def cmd_up(args) -> int:
    from hil.daemon import Daemon

    _check_flags(args)
    spec = parse_bus_spec(args.bus)
    cell = _cell(args.cell)
    stepped = args.mode == "stepped"
    record_metadata = None
    if args.record is not None:
        from hil.recording.metadata import base_metadata

        record_metadata = base_metadata(
            cell=cell,
            stepped=stepped,
            bus=str(spec),
            cell_file=args.cell,
            command_line=args.command_line,
        )
    seed = args.seed if args.seed is not None else _scenario_seed(args.cell)
    daemon = Daemon(
        spec,
        cell,
        stepped,
        record=args.record,
        record_compression=args.record_compression,
        record_metadata=record_metadata,
        telemetry=telemetry_config(args),
        seed=seed,
        keep_frames=args.frame_log is not None,
    )
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(
        f"hil daemon: cell {cell.name!r} on {spec}, "
        f"{'stepped' if stepped else 'real'} time, cycle {cell.cycle_us} us"
    )
    _print_nodes(daemon.nodes())
    if daemon.camera_endpoint is not None:
        print(f"camera frames over Zenoh on {daemon.camera.key} at {daemon.camera_endpoint}")
    if args.record is not None:
        print(f"recording every frame to {args.record}", flush=True)
    daemon.serve_forever(
        stop, on_ready=lambda: print("ready (SIGINT or SIGTERM to stop)", flush=True)
    )
    if daemon.frames is not None:
        Path(args.frame_log).write_text("".join(line + "\n" for line in daemon.frames))
    errors = daemon.side.dispatcher.errors
    print(
        f"hil daemon: stopped after {daemon.side.sync_count} SYNCs, "
        f"{daemon.side.dispatcher.frames_rx} frames in, {daemon.side.dispatcher.frames_tx} out, "
        f"{len(errors)} handler errors",
        flush=True,
    )
    for line in daemon.timing_report():
        print(f"hil daemon: {line}", flush=True)
    warning = daemon.timing_warning()
    if warning is not None:
        print(f"hil daemon: {warning}", file=sys.stderr, flush=True)
    if daemon.recorder is not None:
        print(f"wrote {args.record} ({daemon.recorder.stats['frames']} frames)", flush=True)
    return 0


def _run_progress(scenario):
    """The bar of a run on stderr (hil.console), or None when progress is off."""
    from hil.console import cycle_progress

    return cycle_progress(f"scenario {scenario.name}", scenario.cell.cycle_us * 1e-6)


def summary_line(name: str, result, mode: str) -> str:
    """Run time (the cycles) and set-up time (devices, world, host program) apart."""
    return (
        f"scenario {name}: {result.cycles} cycles, {result.simulated_s:.3f} s simulated "
        f"in {result.wall_s:.2f} s ({result.realtime_factor:.1f}x real time, {mode} time); "
        f"set-up {result.setup_s:.1f} s"
    )


#: a metric whose name ends so holds a CANopen code (EMCY error code, SDO abort code, the
#: PLC's stop cause): printed in hex as CiA 301 writes them; metrics.json keeps the number
CODE_METRIC_SUFFIXES = ("_cause", "_code")


def format_metric(name: str, value) -> str:
    """A metric as the run summary prints it: codes in hex (0xFF31), the rest as they are."""
    if (
        name.endswith(CODE_METRIC_SUFFIXES)
        and isinstance(value, int)
        and not isinstance(value, bool)
        and 0 <= value <= 0xFFFFFFFF
    ):
        return f"0x{value:04X}" if value <= 0xFFFF else f"0x{value:08X}"
    return str(value)


def _print_result(name: str, result, mode: str) -> None:
    print(summary_line(name, result, mode))
    width = max((len(k) for k in result.metrics), default=0)
    for key, value in result.metrics.items():
        print(f"  {key:<{width}}  {format_metric(key, value)}")
    for path in result.report_files:
        print(f"wrote {path}")


def cmd_host(args) -> int:
    from hil.host.runner import run_host
    from hil.scenario import load_scenario

    _check_flags(args)
    scenario = load_scenario(args.scenario)
    spec = parse_bus_spec(args.bus)
    config = telemetry_config(args)
    telemetry = None
    if config is not None:
        from hil.telemetry import Telemetry

        telemetry = Telemetry(config, scenario.cell.name)
    try:
        result = run_host(
            scenario,
            spec,
            stepped=args.mode == "stepped",
            duration_s=args.duration,
            report_dir=args.report,
            progress=_run_progress(scenario),
            telemetry=telemetry,
            start_paused=args.paused,
        )
    finally:
        if telemetry is not None:
            telemetry.close()
    _print_result(scenario.name, result, "real" if args.mode == "realtime" else "stepped")
    return 0


def cmd_run(args) -> int:
    from hil.scenario import load_scenario, run_scenario

    _check_flags(args)
    scenario = load_scenario(args.scenario)
    if args.bus is not None:
        spec = parse_bus_spec(args.bus)
        if not spec.in_process:
            raise BusSpecError(
                f"hil run needs an in-process bus, got {spec}; accepted forms: "
                "virtual:<channel>, inproc:<channel> (use hil up for SocketCAN)"
            )
    previous = None
    if args.record is not None and threading.current_thread() is threading.main_thread():

        def terminate(*_):
            raise _Terminated()

        previous = signal.signal(signal.SIGTERM, terminate)
    try:
        result = run_scenario(
            scenario,
            stepped=args.mode != "realtime",
            duration_s=args.duration,
            seed=args.seed,
            bus=args.bus,
            report_dir=args.report,
            keep_frames=args.frame_log is not None,
            progress=_run_progress(scenario),
            record=args.record,
            record_compression=args.record_compression,
            command_line=args.command_line,
            telemetry=telemetry_config(args),
            start_paused=args.paused,
            profile=args.profile,
        )
    except (KeyboardInterrupt, _Terminated) as err:
        from hil.console import end_bars

        end_bars()
        what = "SIGTERM" if isinstance(err, _Terminated) else "SIGINT"
        print(
            f"hil run: interrupted ({what})"
            + (f"; {args.record} finalised" if args.record else ""),
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    if args.frame_log is not None:
        Path(args.frame_log).write_text("".join(line + "\n" for line in result.frames))
    _print_result(scenario.name, result, "real" if args.mode == "realtime" else "stepped")
    for line in result.timing_lines:
        print(line)
    if result.timing_warning is not None:
        print(f"hil run: {result.timing_warning}", file=sys.stderr, flush=True)
    if result.profile is not None:
        print(f"profile: CPU per cycle by layer (hil.profile)\n{result.profile.table()}")
    if args.frame_log is not None:
        print(f"wrote {args.frame_log} ({len(result.frames)} frames)")
    if args.record is not None:
        print(f"wrote {args.record}")
    return 0


def _read_limits(args):
    """``--max-chunk-mib``/``--max-record-mib`` as limits (hil.recording.mcap_reader)."""
    from hil.recording.mcap_reader import ReadLimits

    for flag, value in (
        ("--max-chunk-mib", args.max_chunk_mib),
        ("--max-record-mib", args.max_record_mib),
    ):
        if not 0 < value < 1 << 20:
            raise flag_error(flag, f"expected a size in MiB > 0, got {value:g}")
    return ReadLimits(round(args.max_chunk_mib * (1 << 20)), round(args.max_record_mib * (1 << 20)))


def _add_read_limit_flags(parser) -> None:
    from hil.recording.mcap_reader import MAX_CHUNK_BYTES, MAX_RECORD_BYTES

    parser.add_argument(
        "--max-chunk-mib",
        type=float,
        default=MAX_CHUNK_BYTES / (1 << 20),
        metavar="N",
        help="refuse MCAP chunks that inflate past N MiB (default: %(default)g)",
    )
    parser.add_argument(
        "--max-record-mib",
        type=float,
        default=MAX_RECORD_BYTES / (1 << 20),
        metavar="N",
        help="refuse any other record longer than N MiB (default: %(default)g)",
    )


def cmd_replay(args) -> int:
    from hil.recording.replay import main_replay

    if args.window_us is not None and args.window_us < 0:
        raise flag_error("--window-us", f"expected an integer >= 0, got {args.window_us}")
    args.limits = _read_limits(args)
    return main_replay(args)


def cmd_dump(args) -> int:
    from hil.recording.dump import dump

    if args.limit is not None and args.limit < 0:
        raise flag_error("--limit", f"expected an integer >= 0, got {args.limit}")
    try:
        dump(args.file, cell_file=args.cell, limit=args.limit, limits=_read_limits(args))
    except BrokenPipeError:  # hil dump FILE | head: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _add_record_flags(parser) -> None:
    parser.add_argument(
        "--record",
        metavar="FILE.mcap",
        help="record every frame (both directions, device and wall time), "
        "host values and run metadata to an MCAP file (see README, "
        "'Recording and replay')",
    )
    parser.add_argument(
        "--record-compression",
        choices=("zstd", "none"),
        default="zstd",
        help="chunk compression of the recording (default zstd)",
    )


def _add_progress_flags(parser) -> None:
    show = parser.add_mutually_exclusive_group()
    show.add_argument(
        "--progress",
        dest="progress",
        action="store_const",
        const=True,
        help="show the progress bar on stderr even when it is not a terminal",
    )
    show.add_argument(
        "--no-progress",
        dest="progress",
        action="store_const",
        const=False,
        help="no progress bar (default: shown when stderr is a terminal; "
        "HIL_PROGRESS=1/0 does the same)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        description="Hardware-in-the-loop fieldbus stack: virtual CANopen devices, "
        "host drivers, stepped and real time.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bus_help = f"bus spec: {', '.join(ACCEPTED_FORMS)}"

    up = sub.add_parser(
        "up",
        help="host the cell's virtual devices on a bus (the daemon)",
        description="Host the cell's virtual devices until SIGINT/SIGTERM.",
    )
    up.add_argument("--bus", default=DEFAULT_BUS, help=f"{bus_help} (default {DEFAULT_BUS})")
    up.add_argument(
        "--cell",
        help="cell or scenario file (TOML); default: every device kind at its default node IDs",
    )
    mode = up.add_mutually_exclusive_group()
    mode.add_argument(
        "--stepped",
        dest="mode",
        action="store_const",
        const="stepped",
        help="devices advance one cycle per SYNC received",
    )
    mode.add_argument(
        "--realtime",
        dest="mode",
        action="store_const",
        const="realtime",
        help="devices run on the wall clock (default)",
    )
    up.add_argument(
        "--frame-log",
        metavar="FILE",
        help="on shutdown, write every frame the device side saw (device time)",
    )
    up.add_argument(
        "--seed",
        type=int,
        help="random seed of the world, 0..2**32-1 (default: "
        "the scenario file's [scenario] seed, else 0)",
    )
    _add_record_flags(up)
    add_telemetry_flags(up)
    up.set_defaults(mode="realtime", func=cmd_up)

    run = sub.add_parser(
        "run",
        help="run a scenario (devices and host in one process)",
        description="Run a scenario on the in-process bus and print its metrics.",
    )
    run.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/tentacle.toml")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument(
        "--stepped",
        dest="mode",
        action="store_const",
        const="stepped",
        help="SYNC-stepped time, as fast as the CPU allows (default)",
    )
    mode.add_argument(
        "--realtime",
        dest="mode",
        action="store_const",
        const="realtime",
        help="wall-clock time, SYNC every cycle period",
    )
    run.add_argument(
        "--duration", type=float, help="simulated seconds, 0.001..86400 (default: the scenario's)"
    )
    run.add_argument("--seed", type=int, help="random seed, 0..2**32-1 (default: the scenario's)")
    run.add_argument("--report", metavar="DIR", help="write DIR/metrics.json and PNG plots")
    run.add_argument("--bus", help="in-process bus spec (default: a private inproc: channel)")
    run.add_argument(
        "--frame-log",
        metavar="FILE",
        help="write every frame (device time, direction, id#data) to FILE",
    )
    run.add_argument(
        "--profile",
        action="store_true",
        help="measure CPU per cycle by layer (bus, dispatch, device base, PDO, "
        "each device kind's firmware and plant, world, host loop, drivers, "
        "program); print the table after the summary and add "
        "profile.<layer>_us_per_cycle keys to metrics.json",
    )
    _add_record_flags(run)
    add_telemetry_flags(run)
    add_pause_flag(run)
    _add_progress_flags(run)
    run.set_defaults(mode="stepped", func=cmd_run)

    host = sub.add_parser(
        "host",
        help="run only a scenario's host program against a daemon",
        description="Run a scenario's host program against devices served "
        "by `hil up --cell SCENARIO` elsewhere.",
    )
    host.add_argument("scenario", help="scenario file (TOML)")
    host.add_argument("--bus", default=DEFAULT_BUS, help=f"{bus_help} (default {DEFAULT_BUS})")
    mode = host.add_mutually_exclusive_group()
    mode.add_argument(
        "--stepped",
        dest="mode",
        action="store_const",
        const="stepped",
        help="send SYNC as soon as the cycle's TPDOs are in (default; start the "
        "daemon with --stepped too)",
    )
    mode.add_argument(
        "--realtime",
        dest="mode",
        action="store_const",
        const="realtime",
        help="SYNC every cycle period of wall time",
    )
    host.add_argument(
        "--duration", type=float, help="simulated seconds, 0.001..86400 (default: the scenario's)"
    )
    host.add_argument("--report", metavar="DIR", help="write DIR/metrics.json and PNG plots")
    add_telemetry_flags(host)
    add_pause_flag(host)
    _add_progress_flags(host)
    host.set_defaults(mode="stepped", func=cmd_host)
    add_telemetry_cli(sub)

    nodes = sub.add_parser(
        "nodes",
        help="list the cell's nodes and their EDS files",
        description="List node ID, kind, protocol and EDS file of each node.",
    )
    nodes.add_argument("--cell", help="cell file (TOML)")
    nodes.add_argument(
        "--params",
        action="store_true",
        help="also each node's parameters: the cell's value, the default, what "
        "it accepts (the full reference: docs/PARAMETERS.md)",
    )
    nodes.set_defaults(func=cmd_nodes)

    replay = sub.add_parser(
        "replay",
        help="replay a recording against the devices or the host program",
        description="Re-inject one side of a recording and compare the other side frame by "
        "frame. --against devices: the recorded host frames drive the virtual "
        "devices, their frames are compared with the recorded ones. --against "
        "host: the recorded device frames drive the scenario's host program, its "
        "frames are compared with the recorded ones. Stepped recordings compare "
        "exactly (frames, order, virtual time); real-time ones by content and "
        "order within a window. Exit 0: clean; 1: divergence (the first is "
        "reported); 2: usage error.",
        epilog="FILE: .mcap (hil run/up --record) or a python-can log: .log (candump), .asc, "
        ".blf, .csv, .trc, .mf4, .db",
    )
    replay.add_argument("file", metavar="FILE", help="recording to replay")
    replay.add_argument(
        "--against",
        choices=("devices", "host"),
        default="devices",
        help="the side that runs again (default devices)",
    )
    replay.add_argument(
        "--timing",
        choices=("fast", "original"),
        default="fast",
        help="fast: as fast as the CPU allows (default); original: at the recorded pace",
    )
    replay.add_argument(
        "--scenario",
        metavar="FILE",
        help="scenario to rebuild (default: the one the recording names; "
        "needed for python-can logs)",
    )
    replay.add_argument(
        "--window-us",
        type=int,
        metavar="N",
        help="real-time recordings: tolerance window in us (default: 20 ms "
        "or two cycle periods, whichever is longer)",
    )
    _add_read_limit_flags(replay)
    _add_progress_flags(replay)
    replay.set_defaults(func=cmd_replay)

    dump = sub.add_parser(
        "dump",
        help="print a recording decoded (like candump, with CANopen meaning)",
        description="Print every frame of a recording with its meaning: NMT, SYNC, EMCY, "
        "PDOs by EDS mapping, SDO, heartbeat.",
        epilog="FILE: .mcap or a python-can log (.log, .asc, .blf, ...)",
    )
    dump.add_argument("file", metavar="FILE", help="recording to print")
    dump.add_argument(
        "--cell",
        "--scenario",
        dest="cell",
        metavar="FILE",
        help="cell or scenario file giving the nodes' device kinds (default: "
        "the recording's metadata)",
    )
    dump.add_argument("--limit", type=int, metavar="N", help="print at most N frames")
    _add_read_limit_flags(dump)
    dump.set_defaults(func=cmd_dump)
    add_sweep_cli(sub)
    return parser


def _usage_errors() -> tuple[type[Exception], ...]:
    """The errors that are a usage error (exit 2). Imported only when an exception reaches
    ``main`` (an except clause's tuple is evaluated then): ``hil up`` does not load the
    recording modules to start."""
    from hil.recording.mcap_reader import RecordingFormatError
    from hil.recording.recorder import RecordError
    from hil.recording.sources import ReplayUsageError

    return (ConfigError, BusSpecError, ReplayUsageError, RecordError, RecordingFormatError)


def _telemetry_errors() -> tuple[type[Exception], ...]:
    """TelemetryError, if telemetry was loaded (else none can have been raised)."""
    session = sys.modules.get("hil.telemetry.session")
    return () if session is None else (session.TelemetryError,)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.command_line = ["hil", *(sys.argv[1:] if argv is None else argv)]
    from hil.console import end_bars, force_progress

    force_progress(getattr(args, "progress", None))
    try:
        return args.func(args)
    except _usage_errors() as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except _telemetry_errors() as err:  # e.g. a telemetry or control endpoint already in use
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        end_bars()
        print("hil: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        force_progress(None)  # the flag is this command's, not the process's


if __name__ == "__main__":
    sys.exit(main())
