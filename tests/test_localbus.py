"""The local bus: `hil up`'s default, a cross-process bus on loopback TCP (socketcand raw mode).

A daemon and a host in two processes give the in-process run's frames byte for
byte; python-can's own socketcand interface joins with no code of ours; a
missing daemon or a taken port is a one-line error with exit code 2; junk from a
client changes nothing for the others.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil import localbus
from hil.bus import BusSpec, BusSpecError, parse_bus_spec
from hil.cell import default_cell
from hil.cli import main
from hil.daemon import Daemon

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "tentacle.toml"
HIL = [sys.executable, "-m", "hil.cli"]
READ_DEVICE_TYPE = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def daemon():
    """The default cell in this process, served on a free loopback port, stepped time."""
    port = free_port()
    d = Daemon(BusSpec("local", "cell", port), default_cell(), stepped=True)
    d.start()
    yield d, port
    d.stop()


def recv_id(bus: can.BusABC, can_id: int, timeout: float = 5.0) -> can.Message:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == can_id:
            return msg
    raise AssertionError(f"no frame 0x{can_id:03X} within {timeout} s")


def test_bus_spec_forms():
    assert parse_bus_spec("local:cell") == BusSpec("local", "cell", localbus.DEFAULT_PORT)
    assert parse_bus_spec("local:rig-2@29600") == BusSpec("local", "rig-2", 29600)
    assert str(parse_bus_spec("local:rig@29600")) == "local:rig@29600"
    for bad in ("local:cell@0", "local:cell@99999", "local:cell@x", "local:"):
        with pytest.raises(BusSpecError, match="accepted forms: local:<channel>"):
            parse_bus_spec(bad)


def test_our_interface_reads_the_device_type_by_sdo(daemon):
    _, port = daemon
    bus = can.Bus(interface="hil_local", channel="cell", port=port)
    try:
        bus.send(can.Message(arbitration_id=0x604, data=READ_DEVICE_TYPE, is_extended_id=False))
        reply = recv_id(bus, 0x584)
        assert reply.data[:4] == bytes([0x43, 0x00, 0x10, 0x00])
        assert int.from_bytes(reply.data[4:], "little") & 0xFFFF == 402  # CiA 402 stepper card
    finally:
        bus.shutdown()


def test_python_cans_socketcand_interface_joins_without_our_code(daemon):
    _, port = daemon
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="cell")
    try:
        bus.send(can.Message(arbitration_id=0x604, data=READ_DEVICE_TYPE, is_extended_id=False))
        assert recv_id(bus, 0x584).data[:4] == bytes([0x43, 0x00, 0x10, 0x00])
    finally:
        bus.shutdown()


def test_a_clients_frame_reaches_the_other_clients_but_not_itself(daemon):
    _, port = daemon
    a = can.Bus(interface="hil_local", channel="cell", port=port)
    b = can.Bus(interface="hil_local", channel="cell", port=port)
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        assert recv_id(b, 0x123).data == b"\x01\x02"
        a.send(can.Message(arbitration_id=0x18FF0001, data=b"\xaa", is_extended_id=True))
        got = recv_id(b, 0x18FF0001)
        assert got.is_extended_id and got.data == b"\xaa"
        assert all(
            m is None or m.arbitration_id not in (0x123, 0x18FF0001)
            for m in (a.recv(0.2) for _ in range(3))
        )
    finally:
        a.shutdown()
        b.shutdown()


def test_junk_from_one_client_changes_nothing_for_the_others(daemon):
    d, port = daemon
    with socket.create_connection(("127.0.0.1", port)) as raw:
        raw.sendall(
            b"< open nosuch >< open cell >< rawmode >< send 7FF 9 >< send XYZ 1 00 >"
            + b"x" * 5000
            + b"< send 604 2 40 >"
            + b"<"
            + b"y" * 1000
        )
        time.sleep(0.2)
        greeting = raw.recv(4096)
    assert greeting.startswith(b"< hi >< error no channel nosuch")
    assert d.side.dispatcher.frames_rx == 0  # no malformed element became a frame
    bus = can.Bus(interface="hil_local", channel="cell", port=port)
    try:
        bus.send(can.Message(arbitration_id=0x604, data=READ_DEVICE_TYPE, is_extended_id=False))
        recv_id(bus, 0x584)
    finally:
        bus.shutdown()


def test_the_servers_element_of_a_device_data_frame_is_frame_elements():
    """Device frames reach the server as (ID, data) without a can.Message: the element it
    formats is frame_element's for the same frame and time stamp."""
    server = localbus.LocalBusServer("codec", free_port())
    try:
        client = localbus._Client(server, None, "test")
        server.members = (client,)
        before = time.time()
        assert server._data_from_devices(0x1A5, bytes([0, 0xAB, 0x7F])) is True
        element = client.queue.popleft()
        stamp = float(element.split()[3])
        assert before - 1e-6 <= stamp <= time.time() + 1e-6
        msg = can.Message(
            arbitration_id=0x1A5, data=bytes([0, 0xAB, 0x7F]), timestamp=stamp, is_extended_id=False
        )
        assert element == localbus.frame_element(msg)
        server.members = ()
        assert server._data_from_devices(0x080, b"") is True and not client.queue
    finally:
        server.members = ()
        server.close()


