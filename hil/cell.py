"""Cells: which virtual devices, at which node IDs, with which parameters and plants.

A cell file (TOML) looks like::

    [cell]
    name = "tentacle"
    cycle_us = 1000          # communication cycle period (0x1006), the stepped-time step
    world = "tentacle"       # optional plant coupling shared by several devices
                             # (hil.worlds; configured in an optional [world] table)

    [[device]]
    kind = "stepper_card"    # see DEVICE_KINDS
    node_id = 4
    pull_out_torque_nm = 2.0 # kind-specific parameters

Without a cell file the daemon hosts every device kind that exists, at the
default node IDs of ARCHITECTURE.md (``default_cell``). A scenario file embeds the same tables.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from devices.base import VirtualDevice
from devices.bldc.drive import BldcDrive
from devices.jr3.bridge import Jr3Bridge
from devices.pd3.daq import Pd3Daq
from devices.safety_plc.plc import DEFAULT_SAFEGUARDS, SafetyPlc
from devices.stepper.card import StepperCard
from hil.clock import DeviceClock
from hil.config import REQUIRED, ConfigError, check_choice, check_range, check_table
from hil.worlds import WORLD_SCHEMAS, parse_world

BLDC_DRIVE_PARAMS = {
    "drive_gain": (float, 3.075),  # motor V per D/A V (P-gain limit 9.5, see the EDS)
    "moving_mass_kg": (float, 5.8),  # 19.7 for the x axis, which carries the y motor
    "damping_ns_m": (float, 20.0),
    "stiffness_n_m": (float, 0.0),
    "inductance_h": (float, 0.010),
    "resistance_ohm": (float, 8.0),
    "back_emf_v_s_m": (float, 19.0),
    "force_constant_n_a": (float, 0.0),  # 0: equal to the back-EMF constant (ideal motor)
    "start_position_m": (float, 0.0),
    "bandwidth_hz": (float, 2500.0),
    "safety_plc_node": (int, 0),  # commissioned into the PLC's safety configuration (0: not)
}

#: kind -> (class, default node IDs, parameter schema)
DEVICE_KINDS: dict[str, tuple[type, tuple[int, ...], dict]] = {
    "safety_plc": (SafetyPlc, (1,), {
        "monitored_nodes": (list, [2, 3, 4, 5, 6]),  # drives whose safe-speed SRDO it consumes
        "force_sensor_node": (int, 0x20),  # JR3 bridge for the contact force (0: none)
        "safeguards": (int, DEFAULT_SAFEGUARDS),  # installed safeguards (safety.safeguards)
    }),
    "bldc_drive": (BldcDrive, (2, 3), BLDC_DRIVE_PARAMS),
    "stepper_card": (StepperCard, (4, 5, 6), {
        "pull_out_torque_nm": (float, 2.0),
        "travel_mm_per_rev": (float, 40.0),  # converts step/s to the safety limit's mm/s
        "safety_plc_node": (int, 0),
    }),
    "pd3_daq": (Pd3Daq, (16,), {}),
    "jr3_bridge": (Jr3Bridge, (32,), {
        "full_scales_n": (list, [200.0, 200.0, 400.0]),  # Fx, Fy, Fz (EEPROM: whole N)
        "full_scales_nm": (list, [20.0, 20.0, 20.0]),  # Mx, My, Mz (EEPROM: 0.1 N·m)
        "noise_counts": (float, 2.0),  # RMS per axis
        "decoupling_error": (float, 0.0),  # relative error of the decoupling matrix
        "init_time_us": (int, 100_000),  # power-on / reset initialisation
        "seed": (int, 0),
    }),
}
WORLDS = tuple(WORLD_SCHEMAS)

CELL_SCHEMA = {"name": (str, "cell"), "cycle_us": (int, 1000), "world": (str, "none")}


@dataclass
class DeviceSpec:
    kind: str
    node_id: int
    params: dict = field(default_factory=dict)


@dataclass
class CellSpec:
    name: str = "cell"
    cycle_us: int = 1000
    world: str = "none"
    devices: list[DeviceSpec] = field(default_factory=list)
    world_params: dict = field(default_factory=dict)

    def build(self, clock: DeviceClock) -> list[VirtualDevice]:
        return [DEVICE_KINDS[d.kind][0](d.node_id, clock, **d.params) for d in self.devices]


def default_cell() -> CellSpec:
    """Every device kind at its default node IDs. The drives are not commissioned into the
    PLC's safety configuration (they move without it, as in the scenarios without a PLC),
    so the default cell's PLC monitors no drive; ``scenarios/cell_safety.toml`` is a cell
    under the PLC."""
    params = {"safety_plc": {"monitored_nodes": []}}
    devices = [DeviceSpec(kind, node_id, dict(params.get(kind, {})))
               for kind, (_cls, ids, _s) in DEVICE_KINDS.items() for node_id in ids]
    return CellSpec(name="default", devices=devices)


def parse_cell(data: dict, file: str | Path) -> CellSpec:
    """Validate the [cell] and [[device]] tables of a cell or scenario file."""
    table = check_table(file, "cell", data.get("cell", {}), CELL_SCHEMA)
    check_range(file, "cell.cycle_us", table["cycle_us"], 100, 1_000_000)
    check_choice(file, "cell.world", table["world"], WORLDS)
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
            raise ConfigError(file, f"{where}.kind", f"unknown device kind {kind!r}; accepted "
                                                     f"values: {', '.join(DEVICE_KINDS)}")
        cls, _ids, param_schema = DEVICE_KINDS[kind]
        schema = {"kind": (str, REQUIRED), "node_id": (int, REQUIRED), **param_schema}
        spec = check_table(file, where, raw, schema)
        check_range(file, f"{where}.node_id", spec["node_id"], 1, 127)
        if spec["node_id"] in seen:
            raise ConfigError(file, f"{where}.node_id", f"duplicate node ID {spec['node_id']} "
                                                        f"(also {seen[spec['node_id']]})")
        seen[spec["node_id"]] = where
        params = {k: v for k, v in spec.items() if k not in ("kind", "node_id")}
        devices.append(DeviceSpec(kind, spec["node_id"], params))
    world_params = parse_world(file, table["world"], data.get("world", {}))
    return CellSpec(table["name"], table["cycle_us"], table["world"], devices, world_params)
