"""Telemetry of a cell over Zenoh: signals out, status and (opt-in) control in.

Key space (stable: tools and recordings depend on it)
-----------------------------------------------------

==================================  ===============================================
``hil/<cell>/<node>/<signal>``       a device's physical truth (``world_state()``),
                                     ``<node>`` the node ID in decimal, e.g.
                                     ``hil/tentacle/4/axis0.real_steps``
``hil/<cell>/<node>/nmt``            the node's NMT state (value: the heartbeat
                                     code 0/4/5/127; JSON adds ``"state"``)
``hil/<cell>/host/<signal>``         host-loop values (``publish_host``)
``hil/<cell>/camera/<name>``         a world's camera frames (JSON per frame, from the
                                     daemon on the camera's own session;
                                     :mod:`hil.telemetry.camera`), ``.../@info`` its table
``hil/<cell>/telemetry/published``   samples this session handed to Zenoh, once a
``hil/<cell>/telemetry/dropped``     second of wall time; dropped = queue full or
                                     refused (never blocks, always counted)
``hil/<cell>/device_side/overruns``  real time: ticks and SYNCs the device side
                                     handled after their period (the ticker's
                                     ``overruns + sync_overruns``), once a second
``hil/<cell>/@status``               queryable: JSON status (below)
``hil/<cell>/@control/<action>``     queryables, only with ``control=True`` and only
                                     on the authenticated control endpoint:
                                     ``inject``, ``pause``, ``step``, ``input``
==================================  ===============================================

``<cell>`` is the cell's name (``[cell] name``); ``<signal>`` is the name the
device or host program gives, with ``/ * $ ? #`` and blanks replaced by ``_``.
Chunks starting with ``@`` are verbatim in Zenoh: ``hil/**`` never matches
``@status`` or ``@control``, so subscribing to everything never sees them
and access control can separate them (see :mod:`hil.telemetry.config`).

Payloads (:mod:`hil.telemetry.codec`): ``application/json``
``{"t_s": 0.0124, "value": 1536.0}`` per sample, or ``application/x-hil-f64``
for high-rate signals: little-endian header ``uint16 version=1, uint16
columns=2, uint32 rows`` then ``rows x (t_s, value)`` float64, several
samples per message. Each signal gets its rate and encoding from the first
matching :class:`SignalRule` (else ``default_rate_hz``, 50 Hz, and
``default_encoding``, JSON).

Status reply (JSON)::

    {"cell": "tentacle", "mode": "stepped", "cycle": 1200, "t_s": 1.2, "syncs": 1200,
     "nodes": [{"node_id": 4, "kind": "stepper_card", "protocol": "CANopen CiA 402 ...",
                "nmt": "OPERATIONAL"}, ...],
     "bus": {"frames_per_s": 4000.0, "bits_per_s": 398000.0, "load_percent": 39.8,
             "bitrate_bps": 1000000, "window_s": 1.0, "frames_total": ..., ...},
     "telemetry": {"zid": "...", "published": ..., "dropped": 0, "queued": 0,
                   "queue_size": 4096, "dropped_by_signal": {}, "control": [],
                   "control_listen": []},
     "timing": {"period_us": 1000, "slots": ..., "ticks": ..., "idle": ..., "skipped": 0,
                "overruns": 0, "max_late_us": ..., "mean_late_us": ..., "cpu_us": ...,
                "max_cpu_us": ..., "syncs": ..., "sync_overruns": 0, ...}}

``timing`` (real time only, :meth:`hil.clock.Ticker.counts`) is the device side's
real-time account so far: tick slots (``ticks + idle + skipped == slots``), lateness,
CPU of the ticks and overruns of ticks and SYNCs.

Bus load counts each frame's worst-case bits on a classic CAN bus (see
:mod:`hil.telemetry.busload`) over the last second of device time.

Control requests (JSON query payload -> JSON reply ``{"ok": true, "action": ...}``
or an error reply ``{"error": "..."}``): ``inject`` ``{"node": 4, "fault":
"driver_alarm", "params": {"axis": 0}}`` (``VirtualDevice.inject(fault,
**params)``), ``pause`` ``{"paused": true}``, ``step`` ``{"cycles": 10}``,
``input`` ``{"name": "set_point", "value": 1.5}``.

Every request is checked before a callback runs (:mod:`hil.telemetry.requests`:
finite numbers only, known fields, the faults and parameters a device kind
declares in ``LIVE_FAULTS``, the inputs and ranges a host program declares in
``INPUTS``); a bad one gets an error reply naming the field and the accepted
values, and the run goes on.

Safety: peer mode, multicast scouting and gossip off, listening only on
explicit endpoints (default ``tcp/127.0.0.1:7447``), control off unless
enabled; then it lives on a second session on ``control_listen`` (default
``tcp/127.0.0.1:7448``) that admits only peers that authenticate with a
user and password of a private credentials file, and Zenoh access control
limits the queryables to the allowed users (``username:NAME``; a zid or
interface allow-list is refused: it authenticates nobody). Close the
session explicitly (``with Telemetry(...)``); never use it across ``fork``.

API (what the daemon, ``hil run`` and the CLI call)::

    config = TelemetryConfig(listen=["tcp/127.0.0.1:7447"], connect=[], control=False,
                             allow=[], signals=[SignalRule("host/**", 100.0, "f64")])
    with Telemetry(config, cell.name) as tel:
        tel.attach_device_side(side)              # devices, bus load, @status
        loop.observers.append(tel.host_observer(program.host_values))  # only called when due
        tel.serve_control(inject=device_injector(side.devices, side.dispatcher.run_locked),
                          pause=..., step=..., set_input=...)
        ...
    status(TelemetryConfig.client(), "tentacle") -> dict
    control(TelemetryConfig.client([DEFAULT_CONTROL_ENDPOINT], credentials="ops.cred"),
            "tentacle", "pause", paused=True) -> dict
    watch("hil/tentacle/**", TelemetryConfig.client(), plain=True, out=sys.stdout)
    add_cli(subparsers)                           # hil watch, hil status
"""

