"""The JR3 payload scenario over the bridge dialect in stepped time, and the common
force/torque interface that the JR3 driver and the PD3 array both provide."""

from pathlib import Path

import canopen
import numpy as np
import pytest

from drivers.force_torque import ForceTorqueSensor
from drivers.jr3 import Jr3Driver
from hil.host.force_torque import EstimatedWrench
from hil.host.loop import HostLoop
from hil.host.programs.ft_redundancy import FtRedundancyProgram
from hil.scenario import load_scenario, run_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


@pytest.fixture(scope="module")
def payload():
    return run_scenario(load_scenario(SCENARIOS / "jr3_payload.toml")).metrics


def test_async_streaming_at_1_khz_delivers_every_frame(payload):
    # 0.3 s .. 5.0 s at 1 ms: 4700 pairs (the first at the start command)
    assert abs(payload["async_1khz.frames"] - 4700) <= 1
    assert payload["async_1khz.lost_frames"] == 0


def test_sync_streaming_answers_every_sync(payload):
    assert abs(payload["sync.frames"] - 4800) <= 1  # 5.2 s .. 10.0 s at the 1 ms cycle
    assert payload["sync.lost_frames"] == 0


def test_measured_wrench_follows_the_payload_within_the_filter_lag(payload):
    for name, cutoff in (("async_1khz", 50.0), ("sync", 10.0)):
        theory = 1e3 / (2 * np.pi * cutoff)
        assert payload[f"{name}.theory_lag_ms"] == pytest.approx(theory, abs=0.01)
        assert payload[f"{name}.lag_ms"] == pytest.approx(theory, rel=0.35, abs=0.3)
    # the 50 Hz filter lags a 0.5 Hz swing of ~6 N by ~3 ms: well under 1 N of error
    assert payload["async_1khz.rms_error_force_n"] < 0.5
    assert payload["sync.rms_error_force_n"] < payload["async_1khz.rms_error_force_n"] * 10


def test_full_scales_come_from_the_bridge(payload):
    assert payload["full_scale_fz_n"] > 0 and payload["full_scale_mz_nm"] > 0


def _peak_force(sensor: ForceTorqueSensor) -> float:
    """A "controller" that only knows the common interface."""
    sensor.read()
    reading = sensor.reading
    return float(np.linalg.norm(reading.force_n)) if reading.valid else float("nan")


def test_both_sensor_kinds_provide_the_common_force_torque_interface():
    network = canopen.Network()
    jr3 = Jr3Driver(network, 0x20)
    assert isinstance(jr3, ForceTorqueSensor)
    scenario = load_scenario(SCENARIOS / "ft_planar.toml")
    program = FtRedundancyProgram(scenario.program_config, network, HostLoop(network, 1000, True))
    array = program.force_torque
    assert isinstance(array, EstimatedWrench) and isinstance(array, ForceTorqueSensor)
    assert not array.reading.valid and array.reading.source == "pd3_array"
    assert np.isnan(_peak_force(jr3)) and np.isnan(_peak_force(array))  # nothing valid yet


def test_the_pd3_array_wrench_through_the_interface_after_a_run(monkeypatch):
    scenario = load_scenario(SCENARIOS / "ft_planar.toml")
    from hil.host import runner

    captured = {}
    real = runner.build_host

    def spy(*args, **kwargs):
        loop, program = real(*args, **kwargs)
        captured["program"] = program
        return loop, program

    monkeypatch.setattr(runner, "build_host", spy)
    run_scenario(scenario, duration_s=2.0)
    reading = captured["program"].force_torque.reading
    assert reading.valid and reading.source == "pd3_array"
    assert reading.t_s == pytest.approx(2.0)
    truth_fx, truth_fy = np.sin(2.0), np.cos(1.3 * 2.0)
    assert reading.wrench[0] == pytest.approx(truth_fx, abs=0.05)
    assert reading.wrench[1] == pytest.approx(truth_fy, abs=0.05)
    assert _peak_force(captured["program"].force_torque) == pytest.approx(
        np.hypot(truth_fx, truth_fy), abs=0.07
    )
