"""Cells: which virtual devices, at which node IDs, with which parameters and plants.

A cell file (TOML) looks like::

    [cell]
    name = "tentacle"
    cycle_us = 1000          # communication cycle period (0x1006), the stepped-time step
    world = "tentacle"       # optional plant coupling shared by several devices
                             # (hil.worlds; configured in an optional [world] table)

    [[device]]
    kind = "stepper_card"    # see DEVICE_KINDS (hil nodes --params, docs/PARAMETERS.md)
    node_id = 4
    pull_out_torque_nm = 2.0 # kind-specific parameters

Each kind's parameters, with their defaults, units and accepted ranges, are its
class's ``PARAMS`` (:class:`hil.params.Param`); the device constructors validate
with the same schema; its default node IDs are its ``DEFAULT_NODE_IDS``. Relations
between parameters (a drive's ``safety_plc_node`` is not its own ID; a PLC's
``monitored_nodes`` are distinct and not its own) are checked here, and the devices a
world needs by the world's class.

Without a cell file the daemon hosts every device kind that exists, at the
default node IDs of ARCHITECTURE.md (``default_cell``). A scenario file embeds the same tables.
:meth:`CellSpec.build_side` is the one place that assembles a cell's device side (devices,
world, :class:`hil.device_side.DeviceSide`) for the daemon, replays and benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from devices.base import VirtualDevice
from devices.bldc.drive import BldcDrive
from devices.joint_drive.drive import JointDrive
from devices.jr3.bridge import Jr3Bridge
from devices.pd3.daq import Pd3Daq
from devices.robot_axes.device import RobotAxes
from devices.safety_plc.plc import SafetyPlc
from devices.stepper.card import StepperCard
from hil.clock import DeviceClock
from hil.config import REQUIRED, ConfigError, check_table
from hil.device_side import DeviceSide
from hil.params import Param, registry, shown
from hil.params import node_id as node_id_param
from hil.worlds import NO_WORLD, WORLDS
from hil.worlds.base import World

#: device kind -> its class: ``PARAMS`` (the schema its constructor validates with) and
#: ``DEFAULT_NODE_IDS``; a new kind is one more class here
DEVICE_KINDS = registry(SafetyPlc, BldcDrive, StepperCard, RobotAxes, JointDrive, Pd3Daq, Jr3Bridge)

CELL_SCHEMA = {
    "name": (str, "cell"),
    "cycle_us": Param(
        int, 1000, 100, 1_000_000, unit="us", doc="communication cycle period (0x1006)"
    ),
    "world": Param(str, NO_WORLD, choices=(NO_WORLD, *WORLDS)),
}
NODE_ID = node_id_param()


@dataclass
class DeviceSpec:
    kind: str
    node_id: int
    params: dict = field(default_factory=dict)


@dataclass
class CellSpec:
    name: str = "cell"
    cycle_us: int = 1000
    world: str = NO_WORLD
    devices: list[DeviceSpec] = field(default_factory=list)
    world_params: dict = field(default_factory=dict)

    def build(self, clock: DeviceClock) -> list[VirtualDevice]:
        return [DEVICE_KINDS[d.kind](d.node_id, clock, **d.params) for d in self.devices]

    def build_world(self, devices: list[VirtualDevice], seed: int = 0) -> World | None:
        if self.world == NO_WORLD:
            return None
        return WORLDS[self.world](devices, self.world_params, seed)

    def build_side(self, bus, clock: DeviceClock, seed: int = 0) -> DeviceSide:
        """The cell's devices on ``clock``, its world seeded with ``seed``, hosted on ``bus``
        (a python-can bus; ``side.devices`` and ``side.world`` are what was built)."""
        devices = self.build(clock)
        return DeviceSide(bus, clock, devices, self.build_world(devices, seed))


def default_cell() -> CellSpec:
    """Every device kind at its default node IDs. The drives are not commissioned into the
    PLC's safety configuration (they move without it, as in the scenarios without a PLC),
    so the default cell's PLC monitors no drive; ``scenarios/cell_safety.toml`` is a cell
    under the PLC."""
    params = {"safety_plc": {"monitored_nodes": []}}
    devices = [
        DeviceSpec(kind, node_id, dict(params.get(kind, {})))
        for kind, cls in DEVICE_KINDS.items()
        for node_id in cls.DEFAULT_NODE_IDS
    ]
    return CellSpec(name="default", devices=devices)


def parse_cell(data: dict, file: str | Path) -> CellSpec:
    """Validate the [cell] and [[device]] tables of a cell or scenario file."""
    table = check_table(file, "cell", data.get("cell", {}), CELL_SCHEMA)
    raw_devices = data.get("device", [])
    if not isinstance(raw_devices, list) or not raw_devices:
        raise ConfigError(file, "device", "needs at least one [[device]] table")
    devices, seen = [], {}
    for i, raw in enumerate(raw_devices):
        where = f"device[{i}]"
        if not isinstance(raw, dict):
            raise ConfigError(file, where, "must be a table")
        kind = raw.get("kind")
        if kind not in DEVICE_KINDS:
            what = "missing (required)" if kind is None else f"unknown device kind {shown(kind)}"
            raise ConfigError(
                file, f"{where}.kind", f"{what}; accepted values: {', '.join(DEVICE_KINDS)}"
            )
        cls = DEVICE_KINDS[kind]
        schema = {"kind": (str, REQUIRED), "node_id": NODE_ID, **cls.PARAMS}
        spec = check_table(file, where, raw, schema)
        node_id = spec["node_id"]
        if node_id in seen:
            raise ConfigError(
                file, f"{where}.node_id", f"duplicate node ID {node_id} (also {seen[node_id]})"
            )
        seen[node_id] = where
        params = {k: v for k, v in spec.items() if k not in ("kind", "node_id")}
        _check_relations(file, where, node_id, params)
        devices.append(DeviceSpec(kind, node_id, params))
    plcs = sorted(d.node_id for d in devices if d.kind == "safety_plc")
    for i, d in enumerate(devices):
        plc = d.params.get("safety_plc_node", 0)
        if plc and plc not in plcs:
            raise ConfigError(
                file,
                f"device[{i}].safety_plc_node",
                f"node {plc} is not a safety_plc of the cell; accepted: "
                f"{', '.join(map(str, [*plcs, 0]))} (0: not commissioned)",
            )
    world_params = _parse_world(
        file, table["world"], data.get("world", {}), {d.node_id: d.kind for d in devices}
    )
    return CellSpec(table["name"], table["cycle_us"], table["world"], devices, world_params)


def _parse_world(file, kind: str, table, devices: dict[int, str]) -> dict:
    """The ``[world]`` table checked by the world's class, which also checks that the
    devices it couples are in the cell (``devices``: node ID -> device kind)."""
    if kind == NO_WORLD:
        return check_table(file, "world", table, {})
    world = WORLDS[kind]
    params = world.parse(file, table)
    world.check_cell(file, params, devices)
    return params


def _check_relations(file, where: str, node_id: int, params: dict) -> None:
    """What one parameter's range cannot say: the node IDs a device names besides its own."""
    if params.get("safety_plc_node") == node_id:
        raise ConfigError(
            file,
            f"{where}.safety_plc_node",
            f"{node_id} is the device's own node ID; accepted: the safety "
            "PLC's node ID 1..64, or 0 (not commissioned)",
        )
    nodes = params.get("monitored_nodes", [])
    for k, node in enumerate(nodes):
        if node == node_id:
            raise ConfigError(
                file,
                f"{where}.monitored_nodes[{k}]",
                f"{node} is the PLC's own node ID; accepted: drive node IDs",
            )
        if node in nodes[:k]:
            raise ConfigError(
                file,
                f"{where}.monitored_nodes[{k}]",
                f"node {node} listed twice; accepted: distinct node IDs",
            )
