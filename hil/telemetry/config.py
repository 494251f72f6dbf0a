"""Telemetry configuration and the Zenoh configuration generated from it.

:class:`TelemetryConfig` is the whole user-facing surface: where the session
listens and connects, whether control queryables exist and who may use them,
the decimation and encoding of each signal, and the queue size. The Zenoh
configuration is generated from it by :func:`zenoh_config_dict` (plain data,
what the tests assert on) and :func:`make_zenoh_config` (a ``zenoh.Config``).

Safe by default (ARCHITECTURE.md, "Telemetry"):

- peer mode; multicast scouting **off** and gossip **off** in every config
  generated here (no scouting datagram ever leaves this host, no peer learns
  locators it was not given);
- listening only on the explicit endpoints of ``listen`` (default
  ``tcp/127.0.0.1:7447``; an empty list listens nowhere, which is what the
  ``hil watch``/``hil status`` clients use). Zenoh's own peer default,
  ``tcp/[::]:0`` on every interface, is always overridden;
- only the link protocols named by the endpoints are enabled
  (``transport/link/protocols``);
- ``connect`` lists routers or peers to connect to (multi-machine setups:
  e.g. ``tcp/10.0.0.2:7447`` of a ``zenohd`` router);
- control queryables are off (``control=False``); with ``control=True`` the
  session enables Zenoh access control (see :func:`acl_config`) and ``allow``
  must name at least one subject.

Access control in Zenoh 1.10 (what ``allow`` can express)
---------------------------------------------------------

Zenoh ACL filters messages per *transport* (the peer at the other end of a
link) by message type (put, delete, declare_subscriber, query, reply,
declare_queryable, liveliness_*), direction (ingress/egress) and key
expression. Subjects of 1.10.2 are the Cartesian product of (any omitted list
is a wildcard): ``interfaces`` (local network interface of the link, e.g.
``lo``), ``cert_common_names`` (TLS/QUIC peer certificate CN), ``usernames``
(user-password authentication), ``link_protocols`` (``tcp``, ``tls``, ...)
and ``zids`` (the remote Zenoh ID). There is **no subject for a peer's IP
address or port**, so "allow 10.0.0.7" is not expressible; the closest are
an interface, a certificate or a Zenoh ID. An ``allow`` entry is
``"<kind>:<value>"`` with kind one of ``zid``, ``interface``,
``cert_common_name``, ``username``, ``link_protocol`` (a bare hex string is a
``zid``); each entry is its own subject, so entries are alternatives (OR).

Caveats, all from how Zenoh ACL works: a Zenoh ID is self-declared by the
peer (config ``id``), so a ``zid`` allow-list *identifies* peers but does not
*authenticate* them; use ``cert_common_name`` with mTLS or ``username`` with
user-password authentication (set up through ``zenoh_options``) when that
matters. ACL judges the transport a message arrives on: behind a router the
subject is the router, so enforce the rule on the router in such setups.

How the rules are laid out: ``default_permission`` is ``deny``; every subject
may do everything on ``**`` (which in Zenoh never matches a chunk starting
with ``@``, so it covers all telemetry and nothing of control) and query
``hil/<cell>/@status``; only the allowed subjects may query (and see the
declarations and replies of) ``hil/<cell>/@control/**``. A peer that is not
allowed does not even learn that the control queryables exist: its query
gets no reply at all.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from typing import Any, Iterable

from hil.config import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
ENCODINGS = ("json", "f64")
ALLOW_KINDS = {
    "zid": "zids",
    "interface": "interfaces",
    "cert_common_name": "cert_common_names",
    "username": "usernames",
    "link_protocol": "link_protocols",
}
#: every ACL message type of Zenoh 1.10
ACL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
_ENDPOINT = re.compile(r"^(?P<proto>tcp|tls|quic|udp|ws|unixsock-stream)/(?P<addr>.+)$")
_HOST_PORT = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(?P<port>\d{1,5})$")
_ZID = re.compile(r"^[0-9a-f]{1,32}$")
_CHUNK = re.compile(r"^[^/*$?#@][^/*$?#]*$")
_WHERE = "TelemetryConfig"


def check_endpoint(endpoint: str, where: str = "listen") -> str:
    """``<proto>/<host>:<port>`` (or ``unixsock-stream/<path>``); returns it unchanged."""
    m = _ENDPOINT.match(str(endpoint))
    ok = m is not None and (m["proto"] == "unixsock-stream" or (
        (hp := _HOST_PORT.match(m["addr"])) is not None and int(hp["port"]) <= 65535))
    if not ok:
        raise ConfigError(_WHERE, where, f"bad Zenoh endpoint {endpoint!r}; accepted form: "
                                         "<proto>/<host>:<port> with proto tcp, tls, quic, udp, "
                                         "ws (e.g. tcp/127.0.0.1:7447)")
    return str(endpoint)


def check_chunk(name: str, where: str) -> str:
    """One key-expression chunk: not empty, no ``/ * $ ? #``, not starting with ``@``."""
    if not isinstance(name, str) or not _CHUNK.match(name):
        raise ConfigError(_WHERE, where, f"{name!r} is not a valid key chunk (needs at least one "
                                         "character, none of / * $ ? #, not starting with @)")
    return name


