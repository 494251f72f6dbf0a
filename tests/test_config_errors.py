"""Every bad config or CLI input is a usage error before anything runs (issue 12, item 4).

Each case edits a shipped scenario (or the command line) and runs ``hil run``
with ``--report`` and ``--frame-log``: exit code 2, one line naming the file,
the key and what is accepted, and nothing written (no report directory, no
frame log). Device parameters come from one schema per kind (``PARAMS``),
which both the cell parser and the constructors validate with.
"""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import pytest

from devices.bldc.drive import BldcDrive
from devices.jr3.bridge import Jr3Bridge
from devices.safety_plc.plc import SafetyPlc
from devices.stepper.card import StepperCard
from hil.cell import DEVICE_KINDS, parse_cell
from hil.cli import main
from hil.clock import SteppedClock
from hil.params import Param, ParamError, check_params, defaults

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
CELL = "cell_safety.toml"  # PLC, two drives, three cards, a JR3: every parameterised kind

#: (scenario, old text, new text, key in the message, what the message must say it accepts)
FILE_CASES = {
    "duration_nan": (
        CELL,
        "duration_s = 18.0",
        "duration_s = nan",
        "scenario.duration_s",
        "0.001..86400 (s), got nan",
    ),
    "duration_inf": (
        CELL,
        "duration_s = 18.0",
        "duration_s = inf",
        "scenario.duration_s",
        "0.001..86400 (s), got inf",
    ),
    "negative_seed": (CELL, "seed = 3", "seed = -1", "scenario.seed", "0..4294967295"),
    "jr3_half_newton_full_scale": (
        CELL,
        'kind = "jr3_bridge"\nnode_id = 32',
        'kind = "jr3_bridge"\nnode_id = 32\nfull_scales_n = [200.5, 200.0, 400.0]',
        "device[6].full_scales_n[0]",
        "1..65535 in steps of 1 (N), got 200.5",
    ),
    "jr3_two_full_scales": (
        CELL,
        'kind = "jr3_bridge"\nnode_id = 32',
        'kind = "jr3_bridge"\nnode_id = 32\nfull_scales_n = [200.0, 400.0]',
        "device[6].full_scales_n",
        "an array of 3",
    ),
    "plc_node_string": (
        CELL,
        "monitored_nodes = [2, 3, 4, 5, 6]",
        'monitored_nodes = ["x"]',
        "device[0].monitored_nodes[0]",
        'an integer 1..64, got "x"',
    ),
    "plc_node_twice": (
        CELL,
        "monitored_nodes = [2, 3, 4, 5, 6]",
        "monitored_nodes = [2, 2]",
        "device[0].monitored_nodes[1]",
        "distinct node IDs",
    ),
    "plc_node_100": (
        CELL,
        "monitored_nodes = [2, 3, 4, 5, 6]",
        "monitored_nodes = [100]",
        "device[0].monitored_nodes[0]",
        "an integer 1..64, got 100",
    ),
    "plc_node_fraction": (
        CELL,
        "monitored_nodes = [2, 3, 4, 5, 6]",
        "monitored_nodes = [2.5]",
        "device[0].monitored_nodes[0]",
        "an integer 1..64, got 2.5",
    ),
    "plc_monitors_itself": (
        CELL,
        "monitored_nodes = [2, 3, 4, 5, 6]",
        "monitored_nodes = [1]",
        "device[0].monitored_nodes[0]",
        "the PLC's own node ID",
    ),
    "plc_six_drives": (
        CELL,
        "monitored_nodes = [2, 3, 4, 5, 6]",
        "monitored_nodes = [2, 3, 4, 5, 6, 7]",
        "device[0].monitored_nodes",
        "up to 5",
    ),
    "safety_plc_node_100": (
        CELL,
        "moving_mass_kg = 19.7\nsafety_plc_node = 1",
        "moving_mass_kg = 19.7\nsafety_plc_node = 100",
        "device[1].safety_plc_node",
        "an integer 0..64, got 100",
    ),
    "safety_plc_node_own": (
        CELL,
        "moving_mass_kg = 19.7\nsafety_plc_node = 1",
        "moving_mass_kg = 19.7\nsafety_plc_node = 2",
        "device[1].safety_plc_node",
        "the device's own node ID",
    ),
    "safety_plc_node_not_a_plc": (
        CELL,
        "node_id = 4\ntravel_mm_per_rev = 62.832\nsafety_plc_node = 1",
        "node_id = 4\ntravel_mm_per_rev = 62.832\nsafety_plc_node = 2",
        "device[3].safety_plc_node",
        "not a safety_plc of the cell; accepted: 1, 0",
    ),
    "bldc_mass_zero": (
        CELL,
        "moving_mass_kg = 19.7",
        "moving_mass_kg = 0.0",
        "device[1].moving_mass_kg",
        "a number > 0 (kg), got 0",
    ),
    "bldc_inductance_zero": (
        CELL,
        "moving_mass_kg = 19.7",
        "moving_mass_kg = 19.7\ninductance_h = 0",
        "device[1].inductance_h",
        "> 0 (H), got 0",
    ),
    "drive_gain_inf": (
        CELL,
        "moving_mass_kg = 19.7",
        "moving_mass_kg = 19.7\ndrive_gain = inf",
        "device[1].drive_gain",
        "> 0 (V/V), got inf",
    ),
    "bandwidth_negative": (
        CELL,
        "moving_mass_kg = 19.7",
        "moving_mass_kg = 19.7\nbandwidth_hz = -1",
        "device[1].bandwidth_hz",
        "> 0 (Hz), got -1",
    ),
    "start_outside_travel": (
        CELL,
        "moving_mass_kg = 19.7",
        "moving_mass_kg = 19.7\nstart_position_m = 0.5",
        "device[1].start_position_m",
        "-0.15..0.15 (m)",
    ),
    "pull_out_nan": (
        CELL,
        "node_id = 4\ntravel_mm_per_rev = 62.832",
        "node_id = 4\ntravel_mm_per_rev = 62.832\npull_out_torque_nm = nan",
        "device[3].pull_out_torque_nm",
        "> 0 (N*m), got nan",
    ),
    "pull_out_inf": (
        CELL,
        "node_id = 4\ntravel_mm_per_rev = 62.832",
        "node_id = 4\ntravel_mm_per_rev = 62.832\npull_out_torque_nm = inf",
        "device[3].pull_out_torque_nm",
        "> 0 (N*m), got inf",
    ),
    "steps_per_rev_zero": (
        "tentacle.toml",
        "steps_per_rev = 4000",
        "steps_per_rev = 0",
        "program.steps_per_rev",
        "200..10000 in steps of 50, got 0",
    ),
    "steps_per_rev_not_whole_teeth": (
        "tentacle.toml",
        "steps_per_rev = 4000",
        "steps_per_rev = 4010",
        "program.steps_per_rev",
        "in steps of 50",
    ),
    "world_schedule_nan": (
        CELL,
        "[3.0, 3.0], [6.0, 0.6]",
        "[3.0, 3.0], [nan, 0.6]",
        "world.path[2][0]",
        "got nan",
    ),
    "world_node_missing": (
        CELL,
        "contact_direction_deg = 180.0",
        "contact_direction_deg = 180.0\nplc_node = 9",
        "world.plc_node",
        "not a safety_plc of the cell",
    ),
    "program_node_missing": (
        "jr3_payload.toml",
        "[program]\nnode = 32",
        "[program]\nnode = 33",
        "program.node",
        "not a jr3_bridge of the cell",
    ),
    "step_of_zero_amps": (
        "current_step.toml",
        "amplitude_a = 1.0",
        "amplitude_a = 0.0",
        "phase[0].amplitude_a",
        "amplitude_a != 0",
    ),
    "grab_outside_travel": (
        "current_step.toml",
        "position_m = 0.0",
        "position_m = -1.0",
        "world.grab[0].position_m",
        "-0.15..0.15 (m), got -1",
    ),
    "jr3_phase_before_bootup": (
        "jr3_payload.toml",
        "t_s = 0.3",
        "t_s = 0.05",
        "phase[0].t_s",
        "accepted: >= 0.1 s",
    ),
    "window_after_the_end": (
        "impedance_release.toml",
        "to_s = 9.0",
        "to_s = 9.5",
        "window[1].to_s",
        "after the run's end (duration_s 9.0)",
    ),
    "fault_param_inf": (
        "ft_two_faults.toml",
        "params = { offset_n = 3.0 }",
        "params = { offset_n = inf }",
        "world.fault[0].params.offset_n",
        "a finite number, got inf",
    ),
}


