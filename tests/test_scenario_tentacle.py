"""The tentacle scenario end to end: determinism, metrics computed from the run, reports, bad
files."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from hil.cli import main, summary_line
from hil.config import ConfigError
from hil.host.runner import RunResult
from hil.scenario import load_scenario, run_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "tentacle.toml"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


def test_two_stepped_runs_give_byte_identical_frame_logs(scenario):
    first = run_scenario(scenario, duration_s=2.5, keep_frames=True)
    second = run_scenario(scenario, duration_s=2.5, keep_frames=True)
    assert len(first.frames) > 10_000
    assert "\n".join(first.frames) == "\n".join(second.frames)


def test_python_can_virtual_bus_gives_the_same_frames_as_the_inproc_bus(scenario):
    lean = run_scenario(scenario, duration_s=0.6, keep_frames=True, bus="inproc:det-a")
    threaded = run_scenario(scenario, duration_s=0.6, keep_frames=True, bus="virtual:det-b")
    assert lean.frames == threaded.frames


def test_synchronised_starts_and_exact_arrival(scenario, tmp_path):
    result = run_scenario(scenario, report_dir=tmp_path)
    m = result.metrics
    assert m["shapes"] == 6
    assert m["start_skew_max_cycles"] == 0
    assert m["arrival_skew_max_cycles"] <= 1
    assert m["position_error_steps_max"] == 0
    assert m["lost_steps_total"] == 0
    assert 0 < m["tip_error_mm_mean"] <= m["tip_error_mm_max"] < 50
    assert 0.3 < m["peak_load_torque_nm"] < 2.0
    assert json.loads((tmp_path / "metrics.json").read_text()) == m
    for name in ("tentacle_profiles.png", "tentacle_tip_path.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_weak_motors_lose_steps_and_the_tip_misses(tmp_path):
    text = SCENARIO.read_text().replace(
        'kind = "stepper_card"\n', 'kind = "stepper_card"\npull_out_torque_nm = 0.6\n'
    )
    weak = tmp_path / "weak.toml"
    weak.write_text(text)
    m = run_scenario(load_scenario(weak), duration_s=9.0).metrics
    assert m["lost_steps_total"] > 0
    assert m["position_error_steps_max"] == 0  # the card never knows: open loop
    nominal = run_scenario(load_scenario(SCENARIO), duration_s=9.0).metrics
    assert m["tip_error_mm_max"] > nominal["tip_error_mm_max"]


@pytest.mark.parametrize(
    "edit, key",
    [
        (("duration_s = 12.0", "duration_s = 12.0\nspeed = 3"), "scenario.speed"),
        (("duration_s = 12.0", 'duration_s = "long"'), "scenario.duration_s"),
        (('kind = "stepper_card"\nnode_id = 4', 'kind = "bldc"\nnode_id = 4'), "device[0].kind"),
        (("node_id = 5", "node_id = 4"), "device[1].node_id"),
        (("steps_per_rev = 4000", "steps_per_rev = 4000.5"), "program.steps_per_rev"),
        (('profile = "S"', 'profile = "Z"'), "shape[1].profile"),
    ],
)
def test_bad_scenario_fails_before_start_naming_file_and_key(tmp_path, edit, key, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIO.read_text().replace(*edit, 1))
    with pytest.raises(ConfigError) as err:
        load_scenario(bad)
    assert err.value.key == key and err.value.file == str(bad)
    assert main(["run", str(bad)]) == 2
    assert f"{bad}: {key}:" in capsys.readouterr().err


def test_cli_run_prints_summary_and_writes_report(tmp_path, capsys):
    assert (
        main(
            [
                "run",
                str(SCENARIO),
                "--duration",
                "1.0",
                "--report",
                str(tmp_path),
                "--frame-log",
                str(tmp_path / "frames.log"),
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    out = captured.out
    assert "scenario tentacle: 500 cycles" in out and "start_skew_max_cycles" in out
    summary = out.splitlines()[0]
    assert re.fullmatch(
        r"scenario tentacle: 500 cycles, 1\.000 s simulated in \d+\.\d\d s "
        r"\(\d+\.\dx real time, stepped time\); set-up \d+\.\d s",
        summary,
    )
    assert "simulated" not in captured.err  # no bar: stderr is not a terminal
    assert (tmp_path / "metrics.json").exists()
    first = (tmp_path / "frames.log").read_text().splitlines()[0]
    assert first == "0 tx 704#00"  # boot-up of the first card at device time 0


def test_summary_gives_run_and_set_up_time_apart():
    result = RunResult({}, 6000, 12.0, 2.77, None, [], setup_s=0.94)
    assert summary_line("tentacle", result, "stepped") == (
        "scenario tentacle: 6000 cycles, 12.000 s simulated in 2.77 s (4.3x real time, "
        "stepped time); set-up 0.9 s"
    )


def test_set_up_is_counted_apart_from_the_run(scenario):
    result = run_scenario(scenario, duration_s=0.1)
    assert result.cycles == 50 and result.setup_s > 0 and result.wall_s > 0


def test_cli_run_with_progress_forced_draws_the_bar_on_stderr(capsys):
    assert main(["run", str(SCENARIO), "--duration", "0.2", "--progress"]) == 0
    err = capsys.readouterr().err
    assert "scenario tentacle: 100%|" in err and "0.200/0.200 s simulated" in err
    assert "x real time" in err and "ETA" in err and err.endswith("\n")


def test_cli_usage_errors_exit_2(capsys):
    assert main(["up", "--bus", "can0"]) == 2
    assert "accepted forms" in capsys.readouterr().err
    assert main(["run", str(SCENARIO), "--bus", "socketcan:vcan0"]) == 2
    with pytest.raises(SystemExit) as exit_:
        main(["run"])
    assert exit_.value.code == 2
