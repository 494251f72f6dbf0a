"""The ``tentacle`` world: the cable-driven arm of the tentacle source.

Segment s's three cables hang on axes 0-2 of the s-th stepper card (node IDs in
ascending order); the plant turns the motors' real shaft angles into cable tensions and
gives each motor its load torque for the next step (one cycle of lag, far below the
arm's dynamics). The real bends are what a camera would see. The seed draws each
motor's pull-out torque within ±5 % of its nominal value (manufacturing spread), which
matters only near the limit.

``[world.camera]`` (optional, :mod:`hil.worlds.camera`): a camera facing the bending plane
that watches the real tip (``camera_point_m``: the real bends through the constant-curvature
kinematics); the daemon publishes its frames over Zenoh. Without it the world has no keys.
"""

from __future__ import annotations

import numpy as np

from devices.plants.tentacle import TentacleArmParameters, TentaclePlant
from controllers import tentacle_kinematics as tk
from devices.stepper.card import StepperCard
from hil.worlds.base import World
from hil.worlds.camera import CAMERA_PARAMS, check_camera

ARM = TentacleArmParameters()
#: the kinematic model of the same arm (geometry only): where the real bends put the tip
GEOMETRY = tk.TentacleGeometry(
    ARM.segment_length_m, ARM.cable_radius_m, ARM.n_cables, ARM.spool_radius_m, ARM.coupled_routing
)


class TentacleWorld(World):
    kind = "tentacle"
    NEEDS = (("stepper_card", len(ARM.segment_length_m)),)

    CABLES_PER_SEGMENT = 3

    PULL_OUT_SPREAD = 0.05
    SUBTABLES = {"camera": CAMERA_PARAMS}

    @classmethod
    def parse(cls, file, table) -> dict:
        params = super().parse(file, table)
        if "camera" in params:
            check_camera(file, params["camera"])
        return params

    def __init__(self, devices, params: dict | None = None, seed: int = 0):
        self.camera_params = (params or {}).get("camera")
        cards = sorted((d for d in devices if isinstance(d, StepperCard)), key=lambda d: d.node_id)
        n_segments = len(ARM.segment_length_m)
        if len(cards) < n_segments:
            raise ValueError(
                f"tentacle world needs {n_segments} stepper cards, cell has {len(cards)}"
            )
        self.arm = ARM
        self.plant = TentaclePlant(ARM)
        self.axes = [
            card.axes[i] for card in cards[:n_segments] for i in range(self.CABLES_PER_SEGMENT)
        ]
        #: the keys of :meth:`truth`, in their order (built once, not per cycle)
        self.truth_keys = (
            *(f"tentacle.bend_rad.{i}" for i in range(len(self.plant.bends_flat))),
            *(f"tentacle.lost_steps.{i}" for i in range(len(self.axes))),
            *(f"tentacle.load_torque_nm.{i}" for i in range(len(self.plant.load_torques_flat))),
        )
        rng = np.random.default_rng(seed)
        for axis in self.axes:
            axis.pull_out_torque_nm *= 1 + rng.uniform(-self.PULL_OUT_SPREAD, self.PULL_OUT_SPREAD)
            axis.reset_motor()

    def step(self, now_us: int) -> None:
        axes = self.axes
        torques = self.plant.solve([axis.motor.real_angle_rad for axis in axes])
        for axis, torque in zip(axes, torques):
            axis.load_torque_nm = torque

    def truth(self, now_us: int) -> dict[str, float]:
        """The real bends (3 segments x theta, phi, rad: what a camera would see) and per
        axis the steps its motor lost and its cable's load torque."""
        plant = self.plant
        values = [*plant.bends_flat, *[float(axis.motor.lost_steps) for axis in self.axes]]
        values += plant.load_torques_flat
        return dict(zip(self.truth_keys, values))

    @property
    def bends(self) -> np.ndarray:
        return self.plant.bends

    def camera_point_m(self) -> tuple[float, float, float]:
        """The real tip [m], base frame: what the camera sees."""
        return tuple(tk.tip_pose(GEOMETRY, self.plant.bends)[:3, 3].tolist())