def check_pattern(pattern: str, where: str) -> str:
    """A key expression relative to ``hil/<cell>/`` (``host/**``, ``4/axis0.*``, ``*/nmt``)."""
    import zenoh

    try:
        zenoh.KeyExpr(f"hil/cell/{pattern}")
    except (zenoh.ZError, TypeError, ValueError) as err:
        raise ConfigError(_WHERE, where, f"{pattern!r} is not a valid Zenoh key expression "
                                         f"relative to hil/<cell>/: {err}") from None
    return pattern


def parse_allow(entry: str, where: str = "allow") -> tuple[str, str]:
    """``"zid:a1b2"`` -> ``("zids", "a1b2")``; a bare hex string is a Zenoh ID."""
    text = str(entry)
    kind, sep, value = text.partition(":")
    if not sep:
        kind, value = "zid", text
    if kind not in ALLOW_KINDS or not value:
        raise ConfigError(_WHERE, where, f"bad allow entry {entry!r}; accepted: <kind>:<value> "
                                         f"with kind one of {', '.join(ALLOW_KINDS)} "
                                         "(a bare hex string is a zid)")
    if kind == "zid" and not _ZID.match(value):
        raise ConfigError(_WHERE, where, f"bad Zenoh ID {value!r}: 1 to 32 lowercase hex digits")
    return ALLOW_KINDS[kind], value


@dataclass(frozen=True)
class SignalRule:
    """Decimation and encoding of the signals whose key matches ``pattern``.

    ``pattern`` is a Zenoh key expression relative to ``hil/<cell>/``:
    ``"host/**"``, ``"4/axis0.real_steps"``, ``"*/nmt"``. ``rate_hz`` is the
    published rate in samples per second of the sample clock (device time for
    devices, host-loop time for the host), ``None`` for every sample.
    ``encoding`` is ``"json"`` or ``"f64"`` (see :mod:`hil.telemetry.codec`).
    The first matching rule of :attr:`TelemetryConfig.signals` wins.
    """

    pattern: str
    rate_hz: float | None = None
    encoding: str = "json"

    def __post_init__(self):
        check_pattern(self.pattern, "signals.pattern")
        _check_rate(self.rate_hz, f"signals[{self.pattern!r}].rate_hz")
        if self.encoding not in ENCODINGS:
            raise ConfigError(_WHERE, f"signals[{self.pattern!r}].encoding",
                              f"{self.encoding!r}; accepted values: {', '.join(ENCODINGS)}")


def _check_rate(rate_hz, where: str) -> None:
    if rate_hz is not None and (isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float))
                                or not 0 < rate_hz <= 1e6):
        raise ConfigError(_WHERE, where, f"{rate_hz!r}; accepted: a number of samples/s in "
                                         "(0, 1e6], or None for every sample")