def test_codec_round_trip_and_rejections():
    msg = can.Message(arbitration_id=0x581, data=bytes(range(8)), is_extended_id=False)
    words = localbus.send_element(msg).decode()[2:-2].split()
    assert words[0] == "send" and localbus.parse_send(words[1:]).data == msg.data
    frame = localbus.frame_element(msg).decode()[2:-2].split()
    assert localbus.parse_frame(frame[1:]).data == msg.data
    for bad in (
        ["800", "0"],
        ["12", "0"],
        ["123", "9"] + ["00"] * 9,
        ["123", "2", "00"],
        ["123", "1", "100"],
    ):
        with pytest.raises(ValueError):
            localbus.parse_send(bad)


def test_host_against_no_daemon_is_one_line_and_exit_2(capsys):
    port = free_port()
    assert main(["host", str(SCENARIO), "--bus", f"local:cell@{port}", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"no daemon at 127.0.0.1:{port}" in err
    assert "hil up --bus local:cell" in err


def test_up_on_a_taken_port_is_one_line_and_exit_2(capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        assert main(["up", "--bus", f"local:cell@{port}", "--stepped"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"cannot listen on 127.0.0.1:{port}" in err


def test_daemon_and_host_in_two_processes_give_the_in_process_frames(tmp_path):
    port = free_port()
    spec = f"local:cell@{port}"
    daemon_log, out = tmp_path / "daemon-frames.log", tmp_path / "up.out"
    with out.open("w") as sink:
        daemon = subprocess.Popen(
            [
                *HIL,
                "up",
                "--bus",
                spec,
                "--cell",
                str(SCENARIO),
                "--stepped",
                "--frame-log",
                str(daemon_log),
            ],
            cwd=REPO,
            stdout=sink,
            stderr=subprocess.STDOUT,
            text=True,
        )
    try:
        deadline = time.monotonic() + 60
        while "ready" not in out.read_text():
            assert daemon.poll() is None and time.monotonic() < deadline, out.read_text()
            time.sleep(0.05)
        host = subprocess.run(
            [*HIL, "host", str(SCENARIO), "--bus", spec, "--duration", "0.5"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        daemon.terminate()
        assert daemon.wait(timeout=30) == 0
    assert host.returncode == 0, host.stderr
    assert "0 handler errors" in out.read_text()
    in_process_log = tmp_path / "inproc-frames.log"
    subprocess.run(
        [*HIL, "run", str(SCENARIO), "--duration", "0.5", "--frame-log", str(in_process_log)],
        cwd=REPO,
        check=True,
        capture_output=True,
        timeout=300,
    )
    across = daemon_log.read_text().splitlines()
    assert len(across) > 2000
    assert across == in_process_log.read_text().splitlines()
