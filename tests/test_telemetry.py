"""Telemetry over Zenoh (hil.telemetry): key space, encodings, decimation, the non-blocking
queue, the status and control queryables, safe defaults, clean shutdown, the CLI.

Everything runs on loopback with free TCP ports; no multicast. The publisher is the code
under test; each test that needs to see samples opens a second session (a client that
listens nowhere) and polls a channel (no Python callbacks, so nothing can hang exit).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from hil.config import ConfigError
from hil.protocols.cia301 import NmtState
from hil.telemetry import (
    F64_ENCODING,
    BusLoadMeter,
    ControlError,
    SignalRule,
    Telemetry,
    TelemetryConfig,
    TelemetryError,
    acl_config,
    add_cli,
    control,
    decode,
    decode_f64,
    device_injector,
    encode_f64,
    frame_bits,
    make_zenoh_config,
    status,
    watch,
    zenoh_config_dict,
)
from tests.helpers import make_cell

ROOT = Path(__file__).resolve().parents[1]
CELL = "tcell"
WAIT_S = 10.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


class Collector:
    """A subscriber session of the test: samples by key, decoded, with their encodings."""

    def __init__(self, endpoint: str, pattern: str = "hil/**", zid: str | None = None):
        self.session = zenoh.open(make_zenoh_config(TelemetryConfig.client([endpoint], zid=zid)))
        self.sub = self.session.declare_subscriber(pattern, zenoh.handlers.FifoChannel(200_000))
        self.samples: dict[str, list[dict]] = {}
        self.encodings: dict[str, set[str]] = {}
        self.messages: dict[str, int] = {}

    def poll(self) -> None:
        while (sample := self.sub.try_recv()) is not None:
            key, enc = str(sample.key_expr), str(sample.encoding)
            self.encodings.setdefault(key, set()).add(enc)
            self.messages[key] = self.messages.get(key, 0) + 1
            self.samples.setdefault(key, []).extend(decode(enc, sample.payload.to_bytes()))

    def wait_for(self, counts: dict[str, int], timeout_s: float = WAIT_S) -> None:
        """Poll until each key has at least its count of samples (or time out)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            if all(len(self.samples.get(k, ())) >= n for k, n in counts.items()):
                time.sleep(0.05)  # anything extra that was on its way
                self.poll()
                return
            if time.monotonic() > deadline:
                return
            time.sleep(0.005)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def collector(endpoint):
    made = Collector(endpoint)
    yield made
    made.close()


class FakeDevice:
    """The device surface telemetry reads: node_id, kind, protocol, nmt_state, world_state()."""

    kind = "fake"
    protocol = "test protocol"

    def __init__(self, node_id: int):
        self.node_id = node_id
        self.nmt_state = NmtState.OPERATIONAL
        self.position_m = 0.0
        self.world_state_calls = 0

    def world_state(self) -> dict[str, float]:
        self.world_state_calls += 1
        return {"position_m": self.position_m, "odd name/x": 7.0}


def config(endpoint: str, **kw) -> TelemetryConfig:
    return TelemetryConfig(listen=[endpoint], **kw)


def private_file(path: Path, text: str) -> str:
    """A credentials file as the daemon accepts it: yours, mode 0600."""
    path.write_text(text)
    path.chmod(0o600)
    return str(path)


