"""Authenticated telemetry control: who may reach @control, and what a control request may say.

Real Zenoh sessions on loopback, a free TCP port pair per test (telemetry and control
endpoints), no multicast. The daemon side is a :class:`Telemetry` with control on and a
real stepper card behind ``@control/inject``; each client is a second session of its own.
A refusal is checked only after a valid client of the same daemon got its reply, so a
broken daemon cannot make a refusal test pass.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import canopen
import pytest
import zenoh

from hil.cli import main as hil_main
from hil.config import ConfigError
from hil.scenario import load_scenario, run_scenario
from hil.telemetry import (
    LIVE_FAULTS,
    ControlError,
    Telemetry,
    TelemetryConfig,
    TelemetryError,
    check_fault,
    control,
    control_zenoh_config_dict,
    device_injector,
    load_credentials,
    make_zenoh_config,
    status,
    zenoh_config_dict,
)
from hil.telemetry.requests import input_parser, parse_request
from tests.helpers import make_cell

ROOT = Path(__file__).resolve().parents[1]
CELL = "authcell"
WAIT_S = 10.0  # a valid request on a loaded machine
REFUSED_S = 1.0  # how long a refused client waits for a queryable it must never see


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def private_file(path: Path, text: str, mode: int = 0o600) -> str:
    path.write_text(text)
    path.chmod(mode)
    return str(path)


@pytest.fixture
def daemon(tmp_path):
    """A control-enabled telemetry session over a real stepper card (node 4); ``op`` may
    control, ``viewer`` is in the file but not allowed."""
    telemetry_ep, control_ep = free_endpoint(), free_endpoint()
    credentials = private_file(tmp_path / "daemon.cred", "op:op-secret-1\nviewer:viewer-pw-1\n")
    cell = make_cell((4,), host_nodes=False)
    cfg = TelemetryConfig(
        listen=[telemetry_ep],
        control=True,
        control_listen=[control_ep],
        credentials=credentials,
        allow=["username:op"],
    )
    try:
        with Telemetry(cfg, CELL) as tel:
            tel.serve_control(
                inject=device_injector(cell.side.devices, cell.side.dispatcher.run_locked),
                pause=lambda paused: {"paused": paused},
            )
            yield tel, cell, telemetry_ep, control_ep, tmp_path
    finally:
        cell.close()


def client(control_ep: str, tmp_path: Path, line: str | None, **kw) -> TelemetryConfig:
    if line is None:
        return TelemetryConfig.client([control_ep], **kw)
    name = f"client{len(list(tmp_path.iterdir()))}.cred"
    return TelemetryConfig.client(
        [control_ep], credentials=private_file(tmp_path / name, line), **kw
    )


def assert_valid_client_controls(daemon) -> None:
    tel, cell, _, control_ep, tmp_path = daemon
    op = client(control_ep, tmp_path, "op:op-secret-1\n")
    assert control(
        op, CELL, "inject", timeout_s=WAIT_S, node=4, fault="driver_alarm", params={"axis": 2}
    ) == {"ok": True, "action": "inject"}
    assert cell.card.alarm_axes == 0b100


def assert_refused(daemon, config: TelemetryConfig) -> None:
    """No control queryable is reachable, the request changes nothing, and (for a session
    that failed to authenticate) the control session never admitted it as a peer."""
    tel, cell, *_ = daemon
    before = cell.card.alarm_axes
    with pytest.raises(TelemetryError, match="not allowed"):
        control(
            config,
            CELL,
            "inject",
            timeout_s=REFUSED_S,
            node=4,
            fault="clear_driver_alarm",
            params={"axis": 2},
        )
    assert cell.card.alarm_axes == before


# --- who may reach @control ------------------------------------------------------------------
def test_valid_credentials_of_an_allowed_user_control_the_cell(daemon):
    assert_valid_client_controls(daemon)
    tel, cell, _, control_ep, tmp_path = daemon
    op = client(control_ep, tmp_path, "op:op-secret-1\n")
    assert control(op, CELL, "pause", timeout_s=WAIT_S, paused=True) == {
        "ok": True,
        "action": "pause",
        "paused": True,
    }


def test_a_session_without_credentials_cannot_connect_for_control_but_reads_telemetry(daemon):
    assert_valid_client_controls(daemon)
    tel, cell, telemetry_ep, control_ep, tmp_path = daemon
    anonymous = client(control_ep, tmp_path, None)
    session = zenoh.open(make_zenoh_config(anonymous))
    try:
        replies = list(
            session.get(f"hil/{CELL}/@control/pause", timeout=REFUSED_S, payload='{"paused": true}')
        )
        assert replies == []
        assert list(session.info.peers_zid()) == []  # the link was refused
    finally:
        session.close()
    assert_refused(daemon, anonymous)
    # read-only telemetry and @status stay open to local peers, as without control
    reply = status(TelemetryConfig.client([telemetry_ep]), CELL, timeout_s=WAIT_S)
    assert reply["telemetry"]["control_listen"] == [control_ep]


def test_a_wrong_password_cannot_connect(daemon):
    assert_valid_client_controls(daemon)
    tel, _, _, control_ep, tmp_path = daemon
    wrong = client(control_ep, tmp_path, "op:not-the-password\n")
    session = zenoh.open(make_zenoh_config(wrong))
    try:
        assert list(session.get(f"hil/{CELL}/@control/pause", timeout=REFUSED_S)) == []
        assert list(session.info.peers_zid()) == []
    finally:
        session.close()
    assert_refused(daemon, wrong)


def test_a_spoofed_zid_of_the_operator_gets_nothing(daemon):
    tel, _, _, control_ep, tmp_path = daemon
    operator_zid = "a1b2c3d4e5f60718"
    operator = client(control_ep, tmp_path, "op:op-secret-1\n", zid=operator_zid)
    assert control(operator, CELL, "pause", timeout_s=WAIT_S, paused=False)["ok"]
    # the same zid (it shows in ps) without the password, or with another user's: nothing
    assert_refused(daemon, client(control_ep, tmp_path, None, zid=operator_zid))
    assert_refused(daemon, client(control_ep, tmp_path, "op:guessed-password\n", zid=operator_zid))
    assert_refused(daemon, client(control_ep, tmp_path, "viewer:viewer-pw-1\n", zid=operator_zid))


def test_an_authenticated_user_not_allowed_by_the_acl_gets_no_reply(daemon):
    assert_valid_client_controls(daemon)
    tel, _, _, control_ep, tmp_path = daemon
    viewer = client(control_ep, tmp_path, "viewer:viewer-pw-1\n")
    assert_refused(daemon, viewer)


def test_zid_or_interface_allow_lists_alone_are_refused_for_control_with_the_reason(tmp_path):
    cases = [
        (["zid:a1b2c3"], "allow[0]", "chosen by the peer itself"),
        (["interface:lo"], "allow[0]", "every local process"),
        (["link_protocol:tcp"], "allow[0]", "everyone who speaks it"),
        (["cert_common_name:op"], "allow[0]", "mutual TLS"),
        ([], "credentials", "a zid or interface allow-list alone authenticates nobody"),
    ]
    for allow, key, why in cases:
        with pytest.raises(ConfigError) as err:
            TelemetryConfig(control=True, allow=allow)
        assert err.value.key == key and why in err.value.problem, str(err.value)
    credentials = private_file(tmp_path / "c", "op:op-secret-1\n")
    with pytest.raises(ConfigError, match=r"allow\[1\].*'interface:lo' cannot authorize"):
        TelemetryConfig(
            control=True, credentials=credentials, allow=["username:op", "interface:lo"]
        )
    with pytest.raises(
        ConfigError,
        match=r"user 'eve' is not in the credentials file .*"
        r"\(users: op\)",
    ):
        TelemetryConfig(control=True, credentials=credentials, allow=["username:eve"])


def test_hil_run_with_a_zid_allow_list_for_control_exits_2_naming_flag_and_reason(capsys, tmp_path):
    scenario = str(ROOT / "scenarios" / "tentacle.toml")
    assert (
        hil_main(["run", scenario, "--telemetry-control", "--telemetry-allow", "zid:a1b2c3"]) == 2
    )
    err = capsys.readouterr().err
    assert err.startswith(
        "hil: error: --telemetry-allow: --telemetry-allow[0]: 'zid:a1b2c3' "
        "cannot authorize control: a Zenoh ID is chosen by the peer itself"
    )
    assert hil_main(["run", scenario, "--telemetry-control"]) == 2
    assert (
        "--telemetry-credentials: control=True needs a credentials file" in capsys.readouterr().err
    )
    loose = private_file(tmp_path / "loose.cred", "op:op-secret-1\n", 0o644)
    assert hil_main(["run", scenario, "--telemetry-control", "--telemetry-credentials", loose]) == 2
    assert (
        f"{loose}: mode: mode 0644 lets other users read or change the passwords; "
        f"accepted: 0600 or stricter (run chmod 600 {loose})" in capsys.readouterr().err
    )


# --- the credentials file ----------------------------------------------------------------------
def test_credentials_file_must_be_private_and_well_formed_and_errors_never_echo_a_password(
    tmp_path,
):
    good = private_file(tmp_path / "good", "op:op-secret-1\n\nalt:a;b:c#d~!\r\n")
    assert load_credentials(good) == {"op": "op-secret-1", "alt": "a;b:c#d~!"}
    cases = [
        ("op:op-secret-1\n", 0o640, "mode", "mode 0640 lets other users"),
        ("op:op-secret-1\n", 0o604, "mode", "0600 or stricter"),
        ("# ops\nop:op-secret-1\n", 0o600, "line 1", "expected user:password"),
        ("op:long-enough\nx y:aaaaaaaaaa\n", 0o600, "line 2", "expected user:password"),
        ("op:sevenpw\n", 0o600, "line 1", "8-128 printable ASCII"),
        ("op:has=equals\n", 0o600, "line 1", "no '='"),
        ("op: leading-blank\n", 0o600, "line 1", "no blanks"),
        ("op:op-secret-1\nop:op-secret-2\n", 0o600, "line 2", "listed twice"),
        ("\n\n", 0o600, "-", "no user"),
    ]
    for i, (text, mode, key, problem) in enumerate(cases):
        path = private_file(tmp_path / f"bad{i}", text, mode)
        with pytest.raises(ConfigError) as err:
            load_credentials(path)
        assert err.value.key == key and problem in err.value.problem, (text, str(err.value))
        for secret in ("secret", "sevenpw", "equals", "leading"):
            assert secret not in str(err.value)
    with pytest.raises(ConfigError, match="credentials file not found"):
        load_credentials(tmp_path / "missing")
    with pytest.raises(ConfigError, match="not a regular file"):
        load_credentials(tmp_path)


@pytest.mark.skipif(os.geteuid() != 0, reason="changing a file's owner needs root")
def test_credentials_file_owned_by_someone_else_is_refused(tmp_path):
    path = private_file(tmp_path / "theirs", "op:op-secret-1\n")
    os.chown(path, 12345, -1)
    with pytest.raises(ConfigError) as err:
        load_credentials(path)
    assert err.value.key == "owner" and "owned by uid 12345" in err.value.problem


def test_a_client_with_several_users_in_its_file_names_one(tmp_path):
    path = private_file(tmp_path / "both", "op:op-secret-1\nalt:alt-secret\n")
    with pytest.raises(ConfigError, match="has 2 users; name one"):
        TelemetryConfig.client(["tcp/127.0.0.1:7448"], credentials=path)
    with pytest.raises(ConfigError, match="'eve' is not in the credentials file"):
        TelemetryConfig.client(["tcp/127.0.0.1:7448"], credentials=path, user="eve")
    entries = zenoh_config_dict(
        TelemetryConfig.client(["tcp/127.0.0.1:7448"], credentials=path, user="alt")
    )
    assert entries["transport/auth/usrpwd/user"] == "alt"
    assert entries["transport/auth/usrpwd/password"] == "alt-secret"


def test_control_session_listens_only_on_its_loopback_endpoint_without_multicast(tmp_path):
    credentials = private_file(tmp_path / "c", "op:op-secret-1\n")
    cfg = TelemetryConfig(
        control=True, credentials=credentials, zenoh_options={"scouting/multicast/enabled": True}
    )
    entries = control_zenoh_config_dict(cfg, CELL)
    assert entries["mode"] == "peer"
    assert entries["scouting/multicast/enabled"] is False  # zenoh_options cannot loosen it
    assert entries["scouting/gossip/enabled"] is False
    assert entries["listen/endpoints"] == ["tcp/127.0.0.1:7448"]
    assert entries["connect/endpoints"] == []
    assert entries["transport/auth/usrpwd/dictionary_file"] == credentials
    telemetry = zenoh_config_dict(cfg, CELL)
    assert "access_control" not in telemetry
    assert not any(k.startswith("transport/auth") for k in telemetry)  # daemon never logs in


# --- what a control request may say -------------------------------------------------------------
def test_non_finite_numbers_are_refused_with_the_field_named():
    request = parse_request(b'{"name": "max_speed_sps", "value": Infinity}')
    parse = input_parser({"max_speed_sps": (0.5, 2.4e6)})
    for payload, match in [
        (
            b'{"name": "max_speed_sps", "value": Infinity}',
            "field 'value': Infinity is not a finite number",
        ),
        (b'{"name": "max_speed_sps", "value": -Infinity}', "-Infinity is not a finite"),
        (b'{"name": "max_speed_sps", "value": NaN}', "NaN is not a finite"),
        (b'{"name": "max_speed_sps", "value": 1e999}', "1e999 is not a finite"),
        (b'{"name": "max_speed_sps", "value": true}', "True is not a number"),
        (b'{"name": "max_speed_sps", "value": "fast"}', "'fast' is not a number"),
        (
            b'{"name": "max_speed_sps", "value": 3e6}',
            r"out of range for input 'max_speed_sps'; "
            r"accepted: a finite number in 0.5..2.4e\+06",
        ),
        (b'{"name": "gain", "value": 1}', "unknown input 'gain'; accepted: max_speed_sps"),
        (b'{"name": "max_speed_sps", "vlaue": 1}', "unknown field 'vlaue'; accepted: name, value"),
        (b'{"name": "max_speed_sps"}', "missing field 'value'"),
    ]:
        with pytest.raises(ControlError, match=match):
            parse(parse_request(payload))
    assert request["name"] == "max_speed_sps"
    assert parse(parse_request(b'{"name": "max_speed_sps", "value": 8000}')) == (
        "max_speed_sps",
        8000.0,
    )


def test_live_faults_are_checked_against_the_declared_table():
    with pytest.raises(
        ControlError,
        match=r"no live fault 'melt'; accepted: driver_alarm, "
        r"clear_driver_alarm, load_torque",
    ):
        check_fault("stepper_card", 4, "melt", {})
    with pytest.raises(
        ControlError,
        match=r"params.axis': 4 is out of range; accepted: an "
        r"integer in 0..3",
    ):
        check_fault("stepper_card", 4, "driver_alarm", {"axis": 4})
    with pytest.raises(ControlError, match="params.axis': True is not accepted"):
        check_fault("stepper_card", 4, "driver_alarm", {"axis": True})
    with pytest.raises(
        ControlError, match="takes no parameter 'torque'; accepted: axis, torque_nm"
    ):
        check_fault("stepper_card", 4, "load_torque", {"torque": 1.0})
    with pytest.raises(ControlError, match=r"params.torque_nm': Infinity is not a finite"):
        check_fault("stepper_card", 4, "load_torque", parse_request(b'{"torque_nm": Infinity}'))
    with pytest.raises(ControlError, match="needs 'channel' \\(an integer in 1..9\\)"):
        check_fault("pd3_daq", 16, "stuck", {})
    with pytest.raises(
        ControlError, match='\'sideways\' is not accepted; accepted: one of "zero", "rail"'
    ):
        check_fault("pd3_daq", 16, "disconnected", {"channel": 2, "reads": "sideways"})
    with pytest.raises(ControlError, match="params.gain': 1.5 is out of range"):
        check_fault("pd3_daq", 16, "peeling", {"channel": 2, "gain": 1.5})
    with pytest.raises(ControlError, match="node 9 \\(fake\\) takes no live faults"):
        check_fault("fake", 9, "driver_alarm", {})
    assert check_fault("pd3_daq", 16, "offset", {"channel": 3, "offset_n": 2}) == {
        "channel": 3,
        "offset_n": 2.0,
    }


def test_pd3_faults_of_the_table_are_the_sensor_model_s_faults_and_parameters():
    from devices.plants.pd3_sensor import FAULT_PARAMS

    table = LIVE_FAULTS["pd3_daq"]
    assert set(table) == set(FAULT_PARAMS) | {"clear"}
    for fault, params in FAULT_PARAMS.items():
        assert set(table[fault]) == set(params) | {"channel"}, fault


def test_every_declared_stepper_fault_is_accepted_by_a_real_card():
    cell = make_cell((4,), host_nodes=False)
    try:
        inject = device_injector(cell.side.devices, cell.side.dispatcher.run_locked)
        for fault, params in LIVE_FAULTS["stepper_card"].items():
            inject(4, fault, {name: 1 if p.kind == "int" else 0.5 for name, p in params.items()})
        assert cell.card.alarm_axes == 0  # driver_alarm then clear_driver_alarm on axis 1
        assert cell.card.axes[1].load_torque_nm == 0.5
    finally:
        cell.close()


def test_tentacle_input_ranges_are_the_cards_eds_limits():
    from drivers.stepper_card import VELOCITY_UNIT_SPS
    from hil.host.programs.tentacle import TentacleProgram

    od = canopen.import_od(str(ROOT / "hil" / "protocols" / "eds" / "stepper_card.eds"))
    ranges = TentacleProgram.INPUTS
    assert ranges["max_speed_sps"] == pytest.approx(
        (od[0x6081].min * VELOCITY_UNIT_SPS, od[0x6081].max * VELOCITY_UNIT_SPS)
    )
    assert ranges["acceleration_sps2"] == (od[0x6083].min, od[0x6083].max)
    assert ranges["deceleration_sps2"] == (od[0x6084].min, od[0x6084].max)
    assert ranges["jerk_sps3"] == (od[0x60A4][1].min, 2**32 - 1)  # UNSIGNED32


def test_bad_inputs_and_injects_get_error_replies_and_the_host_program_runs_on(tmp_path):
    telemetry_ep, control_ep = free_endpoint(), free_endpoint()
    credentials = private_file(tmp_path / "ops.cred", "op:op-secret-1\n")
    config = TelemetryConfig(
        listen=[telemetry_ep], control=True, control_listen=[control_ep], credentials=credentials
    )
    op = TelemetryConfig.client([control_ep], credentials=credentials)
    result: dict = {}

    def run() -> None:
        try:
            result["metrics"] = run_scenario(
                load_scenario(ROOT / "scenarios" / "tentacle.toml"),
                duration_s=1.0,
                telemetry=config,
                start_paused=True,
            ).metrics
        except BaseException as err:  # noqa: BLE001 - reported by the assertion below
            result["error"] = err

    runner = threading.Thread(target=run)
    runner.start()
    try:
        deadline = time.monotonic() + 60.0
        while True:  # the run is up once its control answers
            try:
                control(op, "tentacle", "pause", timeout_s=WAIT_S, paused=True)
                break
            except TelemetryError:
                assert time.monotonic() < deadline and runner.is_alive(), result
        bad = [
            (
                "input",
                dict(name="max_speed_sps", value=float("inf")),
                "Infinity is not a finite number",
            ),
            ("input", dict(name="max_speed_sps", value=float("nan")), "NaN is not a finite"),
            ("input", dict(name="max_speed_sps", value=1e12), "out of range"),
            ("input", dict(name="acceleration_sps2", value=0.0), "out of range"),
            ("step", dict(cycles=float("inf")), "field 'cycles'"),
            ("step", dict(cycles=2.5), "field 'cycles'"),
            ("pause", dict(paused="no"), "field 'paused'"),
            (
                "inject",
                dict(node=4, fault="driver_alarm", params={"axis": float("inf")}),
                "params.axis",
            ),
            (
                "inject",
                dict(node=4, fault="load_torque", params={"torque_nm": float("nan")}),
                "params.torque_nm",
            ),
        ]
        for action, request, match in bad:
            with pytest.raises(ControlError, match=match):
                control(op, "tentacle", action, timeout_s=WAIT_S, **request)
        assert (
            control(op, "tentacle", "input", timeout_s=WAIT_S, name="max_speed_sps", value=8000)[
                "value"
            ]
            == 8000.0
        )
        control(op, "tentacle", "pause", timeout_s=WAIT_S, paused=False)
    finally:
        if runner.is_alive():
            try:
                control(op, "tentacle", "pause", timeout_s=WAIT_S, paused=False)
            except Exception:  # noqa: BLE001 - the failure above is what matters
                pass
        runner.join(timeout=120)
    assert not runner.is_alive()
    assert "error" not in result, result.get("error")
    assert result["metrics"]  # the run went on to its end and computed its figures


def test_a_cell_files_telemetry_table_names_its_credentials_relative_to_the_file(tmp_path):
    private_file(tmp_path / "ops.cred", "op:op-secret-1\n")
    cfg = TelemetryConfig.from_table(
        tmp_path / "cell.toml",
        {
            "control": True,
            "credentials": "ops.cred",
            "allow": ["username:op"],
            "control_listen": ["tcp/127.0.0.1:7600"],
        },
    )
    assert cfg.credentials == str(tmp_path / "ops.cred")
    assert cfg.control_listen == ("tcp/127.0.0.1:7600",)
    with pytest.raises(ConfigError) as err:
        TelemetryConfig.from_table(
            tmp_path / "cell.toml", {"control": True, "allow": ["interface:lo"]}
        )
    assert str(err.value).startswith(
        f"{tmp_path / 'cell.toml'}: telemetry.allow[0]: 'interface:lo' cannot authorize control"
    )