@dataclass(frozen=True)
class TelemetryConfig:
    """Where the telemetry session listens and connects, and what it publishes.

    ``listen``        endpoints the session listens on (default loopback 7447;
                      ``[]``: nowhere, for clients);
    ``connect``       routers or peers to connect to;
    ``control``       declare the control queryables (fault injection, pause,
                      step, inputs); off by default;
    ``allow``         who may use them (see the module docstring);
    ``zid``           this session's Zenoh ID (hex), e.g. to be allowed elsewhere;
    ``default_rate_hz``, ``default_encoding``  for signals no rule matches;
    ``signals``       :class:`SignalRule` list, first match wins;
    ``queue_size``    samples the publish queue holds before it drops (and counts);
    ``zenoh_options`` extra Zenoh config entries, ``{"transport/auth/usrpwd/user": "x"}``,
                      applied last (configuring "otherwise" is explicit).
    """

    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    control: bool = False
    allow: tuple[str, ...] = ()
    zid: str | None = None
    default_rate_hz: float | None = 50.0
    default_encoding: str = "json"
    signals: tuple[SignalRule, ...] = ()
    queue_size: int = 4096
    zenoh_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        for name in ("listen", "connect", "allow", "signals"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Iterable):
                raise ConfigError(_WHERE, name, f"must be a list, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        for i, ep in enumerate(self.listen):
            check_endpoint(ep, f"listen[{i}]")
        for i, ep in enumerate(self.connect):
            check_endpoint(ep, f"connect[{i}]")
        for i, entry in enumerate(self.allow):
            parse_allow(entry, f"allow[{i}]")
        if not isinstance(self.control, bool):
            raise ConfigError(_WHERE, "control", f"must be true or false, got {self.control!r}")
        if self.control and not self.allow:
            raise ConfigError(_WHERE, "allow", "control=True needs at least one allowed subject "
                                               "(e.g. zid:<hex>, interface:lo); nobody else may "
                                               "use the control queryables")
        if self.zid is not None and not _ZID.match(str(self.zid)):
            raise ConfigError(_WHERE, "zid", f"bad Zenoh ID {self.zid!r}: 1 to 32 lowercase hex "
                                             "digits")
        _check_rate(self.default_rate_hz, "default_rate_hz")
        if self.default_encoding not in ENCODINGS:
            raise ConfigError(_WHERE, "default_encoding", f"{self.default_encoding!r}; accepted "
                                                          f"values: {', '.join(ENCODINGS)}")
        for i, rule in enumerate(self.signals):
            if not isinstance(rule, SignalRule):
                raise ConfigError(_WHERE, f"signals[{i}]", f"must be a SignalRule, got {rule!r}")
        if isinstance(self.queue_size, bool) or not isinstance(self.queue_size, int) or not (
                1 <= self.queue_size <= 10_000_000):
            raise ConfigError(_WHERE, "queue_size", f"{self.queue_size!r}; accepted: an integer "
                                                    "in 1..10000000")
        if not isinstance(self.zenoh_options, dict):
            raise ConfigError(_WHERE, "zenoh_options", "must be a dict of config path -> value")

    @classmethod
    def client(cls, connect: Iterable[str] = (DEFAULT_ENDPOINT,), **kw) -> "TelemetryConfig":
        """A session that listens nowhere and connects to ``connect`` (watch, status, control)."""
        return cls(listen=(), connect=tuple(connect), **kw)

    def replace(self, **changes) -> "TelemetryConfig":
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_table(cls, file, table: dict) -> "TelemetryConfig":
        """A ``[telemetry]`` TOML table: the fields above, signals as
        ``[[telemetry.signal]]`` tables with pattern, rate_hz, encoding."""
        from hil.config import check_table

        schema = {"listen": (list, [DEFAULT_ENDPOINT]), "connect": (list, []),
                  "control": (bool, False), "allow": (list, []), "zid": (str, ""),
                  "default_rate_hz": (float, 50.0), "default_encoding": (str, "json"),
                  "queue_size": (int, 4096), "signal": (list, [])}
        t = check_table(file, "telemetry", table, schema)
        rules = []
        for i, raw in enumerate(t["signal"]):
            r = check_table(file, f"telemetry.signal[{i}]", raw,
                            {"pattern": (str, "**"), "rate_hz": (float, 0.0),
                             "encoding": (str, "json")})
            rules.append((r["pattern"], r["rate_hz"] or None, r["encoding"]))
        try:
            return cls(listen=t["listen"], connect=t["connect"], control=t["control"],
                       allow=t["allow"], zid=t["zid"] or None,
                       default_rate_hz=t["default_rate_hz"] or None,
                       default_encoding=t["default_encoding"],
                       signals=[SignalRule(*r) for r in rules], queue_size=t["queue_size"])
        except ConfigError as err:
            raise ConfigError(file, f"telemetry.{err.key}", err.problem) from None


def acl_config(config: TelemetryConfig, cell: str) -> dict:
    """The ``access_control`` section for ``control=True`` (see the module docstring)."""
    subjects = [{"id": "anyone"}]
    allowed = []
    for i, entry in enumerate(config.allow):
        field_name, value = parse_allow(entry)
        subjects.append({"id": f"allow{i}", field_name: [value]})
        allowed.append(f"allow{i}")
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "telemetry", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": list(ACL_MESSAGES),
             "key_exprs": ["**", f"hil/{cell}/@status", "hil/*/@status"]},
            {"id": "control", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": ["query", "reply", "declare_queryable"],
             "key_exprs": [f"hil/{cell}/@control/**"]},
        ],
        "subjects": subjects,
        "policies": [{"id": "everyone_reads", "rules": ["telemetry"], "subjects": ["anyone"]},
                     {"id": "allowed_control", "rules": ["control"], "subjects": allowed}],
    }


def zenoh_config_dict(config: TelemetryConfig, cell: str = "cell") -> dict[str, Any]:
    """The Zenoh config entries (path -> value) a session of ``config`` is opened with."""
    protocols = sorted({_ENDPOINT.match(ep)["proto"] for ep in (*config.listen, *config.connect)})
    entries: dict[str, Any] = {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": list(config.listen),
        "connect/endpoints": list(config.connect),
    }
    if protocols:
        entries["transport/link/protocols"] = protocols
    if config.zid is not None:
        entries["id"] = config.zid
    if config.control:
        entries["access_control"] = acl_config(config, cell)
    entries.update(config.zenoh_options)
    return entries


def make_zenoh_config(config: TelemetryConfig, cell: str = "cell"):
    """A ``zenoh.Config`` with exactly the entries of :func:`zenoh_config_dict`."""
    import zenoh

    zc = zenoh.Config()
    for path, value in zenoh_config_dict(config, cell).items():
        try:
            zc.insert_json5(path, json.dumps(value))
        except zenoh.ZError as err:
            raise ConfigError(_WHERE, f"zenoh_options[{path!r}]", f"rejected by Zenoh: {err}") \
                from None
    return zc
