"""World couplings: plants that several devices share, and what acts on them from outside.

A cell names its world (``[cell] world``) and may configure it in a
``[world]`` table, validated against the world's schema below (a bad key or
value fails before anything starts, naming file, key and accepted values).

``tentacle``: the cable-driven arm of the tentacle source. Segment s's three
cables hang on axes 0-2 of the s-th stepper card (node IDs in ascending
order); the plant turns the motors' real shaft angles into cable tensions and
gives each motor its load torque for the next step (one cycle of lag, far
below the arm's dynamics). The real bends are what a camera would see. The
seed draws each motor's pull-out torque within ±5 % of its nominal value
(manufacturing spread), which matters only near the limit.
"""

from __future__ import annotations

import numpy as np

from devices.bldc.drive import BldcDrive
from devices.plants.linear_motor import FlexibleRod, LinearMotorParameters
from devices.plants.operator_hand import Grab, OperatorHand
from devices.plants.tentacle import TentacleArmParameters, TentaclePlant
from devices.stepper.card import StepperCard
from hil.worlds import cell_safety as worlds_safety
from hil.worlds import ft as worlds_ft
from hil.config import REQUIRED, ConfigError, Param, check_table

_FT_SCHEMAS = worlds_ft.SCHEMAS


class TentacleWorld:
    CABLES_PER_SEGMENT = 3

    PULL_OUT_SPREAD = 0.05

    def __init__(self, devices, seed: int = 0,
                 params: TentacleArmParameters = TentacleArmParameters()):
        cards = sorted((d for d in devices if isinstance(d, StepperCard)), key=lambda d: d.node_id)
        n_segments = len(params.segment_length_m)
        if len(cards) < n_segments:
            raise ValueError(f"tentacle world needs {n_segments} stepper cards, cell has "
                             f"{len(cards)}")
        self.params = params
        self.plant = TentaclePlant(params)
        self.axes = [card.axes[i] for card in cards[:n_segments]
                     for i in range(self.CABLES_PER_SEGMENT)]
        self._angles = np.zeros(len(self.axes))
        rng = np.random.default_rng(seed)
        for axis in self.axes:
            axis.pull_out_torque_nm *= 1 + rng.uniform(-self.PULL_OUT_SPREAD, self.PULL_OUT_SPREAD)
            axis.reset_motor()

    def step(self, now_us: int) -> None:
        angles = self._angles
        for i, axis in enumerate(self.axes):
            angles[i] = axis.motor.real_angle_rad
        torques = self.plant.update(angles).ravel()
        for axis, torque in zip(self.axes, torques):
            axis.load_torque_nm = float(torque)

    @property
    def bends(self) -> np.ndarray:
        return self.plant.bends

    def truth(self, now_us: int) -> dict[str, float]:
        """The real bends (3 segments x theta, phi, rad: what a camera would see) and per
        axis the steps its motor lost and its cable's load torque."""
        values = {f"tentacle.bend_rad.{i}": float(v)
                  for i, v in enumerate(np.ravel(self.plant.bends))}
        for i, axis in enumerate(self.axes):
            values[f"tentacle.lost_steps.{i}"] = float(axis.motor.lost_steps)
        for i, torque in enumerate(np.ravel(self.plant.load_torques_nm)):
            values[f"tentacle.load_torque_nm.{i}"] = float(torque)
        return values


class LinearAxisWorld:
    """``linear_axis``: an operator's hand on one BLDC drive's lever.

    ``[world]``: ``node`` (the drive; 0 = the cell's first BLDC drive), any
    number of ``[[world.grab]]`` tables (``t_s``, ``position_m``,
    ``release_s``, optional ``approach_s``, ``stiffness_n_m``,
    ``damping_ns_m``: see ``devices.plants.operator_hand``) and ``push``, a
    list of ``[t_s, force_n]`` breakpoints. The hand acts at the drive's PWM
    rate through the drive's load input, so ``step`` has nothing left to do.
    """

    def __init__(self, devices, params: dict):
        self.drive = _drive(devices, params["node"], "linear_axis world")
        self.hand = OperatorHand([Grab(**g) for g in params["grab"]],
                                 [tuple(p) for p in params["push"]])
        self.drive.load = self.hand.force_n

    def step(self, now_us: int) -> None:
        pass

    def truth(self, now_us: int) -> dict[str, float]:
        """Where the lever really is (the motor's position, not the encoder's counts)."""
        return {"lever.position_m": float(self.drive.motor.position_m)}