def _scenario(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = (SCENARIOS / name).read_text()
    assert old in text, f"{name} no longer contains {old!r}: update the case"
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _run_nothing(tmp_path: Path, args: list[str], capsys) -> str:
    """``hil run`` with outputs: exit 2, nothing written; returns the one-line message."""
    report, frames = tmp_path / "report", tmp_path / "frames.log"
    flags = [f for f in ("--report", "--frame-log") if f not in args]
    outputs = {"--report": str(report), "--frame-log": str(frames)}
    code = main(["run", *args, *(x for f in flags for x in (f, outputs[f]))])
    err = capsys.readouterr().err
    assert code == 2, err
    assert not report.exists() and not frames.exists()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hil: error: "), err
    assert "Traceback" not in err and "<" not in err  # no Python internals
    return lines[0].removeprefix("hil: error: ")


@pytest.mark.parametrize("name, old, new, key, accepted", FILE_CASES.values(), ids=FILE_CASES)
def test_bad_file_is_exit_2_naming_file_key_and_accepted_values(
    tmp_path, capsys, name, old, new, key, accepted
):
    path = _scenario(tmp_path, name, old, new)
    message = _run_nothing(tmp_path, [str(path)], capsys)
    assert message.startswith(f"{path}: {key}: "), message
    assert accepted in message, message


#: (flags after the scenario, message start, what it must say it accepts)
FLAG_CASES = {
    "duration_nan": (["--duration", "nan"], "--duration: ", "0.001..86400 (s), got nan"),
    "duration_inf": (["--duration", "inf"], "--duration: ", "0.001..86400 (s), got inf"),
    "duration_huge": (["--duration", "1e300"], "--duration: ", "0.001..86400 (s), got 1e+300"),
    "duration_zero": (["--duration", "0"], "--duration: ", "0.001..86400 (s), got 0"),
    "seed_negative": (["--seed", "-1"], "--seed: ", "an integer 0..4294967295, got -1"),
    "seed_huge": (["--seed", str(2**32)], "--seed: ", "0..4294967295"),
}


@pytest.mark.parametrize("flags, start, accepted", FLAG_CASES.values(), ids=FLAG_CASES)
def test_bad_flag_is_exit_2_naming_the_flag_once(tmp_path, capsys, flags, start, accepted):
    message = _run_nothing(tmp_path, [str(SCENARIOS / "tentacle.toml"), *flags], capsys)
    assert message.startswith(start) and message.count(start.strip(": ")) == 1, message
    assert accepted in message, message


def test_report_under_a_file_is_refused_before_the_run(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    message = _run_nothing(
        tmp_path, [str(SCENARIOS / "tentacle.toml"), "--report", str(blocker / "report")], capsys
    )
    assert message == (
        f"--report: cannot create directory {blocker / 'report'}: {blocker} is not a directory"
    )


@pytest.mark.parametrize("where", ["missing_dir", "directory"])
def test_unwritable_frame_log_is_refused_before_the_run(tmp_path, capsys, where):
    target = tmp_path / "no" / "frames.log" if where == "missing_dir" else tmp_path
    message = _run_nothing(
        tmp_path, [str(SCENARIOS / "tentacle.toml"), "--frame-log", str(target)], capsys
    )
    assert message.startswith(f"--frame-log: cannot write the frame log {target}: "), message


def test_unwritable_recording_is_refused_before_the_run(tmp_path, capsys):
    target = tmp_path / "no" / "run.mcap"
    message = _run_nothing(
        tmp_path, [str(SCENARIOS / "tentacle.toml"), "--record", str(target)], capsys
    )
    assert message == (
        f"--record: cannot write the recording {target}: directory {target.parent} does not exist"
    )


def test_directory_as_scenario(tmp_path, capsys):
    message = _run_nothing(tmp_path, [str(tmp_path)], capsys)
    assert message == f"{tmp_path}: is a directory, expected a TOML file"


def test_missing_file_has_no_stray_key(tmp_path, capsys):
    path = tmp_path / "nope.toml"
    assert _run_nothing(tmp_path, [str(path)], capsys) == f"{path}: file not found"


def test_non_utf8_file_names_the_byte_offset(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes('[scenario]\nname = "Größe"\n'.encode("latin-1"))
    message = _run_nothing(tmp_path, [str(path)], capsys)
    assert message == f"{path}: not UTF-8 text: byte 0xF6 at offset 21 (TOML files are UTF-8)"


def test_hil_up_checks_its_outputs_and_seed_before_serving(tmp_path, capsys):
    assert main(["up", "--seed", "-3"]) == 2
    assert capsys.readouterr().err.strip() == (
        "hil: error: --seed: expected an integer 0..4294967295, got -3"
    )
    assert main(["up", "--frame-log", str(tmp_path / "no" / "f.log")]) == 2
    assert "--frame-log: cannot write the frame log" in capsys.readouterr().err


# --- one schema per device kind -----------------------------------------------------------------
def test_the_cell_parser_uses_each_kinds_own_schema_and_defaults():
    data = {
        "device": [
            {"kind": kind, "node_id": cls.DEFAULT_NODE_IDS[0]} for kind, cls in DEVICE_KINDS.items()
        ]
    }
    cell = parse_cell(data, "cell.toml")
    for spec in cell.devices:
        assert spec.params == defaults(DEVICE_KINDS[spec.kind].PARAMS)


@pytest.mark.parametrize("cls", list(DEVICE_KINDS.values()), ids=list(DEVICE_KINDS))
def test_constructors_take_their_defaults_from_the_schema_only(cls):
    """No constructor repeats a parameter's default in its signature."""
    signature = inspect.signature(cls.__init__).parameters
    assert not set(cls.PARAMS) & set(signature), "a PARAMS key is also a named argument"


def test_a_default_built_device_holds_the_schemas_defaults():
    clock = SteppedClock(1000)
    drive = BldcDrive(2, clock)
    d = defaults(BldcDrive.PARAMS)
    assert (drive.drive_gain, drive.bandwidth_hz) == (d["drive_gain"], d["bandwidth_hz"])
    assert (
        drive.params.moving_mass_kg,
        drive.params.inductance_h,
        drive.params.resistance_ohm,
    ) == (d["moving_mass_kg"], d["inductance_h"], d["resistance_ohm"])
    assert drive.motor.position_m == d["start_position_m"]
    card = StepperCard(4, clock)
    d = defaults(StepperCard.PARAMS)
    assert [a.pull_out_torque_nm for a in card.axes] == [d["pull_out_torque_nm"]] * 4
    assert card.travel_mm_per_rev == d["travel_mm_per_rev"]
    plc = SafetyPlc(1, clock)
    d = defaults(SafetyPlc.PARAMS)
    assert (plc.monitored_nodes, plc.force_sensor_node, plc.safeguards) == (
        d["monitored_nodes"],
        d["force_sensor_node"],
        d["safeguards"],
    )
    bridge = Jr3Bridge(32, clock)
    d = defaults(Jr3Bridge.PARAMS)
    assert list(bridge.full_scales_n) == d["full_scales_n"]
    assert [v / 10 for v in bridge.full_scales_dnm] == d["full_scales_nm"]
    assert bridge.init_time_us == d["init_time_us"]


@pytest.mark.parametrize(
    "cls, node, params, message",
    [
        (
            BldcDrive,
            2,
            {"moving_mass_kg": 0.0},
            "moving_mass_kg: expected a number > 0 (kg), got 0",
        ),
        (
            BldcDrive,
            2,
            {"drive_gain": math.inf},
            "drive_gain: expected a number > 0 (V/V), got inf",
        ),
        (BldcDrive, 2, {"mass": 1.0}, "mass: unknown key; accepted keys: back_emf_v_s_m"),
        (
            StepperCard,
            4,
            {"pull_out_torque_nm": math.nan},
            "pull_out_torque_nm: expected a number > 0 (N*m), got nan",
        ),
        (SafetyPlc, 1, {"monitored_nodes": [2, 2]}, "monitored_nodes: [2, 2]: distinct node IDs"),
        (Jr3Bridge, 32, {"seed": -1}, "seed: expected an integer 0..4294967295, got -1"),
    ],
)
def test_a_bad_constructor_argument_is_a_value_error_naming_it(cls, node, params, message):
    with pytest.raises(ValueError) as err:
        cls(node, SteppedClock(1000), **params)
    assert str(err.value).startswith(message)


# --- the schema entry itself --------------------------------------------------------------------
@pytest.mark.parametrize(
    "param, value, accepted",
    [
        (
            Param(float, 1.0, 0.0, low_open=True, unit="kg"),
            0.0,
            "expected a number > 0 (kg), got 0",
        ),
        (Param(int, 0, 0, 9), True, "expected an integer 0..9, got true"),
        (Param(int, 0, 0, 9), 2.0, "expected an integer 0..9, got 2.0"),
        (Param(str, "a", choices=("a", "b")), "c", '"c" not accepted; accepted values: a, b'),
        (Param(list, [], length=2, item=Param(float)), [1.0], "expected an array of 2 (a number)"),
        (Param(list, []), [[0.0, math.nan]], "expected a finite number, got nan"),
    ],
)
def test_param_rejects_with_what_it_accepts(param, value, accepted):
    with pytest.raises(ParamError) as err:
        param.check(value, "k")
    assert err.value.key.startswith("k") and accepted in err.value.problem


def test_param_keeps_good_values_and_documented_infinity():
    assert Param(float, 0.0).check(3, "k") == 3.0 and isinstance(Param(float).check(3, "k"), float)
    assert Param(float, 0.0, 0.0, finite=False).check(math.inf, "k") == math.inf
    assert check_params({"a": Param(list, [1])}, {}) == {"a": [1]}
    first, second = (
        check_params({"a": Param(list, [1])}, {}),
        check_params({"a": Param(list, [1])}, {}),
    )
    first["a"].append(2)
    assert second["a"] == [1]  # defaults are copies
