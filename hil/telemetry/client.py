"""Clients of a cell's telemetry: watch signals, ask for the status, send control requests.

Each function opens its own short-lived session from a client config
(:meth:`TelemetryConfig.client`: listens nowhere, connects to the daemon's
endpoint, default ``tcp/127.0.0.1:7447``), does its work and closes it; no
Python callbacks are registered with Zenoh (channels are polled), so nothing
can keep the interpreter from exiting.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any, TextIO

import zenoh

from hil.config import ConfigError
from hil.telemetry.codec import decode
from hil.telemetry.config import DEFAULT_PATTERN, TelemetryConfig, make_zenoh_config
from hil.telemetry.session import ControlError, TelemetryError, _matching

_CLEAR = "\x1b[H\x1b[2J"


def key_pattern(pattern: str | None) -> str:
    """``None`` -> ``hil/**``; a pattern not starting with ``hil/`` is taken relative to it."""
    text = DEFAULT_PATTERN if pattern in (None, "") else str(pattern)
    if text != "hil" and not text.startswith("hil/") and not text.startswith("**"):
        text = f"hil/{text}"
    try:
        zenoh.KeyExpr(text)
    except zenoh.ZError as err:
        raise ConfigError(
            "PATTERN",
            "PATTERN",
            f"{pattern!r} is not a valid Zenoh key "
            f"expression (e.g. hil/**, hil/tentacle/4/*): "
            f"{err}",
        ) from None
    return text


def _open(config: TelemetryConfig):
    try:
        return zenoh.open(make_zenoh_config(config))
    except zenoh.ZError as err:
        raise TelemetryError(
            f"cannot open a telemetry client session (connect {list(config.connect)}): {err}"
        ) from None


def _wait_matching(querier, deadline: float) -> bool:
    while not _matching(querier):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def statuses(config: TelemetryConfig, cell: str = "*", timeout_s: float = 2.0) -> list[dict]:
    """The ``hil/<cell>/@status`` replies (``cell="*"``: every cell reachable), by cell name."""
    key = f"hil/{cell}/@status"
    try:
        zenoh.KeyExpr(key)
    except zenoh.ZError as err:
        raise ConfigError("--cell", "--cell", f"{cell!r} is not a cell name: {err}") from None
    session = _open(config)
    try:
        # A status query is idempotent: ask until someone answers (a querier's matching
        # status cannot tell for a wildcard key such as hil/*/@status).
        deadline = time.monotonic() + timeout_s
        found: list[dict] = []
        while not found:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            for reply in session.get(key, timeout=min(remaining, 1.0)):
                if reply.ok is not None:
                    found.append(json.loads(reply.ok.payload.to_bytes()))
                else:
                    raise TelemetryError(f"{key}: error reply {reply.err.payload.to_string()}")
            if not found:
                time.sleep(0.05)
        return sorted(found, key=lambda s: str(s.get("cell")))
    finally:
        session.close()


def status(config: TelemetryConfig, cell: str, timeout_s: float = 2.0) -> dict[str, Any]:
    """The status of one cell: nodes, NMT states, cycle, mode, bus load, telemetry counters."""
    found = statuses(config, cell, timeout_s)
    if not found:
        raise TelemetryError(
            f"no reply from hil/{cell}/@status via "
            f"{', '.join(config.connect) or 'no endpoint'} within {timeout_s} s "
            "(is a daemon with telemetry running there?)"
        )
    return found[0]


