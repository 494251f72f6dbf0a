"""The ``hil`` command line (ARCHITECTURE.md, "Cells, scenarios, host loop").

    hil up    [--bus SPEC] [--cell FILE] [--stepped|--realtime]
    hil run   SCENARIO [--stepped|--realtime] [--duration S] [--seed N] [--report DIR]
              [--bus SPEC] [--frame-log FILE]
    hil host  SCENARIO --bus SPEC [--stepped|--realtime] [--duration S] [--report DIR]
    hil nodes [--cell FILE]

``hil host`` runs only a scenario's host program, against a daemon started with
``hil up --cell SCENARIO`` (a scenario file is also a cell file).

Usage errors (bad flags, unknown bus spec, bad cell or scenario file) exit
with code 2 and a message naming the file, key and accepted values.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from hil.bus import ACCEPTED_FORMS, DEFAULT_BUS, BusSpecError, parse_bus_spec
from hil.cell import CellSpec, default_cell, parse_cell
from hil.config import ConfigError, load_toml

EXIT_USAGE = 2


def _cell(path: str | None) -> CellSpec:
    if path is None:
        return default_cell()
    return parse_cell(load_toml(path), path)


def _print_nodes(nodes) -> None:
    print(f"{'node':>6}  {'kind':<14} {'protocol':<34} description file")
    for n in nodes:
        print(f"{n.node_id:>3} (0x{n.node_id:02X})  {n.kind:<14} {n.protocol:<34} {n.description_file}")


def cmd_nodes(args) -> int:
    from hil.daemon import Daemon
    from hil.bus import BusSpec

    cell = _cell(args.cell)
    daemon = Daemon(BusSpec("inproc", "hil-nodes"), cell, stepped=True)
    try:
        _print_nodes(daemon.nodes())
    finally:
        daemon.side.bus.shutdown()
    return 0


def cmd_up(args) -> int:
    from hil.daemon import Daemon

    spec = parse_bus_spec(args.bus)
    cell = _cell(args.cell)
    stepped = args.mode == "stepped"
    daemon = Daemon(spec, cell, stepped)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"hil daemon: cell {cell.name!r} on {spec}, "
          f"{'stepped' if stepped else 'real'} time, cycle {cell.cycle_us} us")
    _print_nodes(daemon.nodes())
    frames: list[str] | None = None
    if args.frame_log is not None:
        from hil.scenario import frame_line

        frames = []
        daemon.side.dispatcher.taps.append(lambda *frame: frames.append(frame_line(*frame)))
    print("ready (SIGINT or SIGTERM to stop)", flush=True)
    daemon.serve_forever(stop)
    if frames is not None:
        Path(args.frame_log).write_text("".join(line + "\n" for line in frames))
    errors = daemon.side.dispatcher.handler_errors
    print(f"hil daemon: stopped after {daemon.side.sync_count} SYNCs, "
          f"{daemon.side.dispatcher.frames_rx} frames in, {daemon.side.dispatcher.frames_tx} out, "
          f"{len(errors)} handler errors", flush=True)
    return 0


def _progress_bar(done: int, total: int) -> None:
    width = 40
    filled = width * done // max(total, 1)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {100 * done // max(total, 1):3d}%"
                     f" {done}/{total} cycles")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _print_result(name: str, result, mode: str) -> None:
    print(f"scenario {name}: {result.cycles} cycles, {result.simulated_s:.3f} s simulated "
          f"in {result.wall_s:.3f} s wall ({result.realtime_factor:.1f}x real time, "
          f"{mode} time)")
    width = max((len(k) for k in result.metrics), default=0)
    for key, value in result.metrics.items():
        print(f"  {key:<{width}}  {value}")
    for path in result.report_files:
        print(f"wrote {path}")


def cmd_host(args) -> int:
    from hil.scenario import load_scenario, run_host

    scenario = load_scenario(args.scenario)
    spec = parse_bus_spec(args.bus)
    result = run_host(scenario, spec, stepped=args.mode == "stepped", duration_s=args.duration,
                      report_dir=args.report,
                      progress=_progress_bar if sys.stderr.isatty() else None)
    _print_result(scenario.name, result, "real" if args.mode == "realtime" else "stepped")
    return 0


def cmd_run(args) -> int:
    from hil.scenario import load_scenario, run_scenario

    scenario = load_scenario(args.scenario)
    if args.bus is not None:
        spec = parse_bus_spec(args.bus)
        if not spec.in_process:
            raise BusSpecError(f"hil run needs an in-process bus, got {spec}; accepted forms: "
                               "virtual:<channel>, inproc:<channel> (use hil up for SocketCAN)")
    if args.duration is not None and args.duration <= 0:
        raise ConfigError("--duration", "--duration", f"must be positive, got {args.duration}")
    result = run_scenario(
        scenario, stepped=args.mode != "realtime", duration_s=args.duration, seed=args.seed,
        bus=args.bus, report_dir=args.report, keep_frames=args.frame_log is not None,
        progress=_progress_bar if sys.stderr.isatty() else None)
    if args.frame_log is not None:
        Path(args.frame_log).write_text("".join(line + "\n" for line in result.frames))
    _print_result(scenario.name, result, "real" if args.mode == "realtime" else "stepped")
    if args.frame_log is not None:
        print(f"wrote {args.frame_log} ({len(result.frames)} frames)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil", description="Hardware-in-the-loop fieldbus stack: virtual CANopen devices, "
                                "host drivers, stepped and real time.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bus_help = f"bus spec: {', '.join(ACCEPTED_FORMS)}"

    up = sub.add_parser("up", help="host the cell's virtual devices on a bus (the daemon)",
                        description="Host the cell's virtual devices until SIGINT/SIGTERM.")
    up.add_argument("--bus", default=DEFAULT_BUS, help=f"{bus_help} (default {DEFAULT_BUS})")
    up.add_argument("--cell", help="cell or scenario file (TOML); default: every device kind "
                                   "at its default node IDs")
    mode = up.add_mutually_exclusive_group()
    mode.add_argument("--stepped", dest="mode", action="store_const", const="stepped",
                      help="devices advance one cycle per SYNC received")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="devices run on the wall clock (default)")
    up.add_argument("--frame-log", metavar="FILE",
                    help="on shutdown, write every frame the device side saw (device time)")
    up.set_defaults(mode="realtime", func=cmd_up)

    run = sub.add_parser("run", help="run a scenario (devices and host in one process)",
                         description="Run a scenario on the in-process bus and print its metrics.")
    run.add_argument("scenario", help="scenario file (TOML), e.g. scenarios/tentacle.toml")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--stepped", dest="mode", action="store_const", const="stepped",
                      help="SYNC-stepped time, as fast as the CPU allows (default)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="wall-clock time, SYNC every cycle period")
    run.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    run.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    run.add_argument("--report", metavar="DIR", help="write DIR/metrics.json and PNG plots")
    run.add_argument("--bus", help="in-process bus spec (default: a private inproc: channel)")
    run.add_argument("--frame-log", metavar="FILE",
                     help="write every frame (device time, direction, id#data) to FILE")
    run.set_defaults(mode="stepped", func=cmd_run)

    host = sub.add_parser("host", help="run only a scenario's host program against a daemon",
                          description="Run a scenario's host program against devices served "
                                      "by `hil up --cell SCENARIO` elsewhere.")
    host.add_argument("scenario", help="scenario file (TOML)")
    host.add_argument("--bus", required=True, help=bus_help)
    mode = host.add_mutually_exclusive_group()
    mode.add_argument("--stepped", dest="mode", action="store_const", const="stepped",
                      help="send SYNC as soon as the cycle's TPDOs are in (default; start the "
                           "daemon with --stepped too)")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      help="SYNC every cycle period of wall time")
    host.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    host.add_argument("--report", metavar="DIR", help="write DIR/metrics.json and PNG plots")
    host.set_defaults(mode="stepped", func=cmd_host)

    nodes = sub.add_parser("nodes", help="list the cell's nodes and their EDS files",
                           description="List node ID, kind, protocol and EDS file of each node.")
    nodes.add_argument("--cell", help="cell file (TOML)")
    nodes.set_defaults(func=cmd_nodes)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, BusSpecError) as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
