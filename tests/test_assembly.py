"""One registry style and one assembly: device kinds and worlds are classes listed once
(``hil.cell.DEVICE_KINDS``, ``hil.worlds.WORLDS``), ``CellSpec.build_side`` assembles a
cell's device side, and the Daemon keeps the run's truth."""

from __future__ import annotations

import can
import pytest

from devices.canopen.node import CanopenDevice
from hil.bus import BusSpec, open_bus
from hil.cell import CELL_SCHEMA, DEVICE_KINDS, CellSpec, DeviceSpec, default_cell, parse_cell
from hil.cli import main
from hil.clock import SteppedClock
from hil.daemon import Daemon
from hil.protocols import safe_motion as sm
from hil.protocols.canopen_decode import CanopenDecoder
from hil.protocols.eds import dictionaries
from hil.reference import DOC, markdown
from hil.scenario import load_scenario
from hil.worlds import NO_WORLD, WORLDS
from hil.worlds.base import World
from hil.worlds.tentacle import TentacleWorld
from tests.helpers import fresh_channel

ARCHITECTURE_NODES = {
    1: "safety_plc",
    2: "bldc_drive",
    3: "bldc_drive",
    4: "stepper_card",
    5: "stepper_card",
    6: "stepper_card",
    7: "robot_axes",
    8: "joint_drive",  # joints 1, 2 of the two-link manipulator (issue 18)
    9: "joint_drive",
    16: "pd3_daq",
    32: "jr3_bridge",
}


def test_the_default_cell_is_every_kind_at_its_declared_node_ids():
    assert {d.node_id: d.kind for d in default_cell().devices} == ARCHITECTURE_NODES


def test_every_canopen_kind_has_its_authored_dictionary_and_no_other_exists():
    canopen_kinds = {k for k, cls in DEVICE_KINDS.items() if issubclass(cls, CanopenDevice)}
    assert set(dictionaries()) == canopen_kinds


def test_the_decoder_reads_a_nodes_safety_payload_from_its_eds():
    decoder = CanopenDecoder({4: "stepper_card", 16: "pd3_daq"})
    speed = sm.SafeSpeed(80, sm.NO_LIMIT, int(sm.StateBit.COMMAND_VALID)).pack()
    assert "safe speed: 80 mm/s" in decoder.describe(0x0FF + 2 * 4, speed)
    # the DAQ's EDS maps no safe speed into an SRDO: the same bytes are no safe speed there
    assert decoder.describe(0x0FF + 2 * 16, speed) == "SRDO node 16 (5 bytes)"


def test_each_world_declares_devices_the_registry_knows():
    for kind, world in WORLDS.items():
        assert issubclass(world, World) and world.kind == kind
        assert {device for device, _count in world.NEEDS} <= set(DEVICE_KINDS)
        assert set(world.NODES) <= set(world.PARAMS)
        assert set(world.NODES.values()) <= set(DEVICE_KINDS)
    assert CELL_SCHEMA["world"].choices == (NO_WORLD, *WORLDS)


def test_a_world_names_its_own_kind_when_the_cell_lacks_its_devices():
    from hil.config import ConfigError

    data = {"cell": {"world": "xy_rod"}, "device": [{"kind": "bldc_drive", "node_id": 2}]}
    with pytest.raises(ConfigError, match="world 'xy_rod' needs 2 bldc_drive device"):
        parse_cell(data, "cell.toml")


def test_build_side_assembles_devices_and_world_on_the_bus():
    scenario = load_scenario("scenarios/tentacle.toml")
    clock = SteppedClock(scenario.cell.cycle_us)
    side = scenario.cell.build_side(open_bus(f"inproc:{fresh_channel()}"), clock, seed=3)
    try:
        assert [d.node_id for d in side.devices] == [4, 5, 6]
        assert isinstance(side.world, TentacleWorld)
        assert side.world_step == side.world.step
    finally:
        side.bus.shutdown()


class _ProbeWorld(World):
    """A world whose truth is its own step count and the time it was asked at."""

    kind = "probe"

    def __init__(self, devices, params, seed=0):
        self.steps = 0

    def step(self, now_us):
        self.steps += 1

    def truth(self, now_us):
        return {"steps": float(self.steps), "asked_us": float(now_us)}


def _sync(daemon: Daemon, n: int) -> None:
    for _ in range(n):
        daemon.side.dispatcher.feed(
            can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
        )


def test_the_daemon_keeps_the_worlds_truth_once_per_cycle(monkeypatch):
    monkeypatch.setitem(WORLDS, "probe", _ProbeWorld)
    cell = CellSpec("probe", 1000, "probe", [DeviceSpec("stepper_card", 4)])
    daemon = Daemon(BusSpec("inproc", fresh_channel()), cell, stepped=True)
    try:
        daemon.start()
        _sync(daemon, 3)
    finally:
        daemon.stop()
    truth = daemon.truth
    assert list(truth.t_s) == [0.001, 0.002, 0.003]
    assert list(truth.column("steps")) == [1.0, 2.0, 3.0]  # after the world's step
    assert list(truth.column("asked_us")) == [1000.0, 2000.0, 3000.0]


def test_a_daemon_without_a_world_keeps_no_truth_and_adds_no_observer():
    cell = CellSpec("bare", 1000, NO_WORLD, [DeviceSpec("stepper_card", 4)])
    daemon = Daemon(BusSpec("inproc", fresh_channel()), cell, stepped=True, keep_frames=True)
    try:
        daemon.start()
        _sync(daemon, 2)
    finally:
        daemon.stop()
    assert daemon.truth.empty and not daemon.side.cycle_observers
    assert daemon.frames[0] == "0 tx 704#00"  # boot-up: the frame log is the daemon's
    assert "rx 080#" in daemon.frames[1]


def test_the_parameter_reference_is_generated_from_the_schemas():
    assert DOC.read_text() == markdown() + "\n", (
        "docs/PARAMETERS.md is stale; run `python -m hil.reference`"
    )
    assert "| `pull_out_torque_nm` | `2.0` | a number > 0 (N*m) |" in markdown()


def test_hil_nodes_params_shows_the_cells_values_and_defaults(tmp_path, capsys):
    cell = tmp_path / "cell.toml"
    cell.write_text('[[device]]\nkind = "stepper_card"\nnode_id = 5\npull_out_torque_nm = 1.5\n')
    assert main(["nodes", "--cell", str(cell), "--params"]) == 0
    out = capsys.readouterr().out
    assert "  5 (0x05)  stepper_card" in out
    assert "  pull_out_torque_nm = 1.5 (default 2.0)  [a number > 0 (N*m);" in out
    assert "  travel_mm_per_rev  = 40.0  [" in out