from importlib import import_module

#: where each public name lives: imported on first use (PEP 562), so ``hil up`` without
#: telemetry, which imports ``hil.telemetry.cli`` for its sub-commands, loads no Zenoh
_WHERE = {
    "BusLoadMeter": "busload",
    "frame_bits": "busload",
    "add_cli": "cli",
    "control": "client",
    "key_pattern": "client",
    "status": "client",
    "statuses": "client",
    "watch": "client",
    "F64_ENCODING": "codec",
    "JSON_ENCODING": "codec",
    "decode": "codec",
    "decode_f64": "codec",
    "encode_f64": "codec",
    "DEFAULT_CONTROL_ENDPOINT": "config",
    "DEFAULT_ENDPOINT": "config",
    "SignalRule": "config",
    "TelemetryConfig": "config",
    "acl_config": "config",
    "control_zenoh_config_dict": "config",
    "make_zenoh_config": "config",
    "zenoh_config_dict": "config",
    "load_credentials": "credentials",
    "LIVE_FAULTS": "requests",
    "check_fault": "requests",
    "ControlError": "session",
    "Telemetry": "session",
    "TelemetryError": "session",
    "device_injector": "session",
    "device_status": "session",
}


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "BusLoadMeter",
    "ControlError",
    "DEFAULT_CONTROL_ENDPOINT",
    "DEFAULT_ENDPOINT",
    "F64_ENCODING",
    "JSON_ENCODING",
    "LIVE_FAULTS",
    "SignalRule",
    "Telemetry",
    "TelemetryConfig",
    "TelemetryError",
    "acl_config",
    "add_cli",
    "check_fault",
    "control",
    "control_zenoh_config_dict",
    "decode",
    "decode_f64",
    "device_injector",
    "device_status",
    "encode_f64",
    "frame_bits",
    "key_pattern",
    "load_credentials",
    "make_zenoh_config",
    "status",
    "statuses",
    "watch",
    "zenoh_config_dict",
]