# --- safe defaults -------------------------------------------------------------------------
def test_generated_config_is_peer_mode_without_multicast_or_gossip_on_explicit_endpoints():
    entries = zenoh_config_dict(TelemetryConfig(), CELL)
    assert entries["mode"] == "peer"
    assert entries["scouting/multicast/enabled"] is False
    assert entries["scouting/gossip/enabled"] is False
    assert entries["listen/endpoints"] == ["tcp/127.0.0.1:7447"]
    assert entries["connect/endpoints"] == []
    assert entries["transport/link/protocols"] == ["tcp"]
    assert "access_control" not in entries  # control lives on its own session
    assert not any(k.startswith("transport/auth") for k in entries)
    generated = json.loads(str(make_zenoh_config(TelemetryConfig(), CELL)))
    assert generated["mode"] == "peer"
    assert generated["scouting"]["multicast"]["enabled"] is False
    assert generated["scouting"]["gossip"]["enabled"] is False
    assert generated["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]  # not Zenoh's tcp/[::]:0
    client = json.loads(str(make_zenoh_config(TelemetryConfig.client(["tcp/127.0.0.1:9"]))))
    assert client["listen"]["endpoints"] == [] and client["connect"]["endpoints"] == [
        "tcp/127.0.0.1:9"
    ]
    assert client["scouting"]["multicast"]["enabled"] is False
    router = zenoh_config_dict(TelemetryConfig(connect=["tcp/10.0.0.2:7447"]))
    assert router["connect/endpoints"] == ["tcp/10.0.0.2:7447"]


def _listening_sockets() -> set[tuple[str, str]]:
    """(file, local address) of the TCP sockets this process listens on (Linux /proc)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    found = set()
    for table in ("tcp", "tcp6"):
        path = Path(f"/proc/self/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:
                found.add((table, fields[1]))
    return found


@pytest.mark.skipif(not Path("/proc/self/net/tcp").exists(), reason="needs Linux /proc")
def test_session_listens_only_on_its_loopback_endpoint_and_clients_listen_nowhere(endpoint):
    port = int(endpoint.rsplit(":", 1)[1])
    before = _listening_sockets()
    with Telemetry(config(endpoint), CELL):
        assert _listening_sockets() - before == {("tcp", f"0100007F:{port:04X}")}
        client = zenoh.open(make_zenoh_config(TelemetryConfig.client([endpoint])))
        try:
            assert _listening_sockets() - before == {("tcp", f"0100007F:{port:04X}")}
        finally:
            client.close()


def test_a_busy_endpoint_fails_to_open_with_the_endpoint_named(endpoint):
    with Telemetry(config(endpoint), CELL):
        with pytest.raises(TelemetryError, match=f"cannot open.*{endpoint}.*in use"):
            Telemetry(config(endpoint), "other")


def test_bad_config_values_are_rejected_with_the_key_and_accepted_values():
    cases = [
        (dict(listen=["127.0.0.1:7447"]), "listen[0]", "<proto>/<host>:<port>"),
        (dict(connect=["tcp/host:99999"]), "connect[0]", "<proto>/<host>:<port>"),
        (dict(control=True), "credentials", "needs a credentials file"),
        (dict(control=True, allow=["mac:aa"]), "allow[0]", "zid, interface"),
        (dict(allow=["zid:XYZ"]), "allow[0]", "hex"),
        (dict(default_rate_hz=0), "default_rate_hz", "(0, 1e6]"),
        (dict(default_encoding="cbor"), "default_encoding", "json, f64"),
        (dict(queue_size=0), "queue_size", "1..10000000"),
        (dict(listen="tcp/127.0.0.1:1"), "listen", "must be a list"),
    ]
    for kwargs, key, accepted in cases:
        with pytest.raises(ConfigError) as err:
            TelemetryConfig(**kwargs)
        assert err.value.key == key and accepted in err.value.problem, (kwargs, str(err.value))
    with pytest.raises(ConfigError, match="encoding"):
        SignalRule("host/**", 10.0, "xml")
    with pytest.raises(ConfigError, match="key expression"):
        SignalRule("host/$$bad**x", 10.0)
    with pytest.raises(ConfigError, match="valid key chunk"):
        Telemetry(TelemetryConfig(listen=[]), "bad/cell")


def test_telemetry_table_of_a_cell_file_becomes_a_config():
    cfg = TelemetryConfig.from_table(
        "cell.toml",
        {
            "listen": ["tcp/127.0.0.1:7500"],
            "default_rate_hz": 20.0,
            "signal": [{"pattern": "host/**", "rate_hz": 200.0, "encoding": "f64"}],
        },
    )
    assert cfg.listen == ("tcp/127.0.0.1:7500",) and cfg.default_rate_hz == 20.0
    assert cfg.signals == (SignalRule("host/**", 200.0, "f64"),)
    with pytest.raises(ConfigError) as err:
        TelemetryConfig.from_table("cell.toml", {"listen": ["nope"]})
    assert str(err.value).startswith("cell.toml: telemetry.listen[0]:")


# --- samples, encodings, key space ------------------------------------------------------------
def test_device_signals_arrive_as_json_under_cell_node_signal_keys(endpoint, collector):
    device = FakeDevice(7)
    with Telemetry(config(endpoint, default_rate_hz=None), CELL) as tel:
        assert tel.wait_for_subscriber("7/position_m")
        for k in range(50):
            device.position_m = 0.01 * k
            tel.publish_devices([device], k * 1000)
        collector.wait_for({f"hil/{CELL}/7/position_m": 50, f"hil/{CELL}/7/nmt": 50})
    key = f"hil/{CELL}/7/position_m"
    assert collector.encodings[key] == {"application/json"}
    assert collector.samples[key] == [{"t_s": k * 1000 / 1e6, "value": 0.01 * k} for k in range(50)]
    assert len(collector.samples[f"hil/{CELL}/7/odd_name_x"]) == 50  # '/' and ' ' -> '_'
    nmt = collector.samples[f"hil/{CELL}/7/nmt"]
    assert nmt[0] == {"t_s": 0.0, "value": 5.0, "state": "OPERATIONAL"} and len(nmt) == 50


def test_high_rate_signal_arrives_as_little_endian_f64_batches(endpoint, collector):
    rules = [SignalRule("host/current_a", None, "f64")]
    tel = Telemetry(config(endpoint, signals=rules), CELL, start=False)
    try:
        assert tel.wait_for_subscriber("host/current_a")
        for k in range(1000):  # queued with the publisher stopped: drained as whole batches
            tel.publish_host({"current_a": 0.5 * k}, k * 4e-4)
        tel.start()
        key = f"hil/{CELL}/host/current_a"
        collector.wait_for({key: 1000})
    finally:
        tel.close()
    assert collector.encodings[key] == {F64_ENCODING}
    assert collector.samples[key] == [{"t_s": k * 4e-4, "value": 0.5 * k} for k in range(1000)]
    assert collector.messages[key] == 2  # 512 + 488 rows: one message per batch


def test_f64_codec_layout_and_malformed_payloads():
    payload = encode_f64([0.5, 1.0, 1.5, -2.0])
    assert payload[:8] == struct.pack("<HHI", 1, 2, 2)
    assert struct.unpack("<4d", payload[8:]) == (0.5, 1.0, 1.5, -2.0)
    assert decode_f64(payload) == [(0.5, 1.0), (1.5, -2.0)]
    with pytest.raises(ValueError, match="shorter than its 8-byte header"):
        decode_f64(b"\x01\x00")
    with pytest.raises(ValueError, match="header says 2x2 values"):
        decode_f64(payload[:-8])
    with pytest.raises(ValueError, match="version 7"):
        decode_f64(struct.pack("<HHI", 7, 2, 0))


# --- decimation ------------------------------------------------------------------------------
def test_decimation_publishes_the_chosen_rate_of_a_2500_hz_loop(endpoint, collector):
    rules = [
        SignalRule("host/a", 100.0),
        SignalRule("host/b", 1000.0, "f64"),
        SignalRule("host/c", None, "f64"),
    ]
    tel = Telemetry(config(endpoint, signals=rules, queue_size=10_000), CELL, start=False)
    try:
        assert tel.wait_for_subscriber("host/a")
        for k in range(2500):  # one second of a 2.5 kHz loop, host time k * 400 us
            tel.publish_host({"a": k, "b": k, "c": k, "d": k}, k * 400 * 1e-6)
        assert tel.queued == 100 + 1000 + 2500 + 50  # d: default 50 Hz
        tel.start()
        keys = {
            f"hil/{CELL}/host/{n}": c for n, c in (("a", 100), ("b", 1000), ("c", 2500), ("d", 50))
        }
        collector.wait_for(keys)
    finally:
        tel.close()
    assert {k: len(collector.samples[k]) for k in keys} == keys
    assert [s["value"] for s in collector.samples[f"hil/{CELL}/host/a"]] == [
        float(25 * i) for i in range(100)
    ]  # every 10 ms of host time, in phase


def test_devices_are_not_read_when_no_signal_is_due():
    device = FakeDevice(4)
    with Telemetry(TelemetryConfig(listen=[], default_rate_hz=50.0), CELL, start=False) as tel:
        for k in range(2500):
            tel.publish_devices([device], k * 400)  # 1 s of device time at 2.5 kHz
        assert device.world_state_calls == 50
        assert tel.queued == 50 * 3  # position_m, odd_name_x, nmt
        asked = []
        observe = tel.host_observer(lambda: asked.append(1) or {"x": 1.0})
        assert tel.host_due(0.0)  # nothing published yet
        for cycle in range(100):
            observe(cycle, cycle * 0.01)  # 100 Hz loop, 50 Hz default: every other cycle
        assert len(asked) == 50 and tel.queued == 150 + 50
        assert not tel.host_due(0.99) and tel.host_due(1.0)
    assert tel.dropped == 200  # closed before the publisher ever ran: counted, not lost


# --- the bounded queue -----------------------------------------------------------------------
def test_full_queue_drops_and_counts_and_publish_calls_never_block(endpoint, collector):
    tel = Telemetry(config(endpoint, default_rate_hz=None, queue_size=100), CELL, start=False)
    try:
        assert tel.wait_for_subscriber("host/x")
        done = threading.Event()

        def produce():
            for k in range(1000):
                tel.publish_host({"x": k}, k * 1e-3)
            done.set()

        producer = threading.Thread(target=produce, daemon=True)
        producer.start()
        producer.join(WAIT_S)
        assert done.is_set(), "publish_host blocked with the publisher thread stopped"
        assert tel.queued == 100 and tel.dropped == 900
        counters = tel.status_reply()["telemetry"]
        assert counters["dropped"] == 900
        assert counters["dropped_by_signal"] == {f"hil/{CELL}/host/x": 900}
        tel.start()
        key = f"hil/{CELL}/host/x"
        collector.wait_for({key: 100})
        assert tel.flush() and tel.published == 100
    finally:
        tel.close()
    assert [s["value"] for s in collector.samples[key]] == [float(k) for k in range(100)]


def test_a_blocked_subscriber_does_not_block_the_producer(endpoint):
    release = threading.Event()
    session = zenoh.open(make_zenoh_config(TelemetryConfig.client([endpoint])))
    try:
        session.declare_subscriber("hil/**", lambda sample: release.wait(WAIT_S))
        with Telemetry(config(endpoint, default_rate_hz=None, queue_size=256), CELL) as tel:
            assert tel.wait_for_subscriber("host/x")
            done = threading.Event()

            def produce():
                for k in range(20_000):
                    tel.publish_host({"x": k}, k * 1e-4)
                done.set()

            producer = threading.Thread(target=produce, daemon=True)
            producer.start()
            producer.join(WAIT_S)
            assert done.is_set(), "publish_host blocked behind a blocked subscriber"
            assert tel.dropped > 0  # the queue filled while Zenoh waited on the subscriber
            release.set()
            assert tel.flush(WAIT_S)
            assert tel.published + tel.dropped == 20_000  # every sample accounted for
    finally:
        release.set()
        session.close()


# --- bus load --------------------------------------------------------------------------------
def test_frame_bits_follow_the_worst_case_stuffing_formula():
    assert frame_bits(8) == 135 and frame_bits(0) == 55
    assert frame_bits(8, extended=True) == 160 and frame_bits(0, extended=True) == 80
    assert [frame_bits(n) for n in range(9)] == [55, 65, 75, 85, 95, 105, 115, 125, 135]


def test_bus_load_meter_reports_frames_per_second_and_percent_of_1_mbit():
    meter = BusLoadMeter()
    for k in range(3000):  # 3 s of device time: one 8-byte frame per ms
        meter.tap(k * 1000, "rx", 0x181, bytes(8))
    snap = meter.snapshot()
    assert snap["frames_total"] == 3000 and snap["bits_total"] == 3000 * 135
    assert snap["frames_per_s"] == pytest.approx(1000.0)
    assert snap["load_percent"] == pytest.approx(13.5)
    assert snap["window_s"] == pytest.approx(1.0, abs=0.11)


# --- status ----------------------------------------------------------------------------------
def test_status_answers_nodes_nmt_cycle_mode_and_bus_load(endpoint):
    cell = make_cell((4, 5), host_nodes=False)
    try:
        with Telemetry(config(endpoint), CELL) as tel:
            tel.attach_device_side(cell.side)
            mark = cell.mark()
            cell.nmt(0x01, 4)  # start node 4 only
            cell.sync(200)
            reply = status(TelemetryConfig.client([endpoint]), CELL)
            seen = cell.frames[mark:]
    finally:
        cell.close()
    assert reply["cell"] == CELL and reply["mode"] == "stepped" and reply["cycle"] == 200
    assert reply["t_s"] == pytest.approx(0.2)
    assert [(n["node_id"], n["kind"], n["nmt"]) for n in reply["nodes"]] == [
        (4, "stepper_card", "OPERATIONAL"),
        (5, "stepper_card", "PRE_OPERATIONAL"),
    ]
    assert reply["nodes"][0]["protocol"] == "CANopen CiA 402 (4-axis stepper)"
    bus = reply["bus"]
    assert bus["frames_total"] == len(seen)
    assert bus["bits_total"] == sum(frame_bits(len(f.data)) for f in seen)
    assert 900 <= bus["frames_per_s"] <= len(seen) / 0.19  # >= the SYNCs, 1 per ms
    assert bus["load_percent"] == pytest.approx(bus["bits_per_s"] / 1e4, rel=1e-3)
    assert reply["telemetry"]["dropped"] == 0 and reply["telemetry"]["control"] == []


def test_attached_device_side_publishes_world_state_of_the_cards(endpoint, collector):
    cell = make_cell((4,), host_nodes=False)
    try:
        with Telemetry(config(endpoint, default_rate_hz=100.0), CELL) as tel:
            tel.attach_device_side(cell.side)
            assert tel.wait_for_subscriber("4/axis0.real_steps")
            cell.sync(100)  # 100 ms of device time at 100 Hz: 10 samples per signal
            key = f"hil/{CELL}/4/axis0.issued_steps"
            collector.wait_for({key: 10, f"hil/{CELL}/4/nmt": 10})
    finally:
        cell.close()
    assert len(collector.samples[key]) == 10
    assert [s["t_s"] for s in collector.samples[key]] == pytest.approx(
        [0.001 + 0.01 * i for i in range(10)]
    )
    assert {s["state"] for s in collector.samples[f"hil/{CELL}/4/nmt"]} == {"PRE_OPERATIONAL"}


# --- control ---------------------------------------------------------------------------------
def test_control_queryables_are_absent_by_default(endpoint):
    injected = []
    with Telemetry(config(endpoint), CELL) as tel:
        assert tel.serve_control(inject=lambda *a: injected.append(a)) == []
        client = zenoh.open(make_zenoh_config(TelemetryConfig.client([endpoint])))
        try:
            time.sleep(0.2)
            replies = list(
                client.get(
                    f"hil/{CELL}/@control/inject",
                    timeout=1.0,
                    payload=json.dumps({"node": 4, "fault": "x"}),
                )
            )
            star = list(client.get(f"hil/{CELL}/@control/*", timeout=1.0))
        finally:
            client.close()
        with pytest.raises(TelemetryError, match="control is off there"):
            control(
                TelemetryConfig.client([endpoint]),
                CELL,
                "inject",
                timeout_s=0.5,
                node=4,
                fault="driver_alarm",
            )
    assert replies == [] and star == [] and injected == []


def test_control_works_when_enabled_and_only_for_allowed_users(endpoint, tmp_path):
    control_ep = f"tcp/127.0.0.1:{free_port()}"
    credentials = private_file(tmp_path / "ops.cred", "op:op-secret\nviewer:viewer-secret\n")
    op = TelemetryConfig.client([control_ep], credentials=credentials, user="op")
    viewer = TelemetryConfig.client([control_ep], credentials=credentials, user="viewer")
    cell = make_cell((4,), host_nodes=False)
    calls = []
    try:
        cfg = config(
            endpoint,
            control=True,
            control_listen=[control_ep],
            credentials=credentials,
            allow=["username:op"],
        )
        with Telemetry(cfg, CELL) as tel:
            keys = tel.serve_control(
                inject=device_injector(cell.side.devices, cell.side.dispatcher.run_locked),
                pause=lambda paused: calls.append(("pause", paused)),
                step=lambda cycles: calls.append(("step", cycles)) or {"cycles_done": cycles},
                set_input=lambda name, value: calls.append(("input", name, value)),
            )
            assert keys == [
                f"hil/{CELL}/@control/{a}" for a in ("inject", "pause", "step", "input")
            ]
            reply = control(op, CELL, "inject", node=4, fault="driver_alarm", params={"axis": 1})
            assert reply == {"ok": True, "action": "inject"}
            assert cell.card.alarm_axes == 0b10
            assert control(op, CELL, "step", cycles=3) == {
                "ok": True,
                "action": "step",
                "cycles_done": 3,
            }
            control(op, CELL, "pause", paused=False)
            control(op, CELL, "input", name="set_point", value=2)
            assert calls == [("step", 3), ("pause", False), ("input", "set_point", 2.0)]
            with pytest.raises(ControlError, match=r"node 9 is not in the cell \(nodes 4\)"):
                control(op, CELL, "inject", node=9, fault="driver_alarm")
            with pytest.raises(
                ControlError,
                match="has no live fault 'melt'; accepted: driver_alarm, clear_driver_alarm",
            ):
                control(op, CELL, "inject", node=4, fault="melt")
            with pytest.raises(ControlError, match="field 'cycles': 0 outside"):
                control(op, CELL, "step", cycles=0)
            with pytest.raises(ControlError, match="missing field 'fault'"):
                control(op, CELL, "inject", node=4)
            assert cell.card.alarm_axes == 0b10  # bad requests changed nothing
            with pytest.raises(TelemetryError, match="user 'viewer'.*not allowed"):
                control(
                    viewer,
                    CELL,
                    "inject",
                    timeout_s=1.0,
                    node=4,
                    fault="clear_driver_alarm",
                    params={"axis": 1},
                )
            assert cell.card.alarm_axes == 0b10
            # everyone still reads telemetry and status, without credentials
            assert status(TelemetryConfig.client([endpoint]), CELL)["telemetry"]["control"] == keys
    finally:
        cell.close()


def test_acl_denies_by_default_and_allows_control_only_to_listed_users(tmp_path):
    credentials = private_file(tmp_path / "c", "op:op-secret\nalt:alt-secret\nro:ro-secret\n")
    cfg = TelemetryConfig(
        control=True, credentials=credentials, allow=["username:op", "username:alt"]
    )
    acl = acl_config(cfg, CELL)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert acl["rules"] == [
        {
            "id": "control",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["query", "reply", "declare_queryable"],
            "key_exprs": [f"hil/{CELL}/@control/**"],
        }
    ]
    assert acl["subjects"] == [{"id": "control_users", "usernames": ["op", "alt"]}]
    assert acl["policies"] == [
        {"id": "control_users_control", "rules": ["control"], "subjects": ["control_users"]}
    ]
    everyone = acl_config(TelemetryConfig(control=True, credentials=credentials), CELL)
    assert everyone["subjects"][0]["usernames"] == ["alt", "op", "ro"]  # the whole file
    generated = json.loads(str(make_zenoh_config(cfg, CELL, control=True)))  # Zenoh accepts it
    assert generated["access_control"]["subjects"][0]["usernames"] == ["op", "alt"]
    assert generated["transport"]["auth"]["usrpwd"]["dictionary_file"] == credentials
    assert generated["scouting"]["multicast"]["enabled"] is False
    assert generated["listen"]["endpoints"] == ["tcp/127.0.0.1:7448"]


# --- shutdown and processes --------------------------------------------------------------------
_EXIT_SCRIPT = """
import sys, zenoh
from hil.telemetry import Telemetry, TelemetryConfig
tel = Telemetry(TelemetryConfig(listen=[sys.argv[1]], control=True, control_listen=[sys.argv[2]],
                                credentials=sys.argv[3]), "x")
tel.serve_status(lambda: {{"mode": "stepped"}})
tel.serve_control(pause=lambda paused: None)
{subscriber}
tel.publish_host({{"v": 1.0}}, 0.0)
{close}
print("done", flush=True)
"""
CALLBACK_SUBSCRIBER = 'tel.session.declare_subscriber("hil/**", lambda sample: None)'


@pytest.mark.parametrize(
    "subscriber, close",
    [
        (CALLBACK_SUBSCRIBER, "tel.close()"),
        (CALLBACK_SUBSCRIBER, "with tel: pass"),
        ("", "pass"),  # forgotten close: our own queryables and threads never hold exit
    ],
    ids=["close", "context-manager", "forgotten-close-without-callbacks"],
)
def test_closed_session_leaves_no_thread_that_blocks_interpreter_exit(
    endpoint, subscriber, close, tmp_path
):
    script = _EXIT_SCRIPT.format(subscriber=subscriber, close=close)
    credentials = private_file(tmp_path / "c", "op:op-secret\n")
    result = subprocess.run(
        [sys.executable, "-c", script, endpoint, f"tcp/127.0.0.1:{free_port()}", credentials],
        cwd=ROOT,
        timeout=30,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "done"


def test_forked_child_cannot_use_the_parents_session(endpoint):
    tel = Telemetry(config(endpoint), CELL)
    try:
        pid = os.fork()
        if pid == 0:  # child: must refuse, and must not touch the parent's session
            code = 3
            try:
                tel.publish_host({"x": 1.0}, 0.0)
            except TelemetryError as err:
                code = 0 if "does not survive fork" in str(err) else 4
            except BaseException:  # noqa: BLE001
                code = 5
            tel.close()
            os._exit(code)
        deadline = time.monotonic() + WAIT_S
        while (done := os.waitpid(pid, os.WNOHANG)) == (0, 0) and time.monotonic() < deadline:
            time.sleep(0.01)
        if done == (0, 0):
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            pytest.fail("forked child hung")
        assert os.waitstatus_to_exitcode(done[1]) == 0
        tel.publish_host({"x": 1.0}, 0.0)  # the parent's session is unharmed
        assert tel.flush()
    finally:
        tel.close()


# --- CLI -------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil")
    add_cli(parser.add_subparsers(dest="command", required=True))
    return parser


def _run_cli(argv: list[str]) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code)
    return args.func(args)


def test_cli_help_and_usage_errors_exit_2(capsys):
    assert _run_cli(["watch", "--help"]) == 0
    assert "PATTERN" in capsys.readouterr().out
    assert _run_cli(["status", "--help"]) == 0
    assert "--cell" in capsys.readouterr().out
    assert _run_cli(["status", "--connect", "localhost"]) == 2
    assert "--connect" in capsys.readouterr().err
    assert _run_cli(["watch", "hil/$*x/**x"]) == 2
    assert "not a valid Zenoh key expression" in capsys.readouterr().err
    assert _run_cli(["watch", "--duration", "-1"]) == 2
    assert _run_cli(["status", "--timeout", "soon"]) == 2
    assert _run_cli(["status", "--bogus"]) == 2


def test_cli_status_prints_the_cell_or_exits_1_without_a_daemon(endpoint, capsys):
    assert _run_cli(["status", "--connect", endpoint, "--timeout", "0.5"]) == 1
    assert "no reply from hil/*/@status" in capsys.readouterr().err
    with Telemetry(config(endpoint), CELL) as tel:
        tel.serve_status(
            lambda: {
                "mode": "realtime",
                "cycle": 12,
                "t_s": 0.012,
                "nodes": [
                    {
                        "node_id": 4,
                        "kind": "stepper_card",
                        "protocol": "CiA 402",
                        "nmt": "OPERATIONAL",
                    }
                ],
            }
        )
        assert _run_cli(["status", "--connect", endpoint]) == 0
        text = capsys.readouterr().out
        assert _run_cli(["status", "--connect", endpoint, "--cell", CELL, "--json"]) == 0
        as_json = json.loads(capsys.readouterr().out)
    assert f"cell {CELL}: real time, cycle 12" in text and "OPERATIONAL" in text
    assert as_json["cycle"] == 12 and as_json["nodes"][0]["node_id"] == 4


def _publish_while(tel: Telemetry, stop: threading.Event) -> None:
    k = 0
    while not stop.is_set():
        tel.publish_host({"x": float(k)}, k * 0.01)
        k += 1
        time.sleep(0.01)


@pytest.mark.parametrize("plain", [True, False])
def test_watch_prints_samples_as_lines_or_a_table(endpoint, plain):
    out = io.StringIO()
    with Telemetry(config(endpoint, default_rate_hz=None), CELL) as tel:
        stop = threading.Event()
        feeder = threading.Thread(target=_publish_while, args=(tel, stop), daemon=True)
        feeder.start()
        try:
            seen = watch(
                f"{CELL}/host/*",
                TelemetryConfig.client([endpoint]),
                plain=plain,
                out=out,
                duration_s=1.5,
                refresh_s=0.2,
            )
        finally:
            stop.set()
            feeder.join()
    assert seen > 10
    text = out.getvalue()
    if plain:
        lines = [line.split() for line in text.splitlines()]
        assert len(lines) == seen
        assert all(parts[0] == f"hil/{CELL}/host/x" and len(parts) == 3 for parts in lines)
        values = [float(parts[2]) for parts in lines]
        assert values == sorted(values) and float(lines[0][1]) == pytest.approx(values[0] * 0.01)
    else:
        assert text.startswith("\x1b[H\x1b[2J") and f"hil/{CELL}/host/x" in text
        assert "application/json" in text and "rate/s" in text
