"""The ``cell_safety`` world: a human-robot cell around the safety PLC.

What is in it: the stepper tentacle (when the cell has three stepper cards:
``hil.worlds.tentacle.TentacleWorld``), the XY stage of two BLDC drives, a JR3 at the
stage's tip, a safety PLC and one person (``devices.plants.human``). Each
step the world wires the person to the PLC's inputs -- e-stop, enabling
switch, mode selector, light curtain, safety mats, laser scanner -- as the
PLC's input terminals would see them at that instant (the PLC reads them at
its next scan: one cycle of input delay). The person's push on the tip acts
on both drives at their PWM rate (the drives' load input) and is what the
JR3 measures.

``[world]`` keys: ``path`` ([[t_s, distance_m], ...]), ``enabling``,
``estop`` ([[t_on, t_off], ...]), ``selector`` ([[t_s, mode], ...]),
``[[world.contact]]`` (``t_s``, ``force_n``, ``rise_s``, ``hold_s``,
``fall_s``), ``contact_direction_deg`` (direction of the push in the XY
plane, 0 = +x), ``reach_m``, ``light_curtain_m``, ``body_depth_m``,
``mat_outer_m``, ``scanner_noise_m``, ``scanner_range_m``, ``plc_node``,
``x_node``, ``y_node``, ``jr3_node`` (0 = the cell's first of that kind).
"""

from __future__ import annotations

import math

import numpy as np

from devices.bldc.drive import BldcDrive
from devices.jr3.bridge import Jr3Bridge
from devices.plants.human import Contact, HumanInCell
from devices.safety_plc.plc import SafetyPlc
from devices.stepper.card import StepperCard
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.worlds.base import DEVICE_NODE, World
from hil.worlds.tentacle import TentacleWorld


def _pairs(default, doc: str, kind=float) -> Param:
    return Param(list, default, item=Param(list, REQUIRED, length=2, item=Param(kind)), doc=doc)


def _metres(default: float, low_open: bool = False) -> Param:
    return Param(float, default, 0.0, low_open=low_open, unit="m")


CONTACT_SCHEMA = {
    "t_s": Param(float, REQUIRED, 0.0, unit="s"),
    "force_n": Param(float, REQUIRED, 0.0, low_open=True, unit="N"),
    "rise_s": Param(float, 0.1, 0.0, unit="s"),
    "hold_s": Param(float, 0.5, 0.0, unit="s"),
    "fall_s": Param(float, 0.1, 0.0, unit="s"),
}


def human(params: dict, seed: int = 0) -> HumanInCell:
    return HumanInCell(
        path=[tuple(p) for p in params["path"]],
        enabling=[tuple(p) for p in params["enabling"]],
        estop=[tuple(p) for p in params["estop"]],
        contacts=[Contact(**c) for c in params["contact"]],
        selector=[tuple(p) for p in params["selector"]],
        reach_m=params["reach_m"],
        light_curtain_m=params["light_curtain_m"],
        body_depth_m=params["body_depth_m"],
        mat_span_m=(0.0, params["mat_outer_m"]),
        scanner_range_m=params["scanner_range_m"],
        scanner_noise_m=params["scanner_noise_m"],
        seed=seed,
    )


def _pick(devices, kind, node: int, what: str, rank: int = 0):
    found = sorted((d for d in devices if isinstance(d, kind)), key=lambda d: d.node_id)
    if node:
        found = [d for d in found if d.node_id == node]
        rank = 0
    if len(found) <= rank:
        raise ValueError(
            f"cell_safety world: no {what} {'at node ' + str(node) if node else 'in the cell'}"
        )
    return found[rank]


class PushWrench:
    """The person's push as the JR3 at the tip measures it: ``(t_s) -> [Fx, Fy, 0, 0, 0, 0]``
    along the push direction. ``block(times_s)`` gives a cycle's head samples at once (the
    bridge asks so, ``devices.jr3.bridge``): outside every contact window the rows are the
    zero push's row, built once; a block that meets a window is asked sample by sample.
    Row k is bit for bit ``self(times_s[k])`` either way."""

    def __init__(self, push_n, windows: tuple[tuple[float, float], ...], cx: float, cy: float):
        self.push_n, self.windows, self.cx, self.cy = push_n, windows, cx, cy
        self._rest = np.array([(cx * 0.0, cy * 0.0, 0.0, 0.0, 0.0, 0.0)] * 64, dtype=float)

    def __call__(self, t: float) -> tuple[float, ...]:
        f = self.push_n(t)
        return (self.cx * f, self.cy * f, 0.0, 0.0, 0.0, 0.0)

    def block(self, times_s) -> np.ndarray:
        times = times_s if type(times_s) is list else np.asarray(times_s).reshape(-1).tolist()
        n = len(times)
        if n and n <= len(self._rest):
            first, last = min(times), max(times)
            if all(last < start or end <= first for start, end in self.windows):
                return self._rest[:n].copy()  # no time in a window: push_n is 0.0 at each
        return np.array([self(t) for t in times], dtype=float).reshape(n, 6)