def control(
    config: TelemetryConfig, cell: str, action: str, timeout_s: float = 2.0, **request
) -> dict[str, Any]:
    """Send one control request (``inject``, ``pause``, ``step``, ``input``) and return the
    reply; :class:`ControlError` carries an error reply, :class:`TelemetryError` no reply.

    ``config`` connects to the daemon's control endpoint (``control_listen``, default
    ``tcp/127.0.0.1:7448``) with ``credentials`` (and ``user``) of an allowed user: without
    them, or with a wrong password, Zenoh refuses the link and no queryable is reachable."""
    key = f"hil/{cell}/@control/{action}"
    session = _open(config)
    try:
        deadline = time.monotonic() + timeout_s
        querier = session.declare_querier(key, timeout=timeout_s)
        if not _wait_matching(querier, deadline):
            who = (
                f"user {config.client_credentials()[0]!r}"
                if config.credentials
                else "no credentials"
            )
            raise TelemetryError(
                f"no queryable {key} reachable via "
                f"{', '.join(config.connect) or 'no endpoint'} within "
                f"{timeout_s} s: control is off there, or this session ({who}) "
                "is not allowed (control needs the credentials of an allowed "
                "user, on the control endpoint)"
            )
        replies = list(
            querier.get(payload=json.dumps(request), encoding=zenoh.Encoding.APPLICATION_JSON)
        )
        if not replies:
            raise TelemetryError(f"{key}: no reply within {timeout_s} s")
        reply = replies[0]
        if reply.ok is None:
            text = reply.err.payload.to_string()
            try:
                text = json.loads(text).get("error", text)
            except (ValueError, AttributeError):
                pass
            raise ControlError(f"{key}: {text}")
        return json.loads(reply.ok.payload.to_bytes())
    finally:
        session.close()


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.10g}"
    return str(value)


def watch(
    pattern: str | None,
    config: TelemetryConfig,
    plain: bool = False,
    out: TextIO | None = None,
    duration_s: float | None = None,
    *,
    refresh_s: float = 0.5,
) -> int:
    """Print the samples under ``pattern`` until ``duration_s`` (None: until Ctrl-C).

    ``plain``: one line per sample, ``<key> <t_s> <value> [<state>]``; else a table
    (key, value, t_s, samples, rate/s, encoding) redrawn in place every ``refresh_s``.
    Returns the number of samples seen.
    """
    out = sys.stdout if out is None else out
    key = key_pattern(pattern)
    session = _open(config)
    rows: dict[str, list] = {}
    seen = 0
    start = time.monotonic()
    next_draw = start
    try:
        subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(8192))
        while True:
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            sample = subscriber.try_recv()
            if sample is None:
                if not plain and now >= next_draw:
                    next_draw = now + refresh_s
                    _draw(out, key, rows, now)
                time.sleep(0.005)
                continue
            name = str(sample.key_expr)
            encoding = str(sample.encoding)
            try:
                samples = decode(encoding, sample.payload.to_bytes())
            except ValueError as err:
                samples = [{"raw": f"undecodable: {err}"}]
            for s in samples:
                seen += 1
                value = s.get("value", s.get("raw"))
                if plain:
                    state = f" {s['state']}" if "state" in s else ""
                    out.write(f"{name} {_format(s.get('t_s', ''))} {_format(value)}{state}\n")
                else:
                    row = rows.setdefault(name, [None, None, 0, now, encoding])
                    row[0] = f"{_format(value)}{' ' + s['state'] if 'state' in s else ''}"
                    row[1], row[4] = s.get("t_s"), encoding
                    row[2] += 1
            if plain:
                out.flush()
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    if not plain:
        _draw(out, key, rows, time.monotonic())
    return seen


def _draw(out: TextIO, key: str, rows: dict[str, list], now: float) -> None:
    width = max([len(k) for k in rows] + [10])
    lines = [
        f"{_CLEAR}hil watch {key}: {len(rows)} keys",
        f"{'key':<{width}}  {'value':>16}  {'t_s':>12}  {'samples':>8}  {'rate/s':>8}  encoding",
    ]
    for name in sorted(rows):
        value, t_s, count, first, encoding = rows[name]
        rate = count / (now - first) if now > first else 0.0
        t_text = f"{t_s:.4f}" if isinstance(t_s, (int, float)) else "-"
        lines.append(
            f"{name:<{width}}  {value:>16}  {t_text:>12}  {count:>8}  {rate:>8.1f}  {encoding}"
        )
    out.write("\n".join(lines) + "\n")
    out.flush()
