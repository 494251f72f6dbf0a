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
- control queryables are off (``control=False``); with ``control=True`` they
  live on a second session, the *control session*, listening on its own
  loopback endpoints (``control_listen``, default ``tcp/127.0.0.1:7448``)
  and admitting only peers that authenticate (below). The telemetry session
  itself carries no control, no access control and no authentication:
  read-only telemetry and ``@status`` work for local peers as without control.

Authenticated control
---------------------

The control session turns on Zenoh user-password authentication with the
credentials file as its dictionary (``transport/auth/usrpwd/dictionary_file``;
format and checks in :mod:`hil.telemetry.credentials`: ``user:password``
lines, owned by you, mode 0600 or stricter). Zenoh 1.10 then refuses every
link whose opener does not prove a password of the file (an HMAC over a nonce
of the acceptor; the password never crosses the wire): a peer without
credentials or with a wrong password never connects. On top, Zenoh access
control (:func:`acl_config`, ``default_permission`` deny) lets only the users
of ``allow`` (``username:NAME``; none given: every user of the file) query and
see ``hil/<cell>/@control/**``; another user's query gets no reply.

``allow`` entries are ``"<kind>:<value>"`` (kind one of ``zid``,
``interface``, ``cert_common_name``, ``username``, ``link_protocol``; a bare
hex string is a ``zid``). For control only ``username`` is accepted; the
others are refused at start with the reason (:data:`NOT_AUTHENTICATING`): a
Zenoh ID is chosen by the peer itself (any local process can put the same
``id`` in its config, and it shows in ``ps``), an interface admits every
process that reaches it (``interface:lo``: every local process), a link
protocol admits everyone who speaks it, and a certificate common name
authenticates only over mutual TLS, which this control endpoint does not set
up (put a ``zenohd`` router with mTLS and ACL in front for that). Zenoh ACL
judges the transport a message arrives on: behind a router the subject is the
router, so enforce the rules on the router in such setups.

A client authenticates by giving ``credentials`` (and ``user`` when the file
has several lines) in a ``control=False`` config that connects to the
control endpoint (:meth:`TelemetryConfig.client`); its password goes into
the Zenoh configuration in memory, never onto a command line. Zenoh refuses a
link from a client with credentials to an endpoint that does not
authenticate, so such a client talks to the control endpoint only.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any, Iterable

from hil.config import ConfigError
from hil.telemetry.credentials import load_credentials

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_PATTERN = "hil/**"  # what ``hil watch`` subscribes to by default
DEFAULT_CONTROL_ENDPOINT = "tcp/127.0.0.1:7448"
ENCODINGS = ("json", "f64")
ALLOW_KINDS = {
    "zid": "zids",
    "interface": "interfaces",
    "cert_common_name": "cert_common_names",
    "username": "usernames",
    "link_protocol": "link_protocols",
}
#: every ACL message type of Zenoh 1.10
ACL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
_ENDPOINT = re.compile(r"^(?P<proto>tcp|tls|quic|udp|ws|unixsock-stream)/(?P<addr>.+)$")
_HOST_PORT = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(?P<port>\d{1,5})$")
_ZID = re.compile(r"^[0-9a-f]{1,32}$")
_CHUNK = re.compile(r"^[^/*$?#@][^/*$?#]*$")
_WHERE = "TelemetryConfig"
#: why an allow entry of this kind cannot authorize control (see the module docstring)
NOT_AUTHENTICATING = {
    "zids": "a Zenoh ID is chosen by the peer itself (any local process can put the same id "
    "in its config, and it shows in ps): it identifies, it does not authenticate",
    "interfaces": "an interface admits every process that reaches it (interface:lo: every "
    "local process)",
    "link_protocols": "a link protocol admits everyone who speaks it",
    "cert_common_names": "a certificate common name authenticates only over mutual TLS, "
    "which the control endpoint does not set up",
}


def check_endpoint(endpoint: str, where: str = "listen") -> str:
    """``<proto>/<host>:<port>`` (or ``unixsock-stream/<path>``); returns it unchanged."""
    m = _ENDPOINT.match(str(endpoint))
    ok = m is not None and (
        m["proto"] == "unixsock-stream"
        or ((hp := _HOST_PORT.match(m["addr"])) is not None and int(hp["port"]) <= 65535)
    )
    if not ok:
        raise ConfigError(
            _WHERE,
            where,
            f"bad Zenoh endpoint {endpoint!r}; accepted form: "
            "<proto>/<host>:<port> with proto tcp, tls, quic, udp, "
            "ws (e.g. tcp/127.0.0.1:7447)",
        )
    return str(endpoint)


def check_chunk(name: str, where: str) -> str:
    """One key-expression chunk: not empty, no ``/ * $ ? #``, not starting with ``@``."""
    if not isinstance(name, str) or not _CHUNK.match(name):
        raise ConfigError(
            _WHERE,
            where,
            f"{name!r} is not a valid key chunk (needs at least one "
            "character, none of / * $ ? #, not starting with @)",
        )
    return name


def check_pattern(pattern: str, where: str) -> str:
    """A key expression relative to ``hil/<cell>/`` (``host/**``, ``4/axis0.*``, ``*/nmt``)."""
    import zenoh

    try:
        zenoh.KeyExpr(f"hil/cell/{pattern}")
    except (zenoh.ZError, TypeError, ValueError) as err:
        raise ConfigError(
            _WHERE,
            where,
            f"{pattern!r} is not a valid Zenoh key expression relative to hil/<cell>/: {err}",
        ) from None
    return pattern


def parse_allow(entry: str, where: str = "allow") -> tuple[str, str]:
    """``"zid:a1b2"`` -> ``("zids", "a1b2")``; a bare hex string is a Zenoh ID."""
    text = str(entry)
    kind, sep, value = text.partition(":")
    if not sep:
        kind, value = "zid", text
    if kind not in ALLOW_KINDS or not value:
        raise ConfigError(
            _WHERE,
            where,
            f"bad allow entry {entry!r}; accepted: <kind>:<value> "
            f"with kind one of {', '.join(ALLOW_KINDS)} "
            "(a bare hex string is a zid)",
        )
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
            raise ConfigError(
                _WHERE,
                f"signals[{self.pattern!r}].encoding",
                f"{self.encoding!r}; accepted values: {', '.join(ENCODINGS)}",
            )


def _check_rate(rate_hz, where: str) -> None:
    if rate_hz is not None and (
        isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not 0 < rate_hz <= 1e6
    ):
        raise ConfigError(
            _WHERE,
            where,
            f"{rate_hz!r}; accepted: a number of samples/s in (0, 1e6], or None for every sample",
        )


@dataclass(frozen=True)
class TelemetryConfig:
    """Where the telemetry session listens and connects, and what it publishes.

    ``listen``        endpoints the session listens on (default loopback 7447;
                      ``[]``: nowhere, for clients);
    ``connect``       routers or peers to connect to;
    ``control``       declare the control queryables (fault injection, pause,
                      step, inputs) on an authenticated control session; off by
                      default;
    ``control_listen`` endpoints of the control session (default loopback 7448);
    ``credentials``   path of the credentials file (:mod:`hil.telemetry.credentials`):
                      with ``control=True`` the users who may connect for control,
                      with ``control=False`` (a client) the line this session
                      authenticates with;
    ``user``          a client's user in ``credentials`` (default: its only user);
    ``allow``         who may use control: ``username:NAME`` entries (default:
                      every user of ``credentials``; see the module docstring);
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
    control_listen: tuple[str, ...] = (DEFAULT_CONTROL_ENDPOINT,)
    credentials: str | None = None
    user: str | None = None
    zid: str | None = None
    default_rate_hz: float | None = 50.0
    default_encoding: str = "json"
    signals: tuple[SignalRule, ...] = ()
    queue_size: int = 4096
    zenoh_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        for name in ("listen", "connect", "allow", "control_listen", "signals"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Iterable):
                raise ConfigError(_WHERE, name, f"must be a list, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        for i, ep in enumerate(self.listen):
            check_endpoint(ep, f"listen[{i}]")
        for i, ep in enumerate(self.connect):
            check_endpoint(ep, f"connect[{i}]")
        for i, ep in enumerate(self.control_listen):
            check_endpoint(ep, f"control_listen[{i}]")
        allowed = [parse_allow(entry, f"allow[{i}]") for i, entry in enumerate(self.allow)]
        if not isinstance(self.control, bool):
            raise ConfigError(_WHERE, "control", f"must be true or false, got {self.control!r}")
        if self.credentials is not None and not isinstance(self.credentials, (str, os.PathLike)):
            raise ConfigError(
                _WHERE, "credentials", f"must be a file path, got {self.credentials!r}"
            )
        if self.control:
            self._check_control(allowed)
        elif self.credentials is not None:
            self.client_credentials()  # a client: its file and its user must be usable
        elif self.user is not None:
            raise ConfigError(
                _WHERE, "user", "a user needs a credentials file to take the password from"
            )
        if self.zid is not None and not _ZID.match(str(self.zid)):
            raise ConfigError(
                _WHERE, "zid", f"bad Zenoh ID {self.zid!r}: 1 to 32 lowercase hex digits"
            )
        _check_rate(self.default_rate_hz, "default_rate_hz")
        if self.default_encoding not in ENCODINGS:
            raise ConfigError(
                _WHERE,
                "default_encoding",
                f"{self.default_encoding!r}; accepted values: {', '.join(ENCODINGS)}",
            )
        for i, rule in enumerate(self.signals):
            if not isinstance(rule, SignalRule):
                raise ConfigError(_WHERE, f"signals[{i}]", f"must be a SignalRule, got {rule!r}")
        if (
            isinstance(self.queue_size, bool)
            or not isinstance(self.queue_size, int)
            or not (1 <= self.queue_size <= 10_000_000)
        ):
            raise ConfigError(
                _WHERE, "queue_size", f"{self.queue_size!r}; accepted: an integer in 1..10000000"
            )
        if not isinstance(self.zenoh_options, dict):
            raise ConfigError(_WHERE, "zenoh_options", "must be a dict of config path -> value")

    def _check_control(self, allowed: list[tuple[str, str]]) -> None:
        """Control needs authenticated sessions: only usernames of the credentials file."""
        for i, (kind, value) in enumerate(allowed):
            if kind in NOT_AUTHENTICATING:
                raise ConfigError(
                    _WHERE,
                    f"allow[{i}]",
                    f"{self.allow[i]!r} cannot authorize "
                    f"control: {NOT_AUTHENTICATING[kind]}; control needs "
                    "authenticated sessions: allow username:NAME of a user in the "
                    "credentials file (--telemetry-credentials FILE)",
                )
        if not self.control_listen:
            raise ConfigError(
                _WHERE,
                "control_listen",
                "control=True needs at least one endpoint for the control session",
            )
        if self.credentials is None:
            raise ConfigError(
                _WHERE,
                "credentials",
                "control=True needs a credentials file "
                "(--telemetry-credentials FILE: user:password lines, mode 0600): "
                "only sessions that authenticate may use control; a zid or "
                "interface allow-list alone authenticates nobody",
            )
        if self.user is not None:
            raise ConfigError(
                _WHERE,
                "user",
                "only a client (control=False) picks a user; the "
                "control session admits every user of the file",
            )
        users = load_credentials(self.credentials)
        for i, (kind, value) in enumerate(allowed):
            if value not in users:
                raise ConfigError(
                    _WHERE,
                    f"allow[{i}]",
                    f"user {value!r} is not in the "
                    f"credentials file {self.credentials} (users: "
                    f"{', '.join(sorted(users))})",
                )

    def control_users(self) -> list[str]:
        """The users allowed to control (``username`` entries, else every user of the file)."""
        named = [value for kind, value in map(parse_allow, self.allow) if kind == "usernames"]
        return named or sorted(load_credentials(self.credentials))

    def client_credentials(self) -> tuple[str, str] | None:
        """``(user, password)`` a client authenticates with (None without credentials)."""
        if self.credentials is None or self.control:
            return None
        users = load_credentials(self.credentials)
        if self.user is None:
            if len(users) != 1:
                raise ConfigError(
                    _WHERE,
                    "user",
                    f"the credentials file {self.credentials} has "
                    f"{len(users)} users; name one (users: "
                    f"{', '.join(sorted(users))})",
                )
            return next(iter(users.items()))
        if self.user not in users:
            raise ConfigError(
                _WHERE,
                "user",
                f"{self.user!r} is not in the credentials file "
                f"{self.credentials} (users: "
                f"{', '.join(sorted(users))})",
            )
        return self.user, users[self.user]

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

        schema = {
            "listen": (list, [DEFAULT_ENDPOINT]),
            "connect": (list, []),
            "control": (bool, False),
            "allow": (list, []),
            "zid": (str, ""),
            "control_listen": (list, [DEFAULT_CONTROL_ENDPOINT]),
            "credentials": (str, ""),
            "default_rate_hz": (float, 50.0),
            "default_encoding": (str, "json"),
            "queue_size": (int, 4096),
            "signal": (list, []),
        }
        t = check_table(file, "telemetry", table, schema)
        rules = []
        for i, raw in enumerate(t["signal"]):
            r = check_table(
                file,
                f"telemetry.signal[{i}]",
                raw,
                {"pattern": (str, "**"), "rate_hz": (float, 0.0), "encoding": (str, "json")},
            )
            rules.append((r["pattern"], r["rate_hz"] or None, r["encoding"]))
        credentials = t["credentials"] or None
        if credentials is not None and not os.path.isabs(credentials):
            credentials = str(Path(file).parent / credentials)  # relative to the cell file
        try:
            return cls(
                listen=t["listen"],
                connect=t["connect"],
                control=t["control"],
                allow=t["allow"],
                zid=t["zid"] or None,
                control_listen=t["control_listen"],
                credentials=credentials,
                default_rate_hz=t["default_rate_hz"] or None,
                default_encoding=t["default_encoding"],
                signals=[SignalRule(*r) for r in rules],
                queue_size=t["queue_size"],
            )
        except ConfigError as err:
            if err.file != _WHERE:  # the credentials file's own error
                raise
            raise ConfigError(file, f"telemetry.{err.key}", err.problem) from None


def acl_config(config: TelemetryConfig, cell: str) -> dict:
    """The control session's ``access_control`` section: deny by default, the control users
    may query (and see the queryables of) ``hil/<cell>/@control/**``, nobody anything else."""
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "control",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": ["query", "reply", "declare_queryable"],
                "key_exprs": [f"hil/{cell}/@control/**"],
            }
        ],
        "subjects": [{"id": "control_users", "usernames": config.control_users()}],
        "policies": [
            {"id": "control_users_control", "rules": ["control"], "subjects": ["control_users"]}
        ],
    }


