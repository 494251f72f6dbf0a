"""``hil run --profile`` (hil.profile): per-layer CPU per cycle, exclusive accounting.

No timed assertions: the layers are checked against each other (they add up to
the measured total CPU of the cycles, which exclusive accounting makes true
whatever the machine's speed), and the frames against a run without profiling.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from devices.plants.stepper_motor import StepperShaft
from hil.cli import main
from hil.profile import BASE_LAYERS, Profiler, metric_key
from hil.scenario import load_scenario, run_scenario

ROOT = Path(__file__).resolve().parents[1]
TENTACLE = ROOT / "scenarios" / "tentacle.toml"
DURATION_S = 0.1
TENTACLE_LAYERS = (
    *BASE_LAYERS,
    "stepper_card firmware",
    "stepper_card plant",
    "driver StepperCardDriver",
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    scenario = load_scenario(TENTACLE)
    plain_dir = tmp_path_factory.mktemp("plain")
    profiled_dir = tmp_path_factory.mktemp("profiled")
    update = StepperShaft.update
    plain = run_scenario(scenario, duration_s=DURATION_S, keep_frames=True, report_dir=plain_dir)
    profiled = run_scenario(
        scenario, duration_s=DURATION_S, keep_frames=True, report_dir=profiled_dir, profile=True
    )
    assert StepperShaft.update is update  # class-level patches (slotted plants) are undone
    return plain, profiled, plain_dir, profiled_dir


def test_frames_are_the_same_with_profile(runs):
    plain, profiled, *_ = runs
    assert plain.frames and profiled.frames == plain.frames
    assert profiled.metrics == plain.metrics


def test_every_named_layer_appears(runs):
    report = runs[1].profile
    assert report.cycles == round(DURATION_S * 1e6 / load_scenario(TENTACLE).cell.cycle_us)
    for layer in TENTACLE_LAYERS:
        assert layer in report.layers, layer
    busy = (
        "bus",
        "dispatch",
        "device base",
        "pdo",
        "world",
        "host loop",
        "host canopen",
        "program",
        "stepper_card firmware",
        "stepper_card plant",
        "driver StepperCardDriver",
    )
    # every busy layer is entered every cycle (a count: its CPU figure is a measurement on a
    # shared machine, where the wrapper-cost correction can take a small layer to 0)
    assert all(report.layer_calls[layer] >= 1 for layer in busy), report.layer_calls
    assert all(report.layers[layer] >= 0 for layer in busy), report.layers
    table = report.table()
    assert table.splitlines()[0].split(" | ") == [
        "layer".ljust(len(table.split(" |")[0])),
        "us per cycle",
        "% of cycle",
    ]
    for layer in TENTACLE_LAYERS:
        assert layer in table


def test_layers_add_up_to_the_cycle(runs):
    report = runs[1].profile
    assert report.total_us > 0
    assert abs(report.layers_sum_us - report.total_us) <= 0.15 * report.total_us, report.table()


def test_metrics_json_has_profile_keys_only_with_profile(runs):
    plain, profiled, plain_dir, profiled_dir = runs
    without = json.loads((plain_dir / "metrics.json").read_text())
    assert not [key for key in without if key.startswith("profile.")]
    written = json.loads((profiled_dir / "metrics.json").read_text())
    keys = {key for key in written if key.startswith("profile.")}
    assert keys == set(profiled.profile.metrics())
    assert {metric_key(layer) for layer in TENTACLE_LAYERS} <= keys
    assert {
        "profile.total_us_per_cycle",
        "profile.unattributed_us_per_cycle",
        "profile.process_us_per_cycle",
    } <= keys
    assert {k: v for k, v in written.items() if not k.startswith("profile.")} == without
    assert not [key for key in profiled.metrics if key.startswith("profile.")]


def test_metric_key_names():
    assert metric_key("device base") == "profile.device_base_us_per_cycle"
    assert metric_key("driver StepperCardDriver") == "profile.driver_steppercarddriver_us_per_cycle"


def test_exclusive_accounting_on_a_counting_clock():
    """A clock that ticks once per read: nested layers get their own ticks, not the child's."""
    ticks = iter(range(10**9))
    profiler = Profiler(clock=lambda: next(ticks))
    inner = profiler.wrap("inner", lambda: None)
    outer = profiler.wrap("outer", lambda: [inner() for _ in range(3)])
    profiler.begin()
    outer()
    acc = dict(zip(profiler.names, profiler._acc))
    calls = dict(zip(profiler.names, profiler._calls))
    children = dict(zip(profiler.names, profiler._children))
    assert calls["outer"] == 1 and calls["inner"] == 3
    assert children["outer"] == 3 and children["(outside)"] == 1
    assert acc["inner"] == 3  # one tick between each inner call's two reads
    assert acc["outer"] == 4  # entry to first inner, between inners, last inner to exit
    assert profiler._stack == [0]


def test_wrapped_errors_propagate_and_unwind():
    profiler = Profiler()

    def fail():
        raise ValueError("x")

    with pytest.raises(ValueError):
        profiler.wrap("failing", fail)()
    assert profiler._stack == [0]


def test_cli_prints_the_table_after_the_summary(tmp_path, capsys):
    assert (
        main(
            [
                "run",
                str(TENTACLE),
                "--duration",
                "0.02",
                "--profile",
                "--no-progress",
                "--report",
                str(tmp_path),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert out.index("scenario ") < out.index("layer") < out.index("total (CPU)")
    assert "profile.host_loop_us_per_cycle" in json.loads((tmp_path / "metrics.json").read_text())
