"""Pause, step, inputs and fault injection of a running scenario through the telemetry control
queryables."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

from hil.scenario import load_scenario, run_scenario
from hil.telemetry import ControlError, TelemetryConfig, control, status

TIMEOUT_S = 10.0  # replies are fast; a loaded CI machine can still take seconds
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "tentacle.toml"


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def wait_until(predicate, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not met"
        time.sleep(0.05)


def test_paused_run_advances_exactly_the_granted_cycles_and_takes_inputs_and_faults(tmp_path):
    endpoint, control_endpoint = free_endpoint(), free_endpoint()
    credentials = tmp_path / "ops.cred"
    credentials.write_text("op:op-secret\n")
    credentials.chmod(0o600)
    config = TelemetryConfig(
        listen=(endpoint,),
        control=True,
        control_listen=(control_endpoint,),
        credentials=str(credentials),
    )
    viewer = TelemetryConfig.client(connect=(endpoint,))  # status needs no credentials
    client = TelemetryConfig.client(connect=(control_endpoint,), credentials=str(credentials))
    scenario = load_scenario(SCENARIO)
    result = {}
    run = threading.Thread(
        target=lambda: result.update(
            metrics=run_scenario(
                scenario, duration_s=3.0, telemetry=config, start_paused=True
            ).metrics
        )
    )
    run.start()
    try:
        wait_until(lambda: _cycle(viewer, attempts=1) is not None)
        before = _cycle(viewer)
        assert before == 0
        time.sleep(0.3)
        assert _cycle(viewer) == before  # paused: no SYNC, stepped devices stand still
        assert (
            control(client, "tentacle", "pause", paused=True, timeout_s=TIMEOUT_S)["paused"] is True
        )
        control(client, "tentacle", "step", cycles=7, timeout_s=TIMEOUT_S)
        wait_until(lambda: _cycle(viewer) == before + 7)
        time.sleep(0.3)
        assert _cycle(viewer) == before + 7
        assert (
            control(
                client, "tentacle", "input", name="max_speed_sps", value=8000.0, timeout_s=TIMEOUT_S
            )["value"]
            == 8000.0
        )
        with pytest.raises(ControlError, match="unknown input"):
            control(client, "tentacle", "input", name="gain", value=1.0, timeout_s=TIMEOUT_S)
        assert control(
            client,
            "tentacle",
            "inject",
            node=6,
            fault="driver_alarm",
            params={"axis": 3},
            timeout_s=TIMEOUT_S,
        )["ok"]  # the spare axis: the arm goes on
        control(client, "tentacle", "pause", paused=False, timeout_s=TIMEOUT_S)
    finally:
        if run.is_alive():  # a failed test: let its run end, without masking the failure
            try:
                control(client, "tentacle", "pause", paused=False)
            except Exception:  # noqa: BLE001
                pass
        run.join(timeout=120)
    assert not run.is_alive()
    assert result["metrics"]["shapes"] == 2  # the run went on to its end


def _cycle(client, attempts: int = 5):
    """The run's SYNC count from @status (None if it does not answer: not up yet)."""
    for _ in range(attempts):
        try:
            return status(client, "tentacle", timeout_s=TIMEOUT_S / 2)["syncs"]
        except Exception:  # noqa: BLE001 - not up yet, or a slow reply on a loaded machine
            continue
    return None