def _session_entries(listen, connect) -> dict[str, Any]:
    protocols = sorted({_ENDPOINT.match(ep)["proto"] for ep in (*listen, *connect)})
    entries: dict[str, Any] = {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": list(listen),
        "connect/endpoints": list(connect),
    }
    if protocols:
        entries["transport/link/protocols"] = protocols
    return entries


def zenoh_config_dict(config: TelemetryConfig, cell: str = "cell") -> dict[str, Any]:
    """The Zenoh config entries (path -> value) of the telemetry session of ``config``
    (or of a client: with credentials it authenticates as their user)."""
    entries = _session_entries(config.listen, config.connect)
    if config.zid is not None:
        entries["id"] = config.zid
    login = config.client_credentials()
    if login is not None:
        entries["transport/auth/usrpwd/user"], entries["transport/auth/usrpwd/password"] = login
    entries.update(config.zenoh_options)
    return entries


def control_zenoh_config_dict(config: TelemetryConfig, cell: str = "cell") -> dict[str, Any]:
    """The entries of the control session (``control=True``): ``control_listen`` only, user-
    password authentication against the credentials file, the ACL of :func:`acl_config`.
    ``zenoh_options`` do not apply here: nothing may loosen the control session."""
    if not config.control:
        raise ValueError("control_zenoh_config_dict needs a config with control=True")
    load_credentials(config.credentials)  # still private and well formed: checked at open
    entries = _session_entries(config.control_listen, ())
    entries["transport/auth/usrpwd/dictionary_file"] = os.path.abspath(config.credentials)
    entries["access_control"] = acl_config(config, cell)
    return entries


def make_zenoh_config(config: TelemetryConfig, cell: str = "cell", *, control: bool = False):
    """A ``zenoh.Config`` with exactly the entries of :func:`zenoh_config_dict` (``control``:
    of :func:`control_zenoh_config_dict`)."""
    import zenoh

    entries = (control_zenoh_config_dict if control else zenoh_config_dict)(config, cell)
    zc = zenoh.Config()
    for path, value in entries.items():
        try:
            zc.insert_json5(path, json.dumps(value))
        except zenoh.ZError as err:
            raise ConfigError(
                _WHERE, f"zenoh_options[{path!r}]", f"rejected by Zenoh: {err}"
            ) from None
    return zc