class CellSafetyWorld(World):
    kind = "cell_safety"
    PARAMS = {
        "path": _pairs([[0.0, 3.0]], "[[t_s, distance_m], ...]"),
        "enabling": _pairs([], "[[t_on_s, t_off_s], ...]"),
        "estop": _pairs([], "[[t_on_s, t_off_s], ...]"),
        "selector": _pairs([], "[[t_s, mode 1..4], ...]", (float, int)),
        "contact": (list, []),
        "contact_direction_deg": Param(float, 0.0, -360.0, 360.0, unit="deg"),
        "reach_m": _metres(0.9),
        "light_curtain_m": _metres(1.3),
        "body_depth_m": _metres(0.3),
        "mat_outer_m": _metres(1.1),
        "scanner_noise_m": _metres(0.0),
        "scanner_range_m": _metres(5.0, low_open=True),
        "plc_node": DEVICE_NODE,
        "x_node": DEVICE_NODE,
        "y_node": DEVICE_NODE,
        "jr3_node": DEVICE_NODE,
    }
    NEEDS = (("safety_plc", 1), ("bldc_drive", 2))
    NODES = {
        "plc_node": "safety_plc",
        "x_node": "bldc_drive",
        "y_node": "bldc_drive",
        "jr3_node": "jr3_bridge",
    }

    @classmethod
    def parse(cls, file, table) -> dict:
        """The ``[world]`` table; building the person checks the schedules."""
        params = super().parse(file, table)
        params["contact"] = [
            check_table(file, f"world.contact[{i}]", raw, CONTACT_SCHEMA)
            for i, raw in enumerate(params["contact"])
        ]
        try:
            human(params)
        except (ValueError, TypeError) as err:
            raise ConfigError(file, "world", str(err)) from None
        return params

    def __init__(self, devices, params: dict, seed: int = 0):
        self.plc: SafetyPlc = _pick(devices, SafetyPlc, params["plc_node"], "safety_plc")
        self.x: BldcDrive = _pick(devices, BldcDrive, params["x_node"], "bldc_drive (x)")
        self.y: BldcDrive = _pick(devices, BldcDrive, params["y_node"], "bldc_drive (y)", 1)
        self.jr3: Jr3Bridge | None = None
        if any(isinstance(d, Jr3Bridge) for d in devices):
            self.jr3 = _pick(devices, Jr3Bridge, params["jr3_node"], "jr3_bridge")
        cards = [d for d in devices if isinstance(d, StepperCard)]
        self.tentacle = TentacleWorld(devices, {}, seed) if len(cards) >= 3 else None
        self.human = human(params, seed)
        self._contact_windows = tuple((c.t_s, c.end_s) for c in self.human.contacts)
        angle = math.radians(params["contact_direction_deg"])
        self.push_direction = (math.cos(angle), math.sin(angle))
        cx, cy = self.push_direction
        self.x.load = self._drive_load(cx)
        self.y.load = self._drive_load(cy)
        if self.jr3 is not None:
            self.jr3.wrench_source = PushWrench(self._push_n, self._contact_windows, cx, cy)
        self._wire_inputs(0.0)  # the PLC's terminals carry the world from power-on

    def _push_n(self, t: float) -> float:
        """The person's push on the end effector at ``t`` (``contact_force_n``): the BLDC
        PWM loops and the JR3 ask about 200 times per 4 ms cycle, nearly always outside
        every contact's [t_s, end_s), where the model's answer is 0.0 without looking."""
        for start, end in self._contact_windows:
            if start <= t < end:
                return self.human.contact_force_n(t)
        return 0.0

    def _drive_load(self, component: float):
        """A drive's load input ``(t, x, v) -> N``: the push's component along its axis,
        ``component * _push_n(t)`` with ``_push_n``'s window test written out (the drives
        ask at their PWM rate, about 16 times per 4 ms cycle)."""
        windows, contact_force_n = self._contact_windows, self.human.contact_force_n

        def load(t: float, x: float, v: float) -> float:
            for start, end in windows:
                if start <= t < end:
                    return component * contact_force_n(t)
            return component * 0.0

        return load

    def step(self, now_us: int) -> None:
        if self.tentacle is not None:
            self.tentacle.step(now_us)
        self._wire_inputs(now_us * 1e-6)

    def _wire_inputs(self, t: float) -> None:
        person, inputs = self.human, self.plc.inputs
        inputs.estop_pressed = person.estop_pressed(t)
        inputs.enabling_held = person.enabling_held(t)
        inputs.mode_selector = person.selector_mode(t) or 0
        inputs.light_curtain_interrupted = person.light_curtain_interrupted(t)
        inputs.safety_mat_occupied = person.mat_occupied(t)
        inputs.scanner_distance_m = person.scanner_m(t)

    def tip_xy_m(self) -> tuple[float, float]:
        return self.x.motor.position_m, self.y.motor.position_m

    def truth(self, now_us: int) -> dict[str, float]:
        """Where the person really is (distance from the hazard, not the scanner's noisy
        reading), the stage's real position, and the tentacle's truth when it is there."""
        t = now_us * 1e-6
        x, y = self.tip_xy_m()
        values = {
            "human.distance_m": float(self.human.distance_m(t)),
            "stage.x_m": float(x),
            "stage.y_m": float(y),
        }
        if self.tentacle is not None:
            values.update(self.tentacle.truth(now_us))
        return values
