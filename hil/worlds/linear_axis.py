"""The ``linear_axis`` world: an operator's hand on one BLDC drive's lever."""

from __future__ import annotations

from devices.bldc.drive import BldcDrive
from devices.plants.linear_motor import LinearMotorParameters
from devices.plants.operator_hand import Grab, OperatorHand
from hil.config import REQUIRED, ConfigError, Param, check_table
from hil.worlds.base import DEVICE_NODE, TIME_S, World, device_at

BREAKPOINTS = Param(
    list, [], item=Param(list, REQUIRED, length=2, item=Param(float)), doc="[[t_s, value], ...]"
)
GRAB_SCHEMA = {
    "t_s": TIME_S,
    "position_m": Param(
        float,
        REQUIRED,
        *LinearMotorParameters().travel_m,
        unit="m",
        doc="where the hand holds the lever: inside the travel",
    ),
    "release_s": TIME_S,
    "approach_s": Param(float, 0.3, 0.0, unit="s"),
    "stiffness_n_m": Param(float, 20_000.0, 0.0, unit="N/m"),
    "damping_ns_m": Param(float, 400.0, 0.0, unit="N*s/m"),
}


class LinearAxisWorld(World):
    """``linear_axis``: an operator's hand on one BLDC drive's lever.

    ``[world]``: ``node`` (the drive; 0 = the cell's first BLDC drive), any
    number of ``[[world.grab]]`` tables (``t_s``, ``position_m``,
    ``release_s``, optional ``approach_s``, ``stiffness_n_m``,
    ``damping_ns_m``: see ``devices.plants.operator_hand``) and ``push``, a
    list of ``[t_s, force_n]`` breakpoints. The hand acts at the drive's PWM
    rate through the drive's load input (with its affine laws: ``OperatorHand.piece``),
    so ``step`` has nothing left to do.
    """

    kind = "linear_axis"
    PARAMS = {"node": DEVICE_NODE, "grab": (list, []), "push": BREAKPOINTS}
    NEEDS = (("bldc_drive", 1),)
    NODES = {"node": "bldc_drive"}

    def __init__(self, devices, params: dict, seed: int = 0):
        self.drive = device_at(devices, BldcDrive, params["node"], "linear_axis world")
        self.hand = OperatorHand(
            [Grab(**g) for g in params["grab"]], [tuple(p) for p in params["push"]]
        )
        self.drive.set_load(self.hand.force_n, self.hand.piece)

    @classmethod
    def parse(cls, file, table) -> dict:
        params = super().parse(file, table)
        grabs = []
        for i, raw in enumerate(params["grab"]):
            grab = check_table(file, f"world.grab[{i}]", raw, GRAB_SCHEMA)
            if grab["release_s"] <= grab["t_s"]:
                raise ConfigError(
                    file, f"world.grab[{i}].release_s", f"must be after t_s ({grab['t_s']})"
                )
            grabs.append(grab)
        params["grab"] = grabs
        return params

    def step(self, now_us: int) -> None:
        pass

    def truth(self, now_us: int) -> dict[str, float]:
        """Where the lever really is (the motor's position, not the encoder's counts)."""
        return {"lever.position_m": float(self.drive.motor.position_m)}