class XyRodWorld:
    """``xy_rod``: the two-axis lever (x drive carries the y motor) pulled by a flexible rod
    whose far end a slow rotary motor drives around a circle (the source's test rig).

    ``[world]``: ``x_node``/``y_node`` (0 = the cell's first/second BLDC drive by
    node ID), ``rod_radius_m``, ``rod_frequency_hz``, ``rod_stiffness_n_m``,
    ``rod_damping_ns_m``, ``center_x_m``, ``center_y_m``. The rod's force is
    separable per axis (k·(p_end − p_tip) − c·(v_tip − v_end) componentwise), so
    each drive takes its own component at its PWM rate.
    """

    def __init__(self, devices, params: dict):
        self.x = _drive(devices, params["x_node"], "xy_rod world (x)", rank=0)
        self.y = _drive(devices, params["y_node"], "xy_rod world (y)", rank=1)
        self.rod = FlexibleRod((params["center_x_m"], params["center_y_m"]),
                               params["rod_radius_m"], params["rod_frequency_hz"],
                               params["rod_stiffness_n_m"], params["rod_damping_ns_m"])
        rod = self.rod
        self.x.load = lambda t, x, v: rod.force_xy_n(t, x, 0.0, v, 0.0)[0]
        self.y.load = lambda t, y, v: rod.force_xy_n(t, 0.0, y, 0.0, v)[1]

    @property
    def tip_xy_m(self) -> tuple[float, float]:
        return self.x.motor.position_m, self.y.motor.position_m

    def step(self, now_us: int) -> None:
        pass

    def truth(self, now_us: int) -> dict[str, float]:
        """Where the lever tip really is."""
        x, y = self.tip_xy_m
        return {"tip.x_m": float(x), "tip.y_m": float(y)}


def _drive(devices, node: int, what: str, rank: int = 0) -> BldcDrive:
    """The cell's BLDC drive at ``node``; with node 0 the ``rank``-th by node ID."""
    drives = sorted((d for d in devices if isinstance(d, BldcDrive)), key=lambda d: d.node_id)
    if not node:
        if rank >= len(drives):
            raise ValueError(f"{what} needs {rank + 1} bldc_drive(s) in the cell, found "
                             f"{len(drives)}")
        return drives[rank]
    for drive in drives:
        if drive.node_id == node:
            return drive
    raise ValueError(f"{what}: node {node} is not a bldc_drive of the cell "
                     f"({[d.node_id for d in drives]})")


TIME_S = Param(float, REQUIRED, 0.0, unit="s", doc="scenario time")
DEVICE_NODE = Param(int, 0, 0, 127, doc="node ID of a device of the cell (0: the first of "
                                        "its kind)")
BREAKPOINTS = Param(list, [], item=Param(list, REQUIRED, length=2, item=Param(float)),
                    doc="[[t_s, value], ...]")

GRAB_SCHEMA = {"t_s": TIME_S,
               "position_m": Param(float, REQUIRED, *LinearMotorParameters().travel_m, unit="m",
                                   doc="where the hand holds the lever: inside the travel"),
               "release_s": TIME_S, "approach_s": Param(float, 0.3, 0.0, unit="s"),
               "stiffness_n_m": Param(float, 20_000.0, 0.0, unit="N/m"),
               "damping_ns_m": Param(float, 400.0, 0.0, unit="N*s/m")}

#: world -> schema of its [world] table
WORLD_SCHEMAS: dict[str, dict] = {
    "none": {},
    "tentacle": {},
    "linear_axis": {"node": DEVICE_NODE, "grab": (list, []), "push": BREAKPOINTS},
    "xy_rod": {"x_node": DEVICE_NODE, "y_node": DEVICE_NODE,
               "rod_radius_m": Param(float, 0.05, 0.0, unit="m"),
               "rod_frequency_hz": Param(float, 0.5, 0.0, 50.0, unit="Hz"),
               "rod_stiffness_n_m": Param(float, 20.0, 0.0, unit="N/m"),
               "rod_damping_ns_m": Param(float, 0.0, 0.0, unit="N*s/m"),
               "center_x_m": Param(float, 0.0, unit="m"),
               "center_y_m": Param(float, 0.0, unit="m")},
    **_FT_SCHEMAS,
    "jr3_payload": worlds_ft.JR3_PAYLOAD_SCHEMA,
    "cell_safety": worlds_safety.SCHEMA,
}


