"""``hil watch`` and ``hil status``: registered on the ``hil`` parser by :func:`add_cli`.

    hil watch  [PATTERN] [--connect EP]... [--plain] [--duration S]
    hil status [--cell NAME] [--connect EP]... [--timeout S] [--json]

Both connect to a daemon's telemetry endpoint (default
``tcp/127.0.0.1:7447``) from a session that listens nowhere. Exit codes: 0
done; 1 no reply (``status``); 2 usage errors (bad flag, pattern, endpoint,
duration), with a message naming the flag and the accepted values.
"""

from __future__ import annotations

import json
import os
import sys

from hil.config import ConfigError
from hil.telemetry.config import DEFAULT_ENDPOINT, DEFAULT_PATTERN, TelemetryConfig, check_endpoint

# hil.telemetry.client and .session (Zenoh) are imported by the commands that use them:
# every ``hil`` command registers these sub-commands, ``hil up`` included

EXIT_NO_REPLY = 1
EXIT_USAGE = 2


def _client_config(args) -> TelemetryConfig:
    endpoints = args.connect or [DEFAULT_ENDPOINT]
    for ep in endpoints:
        try:
            check_endpoint(ep, "--connect")
        except ConfigError as err:
            raise ConfigError("--connect", "--connect", err.problem) from None
    return TelemetryConfig.client(endpoints)


def cmd_watch(args) -> int:
    from hil.telemetry.client import key_pattern, watch
    from hil.telemetry.session import TelemetryError

    try:
        config = _client_config(args)
        pattern = key_pattern(args.pattern)
        if args.duration is not None and args.duration <= 0:
            raise ConfigError("--duration", "--duration", f"must be positive, got {args.duration}")
    except ConfigError as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        watch(pattern, config, plain=args.plain, out=sys.stdout, duration_s=args.duration)
    except TelemetryError as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_NO_REPLY
    except BrokenPipeError:  # `hil watch --plain | head`: the reader left, so do we
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _print_status(s: dict) -> None:
    mode = {"realtime": "real", "stepped": "stepped"}.get(s.get("mode"), s.get("mode", "?"))
    print(
        f"cell {s.get('cell')}: {mode} time, cycle {s.get('cycle', '?')}, "
        f"t = {s.get('t_s', 0.0):.3f} s"
    )
    bus = s.get("bus", {})
    print(
        f"  bus: {bus.get('frames_per_s', 0):.1f} frames/s, "
        f"{bus.get('load_percent', 0):.2f} % of {bus.get('bitrate_bps', 0) / 1e6:g} Mbit/s "
        f"(worst-case stuffing estimate)"
    )
    tel = s.get("telemetry", {})
    print(
        f"  telemetry: {tel.get('published', 0)} samples published, "
        f"{tel.get('dropped', 0)} dropped, queue {tel.get('queued', 0)}/"
        f"{tel.get('queue_size', 0)}, control "
        f"{'on at ' + ', '.join(tel.get('control_listen', [])) if tel.get('control') else 'off'}"
    )
    timing = s.get("timing")
    if isinstance(timing, dict):
        print(
            f"  real-time: {timing.get('ticks', 0)} ticks of {timing.get('period_us', '?')} us "
            f"({timing.get('idle', 0)} idle, {timing.get('skipped', 0)} skipped), "
            f"{timing.get('overruns', 0)} overruns, lateness max "
            f"{timing.get('max_late_us', 0)} us, CPU {timing.get('cpu_us', 0)} us; "
            f"{timing.get('syncs', 0)} SYNCs, {timing.get('sync_overruns', 0)} overruns"
        )
    nodes = s.get("nodes", [])
    if nodes:
        print(f"  {'node':>10}  {'kind':<14} {'NMT':<16} protocol")
        for n in nodes:
            nid = n.get("node_id")
            ident = f"{nid} (0x{nid:02X})" if isinstance(nid, int) else str(nid)
            print(
                f"  {ident:>10}  {n.get('kind', ''):<14} {str(n.get('nmt', '-')):<16} "
                f"{n.get('protocol', '')}"
            )


def cmd_status(args) -> int:
    from hil.telemetry.client import statuses
    from hil.telemetry.session import TelemetryError

    try:
        config = _client_config(args)
        if args.timeout <= 0:
            raise ConfigError("--timeout", "--timeout", f"must be positive, got {args.timeout}")
        found = statuses(config, args.cell, args.timeout)
    except ConfigError as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except TelemetryError as err:
        print(f"hil: error: {err}", file=sys.stderr)
        return EXIT_NO_REPLY
    if not found:
        print(
            f"hil: error: no reply from hil/{args.cell}/@status via "
            f"{', '.join(config.connect)} within {args.timeout} s (is a daemon with telemetry "
            "running there?)",
            file=sys.stderr,
        )
        return EXIT_NO_REPLY
    if args.json:
        print(json.dumps(found[0] if len(found) == 1 else found, indent=2, sort_keys=True))
    else:
        for s in found:
            _print_status(s)
    return 0


def add_cli(subparsers) -> None:
    """Register ``watch`` and ``status`` on the ``hil`` sub-parsers (``parser.add_subparsers()``);
    each sets ``func`` to a ``cmd_*(args) -> exit code``."""
    connect_help = (
        f"Zenoh endpoint of the daemon's telemetry, <proto>/<host>:<port> "
        f"(repeatable; default {DEFAULT_ENDPOINT})"
    )
    w = subparsers.add_parser(
        "watch",
        help="print a cell's telemetry signals live",
        description="Subscribe to telemetry signals (key space hil/<cell>/<node>/<signal>) and "
        "show them as a table refreshed in place, or one line per sample.",
    )
    w.add_argument(
        "pattern",
        nargs="?",
        default=DEFAULT_PATTERN,
        metavar="PATTERN",
        help="Zenoh key expression, e.g. 'hil/tentacle/4/**' or 'tentacle/host/*' "
        f"(relative to hil/); default {DEFAULT_PATTERN}",
    )
    w.add_argument("--connect", action="append", metavar="ENDPOINT", help=connect_help)
    w.add_argument(
        "--plain", action="store_true", help="one line per sample: <key> <t_s> <value> [<state>]"
    )
    w.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop after S seconds of wall time (default: until Ctrl-C)",
    )
    w.set_defaults(func=cmd_watch)

    s = subparsers.add_parser(
        "status",
        help="ask a daemon for its nodes, NMT states, cycle, mode and bus load",
        description="Query hil/<cell>/@status and print the nodes (ID, kind, protocol, NMT "
        "state), cycle count, mode, bus load and telemetry counters.",
    )
    s.add_argument("--cell", default="*", help="cell name (default: every cell reachable)")
    s.add_argument("--connect", action="append", metavar="ENDPOINT", help=connect_help)
    s.add_argument(
        "--timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="seconds to wait for a reply (default 2)",
    )
    s.add_argument("--json", action="store_true", help="print the raw JSON reply")
    s.set_defaults(func=cmd_status)