def parse_world(file, name: str, table) -> dict:
    """Validate a cell's ``[world]`` table for world ``name``; returns it with defaults."""
    params = check_table(file, "world", table, WORLD_SCHEMAS[name])
    if name == "linear_axis":
        grabs = []
        for i, raw in enumerate(params["grab"]):
            grab = check_table(file, f"world.grab[{i}]", raw, GRAB_SCHEMA)
            if grab["release_s"] <= grab["t_s"]:
                raise ConfigError(file, f"world.grab[{i}].release_s",
                                  f"must be after t_s ({grab['t_s']})")
            grabs.append(grab)
        params["grab"] = grabs
    if name in _FT_SCHEMAS:
        params = worlds_ft.parse(file, name, params)
    if name == "jr3_payload":
        params = worlds_ft.parse_jr3_payload(file, params)
    if name == "cell_safety":
        params = worlds_safety.parse(file, params)
    return params


#: world -> [(device kind, how many the world needs)]
WORLD_NEEDS: dict[str, list[tuple[str, int]]] = {
    "tentacle": [("stepper_card", len(TentacleArmParameters().segment_length_m))],
    "linear_axis": [("bldc_drive", 1)], "xy_rod": [("bldc_drive", 2)],
    "ft_shell": [("pd3_daq", 1)], "ft_planar": [("pd3_daq", 1)],
    "jr3_payload": [("jr3_bridge", 1)], "cell_safety": [("safety_plc", 1), ("bldc_drive", 2)],
}
#: world -> {[world] key naming a node: the device kind it must be}
WORLD_NODES: dict[str, dict[str, str]] = {
    "linear_axis": {"node": "bldc_drive"},
    "xy_rod": {"x_node": "bldc_drive", "y_node": "bldc_drive"},
    "cell_safety": {"plc_node": "safety_plc", "x_node": "bldc_drive", "y_node": "bldc_drive",
                    "jr3_node": "jr3_bridge"},
}


def check_world_cell(file, name: str, params: dict, kinds: dict[int, str]) -> None:
    """The devices a world couples are in the cell (``kinds``: node ID -> device kind)."""
    for kind, count in WORLD_NEEDS.get(name, []):
        found = sorted(node for node, k in kinds.items() if k == kind)
        if len(found) < count:
            raise ConfigError(file, "cell.world", f"world {name!r} needs {count} {kind} "
                                                  f"device(s), the cell has {len(found)}")
    for key, kind in WORLD_NODES.get(name, {}).items():
        node = params[key]
        if node and kinds.get(node) != kind:
            nodes = sorted(n for n, k in kinds.items() if k == kind)
            raise ConfigError(file, f"world.{key}", f"node {node} is not a {kind} of the cell; "
                                                    f"accepted: {', '.join(map(str, nodes))} "
                                                    "or 0 (the first)")


def build_world(name: str, devices, seed: int = 0, params: dict | None = None):
    if params is None:
        params = parse_world("-", name, {}) if name in WORLD_SCHEMAS else {}
    if name == "none":
        return None
    if name == "tentacle":
        return TentacleWorld(devices, seed)
    if name == "linear_axis":
        return LinearAxisWorld(devices, params)
    if name == "xy_rod":
        return XyRodWorld(devices, params)
    if name == "ft_shell":
        return worlds_ft.FtShellWorld(devices, params, seed)
    if name == "ft_planar":
        return worlds_ft.FtPlanarWorld(devices, params, seed)
    if name == "jr3_payload":
        return worlds_ft.Jr3PayloadWorld(devices, params)
    if name == "cell_safety":
        return worlds_safety.CellSafetyWorld(devices, params, seed)
    raise ValueError(f"unknown world {name!r}")
