"""The ``machining`` world: a robot mills with a tool on a JR3 (issue 17, docs/machining.md).

Couples the robot TCP axis pair (``robot_axes``, node 7), the milling process
(``devices.plants.milling``) and the JR3 behind its CAN bridge (node 0x20):

- the feed axis's motion drives the process: every 125 us sub-step of the robot's
  G_v (``devices.robot_axes.tcp``) steps :class:`MillingProcess` with the
  sub-step's mean velocity (position-exact). The tool starts in free air at feed
  position 0; the workpiece edge is at ``surface_mm`` (the process engages there
  exactly). K_f is the ``material`` preset (or ``k_f_n_per_mm``), D_f(t) the
  ``damping`` knots ([[t_s, D_f], ...], two knots at one time make a step);
- the process force acts on the JR3 through the tool: sensor x against the feed
  (the feed force f is +F_x), y the perpendicular axis (the normal force
  f_n = ``normal_ratio`` f is +F_y), the tool tip ``tool_length_m`` down the
  sensor's z axis (M = r x F). The bridge samples this at its 8 kHz, each sample
  the state at its instant (the plants are advanced to it on demand);
- the normal force deflects the tool away from the workpiece by f_n / k(z) plus
  the arm's oscillation under load (``RobotCompliance``: 0.12 um/N at 11 Hz), z =
  ``z0_mm`` + feed position; the robot's 0x6064 does not see it.

- the load experiment of the stiffness compensation (``block_mm`` > 0): a rigid
  calibration block beside the path, its face at perpendicular position
  ``block_mm`` along the whole pass. Pressed into it (commanded normal position x
  beyond the face), the tool stays at the face and the arm yields by x - face: the
  contact force is f_n = (x - face) / (c(z) + c_osc sin(2 pi 11 Hz t)) (the same
  compliance and oscillation as under the process force), on the JR3 as +F_y. The
  tool cuts only in the cutting plane: while the perpendicular axis is lifted to
  ``clearance_mm`` or more, the milling process sees no engagement (its clock and
  the tool's travel go on; lowered again behind the cut surface it re-engages there,
  lowered over uncut material it starts cutting where it is);

``truth()`` (once per cycle): ``process.force_n`` (the true feed force),
``process.normal_force_n``, ``process.damping``, ``process.removed_mm``,
``process.in_contact``; ``robot.feed_mm``, ``robot.feed_velocity_mm_s``,
``robot.normal_mm`` (commanded perpendicular position), ``tool.normal_mm`` (true
tool position: commanded less the deflection), ``tool.deflection_mm``; and the
measurement arm's reading of the tool path, ``arm.feed_mm`` and ``arm.normal_mm``:
the true position plus Gaussian noise of ``arm_sigma_um`` (12.5 um: its 50 um
accuracy taken as 4 sigma, as tests/test_machining_stiffness.py), seeded.
"""

from __future__ import annotations

import math

import numpy as np

from devices.jr3.bridge import Jr3Bridge
from devices.plants.milling import PRESETS, DfSchedule, MillingProcess
from devices.plants.robot_feed_axis import RobotCompliance
from devices.robot_axes.device import RobotAxes
from hil.config import REQUIRED, ConfigError, Param
from hil.worlds.base import DEVICE_NODE, World, device_at


class MachiningWorld(World):
    """``machining``: robot feed axis + milling process + JR3 + measurement arm."""

    kind = "machining"
    PARAMS = {
        "robot_node": DEVICE_NODE,
        "jr3_node": DEVICE_NODE,
        "material": Param(str, "simulation", choices=tuple(PRESETS), doc="K_f preset"),
        "k_f_n_per_mm": Param(
            float, 0.0, 0.0, 10_000.0, unit="N/mm", doc="contact stiffness (0: the preset's)"
        ),
        "damping": Param(
            list,
            [[0.0, 1.0]],
            item=Param(list, REQUIRED, length=2, item=Param(float, REQUIRED)),
            doc="D_f(t) knots [[t_s, N*s/mm], ...]; two at one time: a step",
        ),
        "surface_mm": Param(
            float, 5.0, 0.0, 10_000.0, unit="mm", doc="feed position of the workpiece edge"
        ),
        "normal_ratio": Param(float, 0.5, 0.0, 10.0, doc="normal force / feed force"),
        "tool_length_m": Param(float, 0.1, 0.0, 2.0, unit="m", doc="sensor to tool tip"),
        "z0_mm": Param(
            float, 0.0, 0.0, 600.0, unit="mm", doc="workspace z of feed position 0 (k(z))"
        ),
        "block_mm": Param(
            float,
            0.0,
            0.0,
            100.0,
            unit="mm",
            doc="perpendicular position of the calibration block's face (0: no block)",
        ),
        "clearance_mm": Param(
            float,
            1.0,
            0.0,
            low_open=True,
            unit="mm",
            doc="the tool is out of the cutting plane from this perpendicular position on",
        ),
        "arm_sigma_um": Param(
            float, 12.5, 0.0, 1000.0, unit="um", doc="measurement arm noise (1 sigma)"
        ),
    }
    NEEDS = (("robot_axes", 1), ("jr3_bridge", 1))
    NODES = {"robot_node": "robot_axes", "jr3_node": "jr3_bridge"}

    def __init__(self, devices, params: dict, seed: int = 0):
        self.robot = device_at(devices, RobotAxes, params["robot_node"], "the machining world")
        self.bridge = device_at(devices, Jr3Bridge, params["jr3_node"], "the machining world")
        k_f = params["k_f_n_per_mm"] or PRESETS[params["material"]]
        self.schedule = DfSchedule(params["damping"])
        tcp = self.robot.tcp
        self.tcp = tcp
        self.mill = MillingProcess(stiffness_n_per_mm=k_f, damping=self.schedule)
        self.mill.time_s = tcp.t_us * 1e-6
        self.mill.gap_mm = min(0.0, tcp.feed_mm - params["surface_mm"])
        self.compliance = RobotCompliance()
        self.ratio = params["normal_ratio"]
        self.length_m = params["tool_length_m"]
        self.z0_mm = params["z0_mm"]
        self.arm_sigma_mm = params["arm_sigma_um"] * 1e-3
        self.block_mm = params["block_mm"]
        self.clearance_mm = params["clearance_mm"]

        self.rng = np.random.default_rng(seed)
        tcp.on_substep.append(self._substep)
        self.bridge.wrench_source = self

    @classmethod
    def parse(cls, file, table) -> dict:
        params = super().parse(file, table)
        try:
            DfSchedule(params["damping"])
        except ValueError as err:
            raise ConfigError(file, "world.damping", str(err)) from None
        if params["block_mm"] and params["block_mm"] <= params["clearance_mm"]:
            raise ConfigError(
                file,
                "world.block_mm",
                f"{params['block_mm']} mm: the block lies beyond clearance_mm "
                f"({params['clearance_mm']} mm), out of the cutting plane",
            )
        return params

    def _substep(self, t_us: int, h_s: float, mean_v: float) -> None:
        mill = self.mill
        if self.tcp.normal_mm < self.clearance_mm:
            if mill.gap_mm > 0.0:  # lowered over uncut material: the cut starts here
                mill.removed_mm += mill.gap_mm
                mill.gap_mm = 0.0
            mill.step(mean_v, h_s)
            return
        mill.force_n = 0.0  # lifted out of the cut (gap 0 there: at the cut surface)
        mill.gap_mm += mean_v * h_s  # position relative to the cut surface; no cutting
        mill.time_s += h_s

    def block_force_n(self, t_s: float) -> float:
        """The calibration block's force on the tool (0 out of contact)."""
        if not self.block_mm:
            return 0.0
        press = self.tcp.normal_mm - self.block_mm
        if press <= 0.0:
            return 0.0
        z = self.z0_mm + self.tcp.feed_mm
        cm = self.compliance
        wobble = cm.oscillation_mm_per_n * math.sin(
            2.0 * math.pi * cm.oscillation_hz * t_s + cm.oscillation_phase_rad
        )
        return press / (cm.field.compliance_mm_per_n(z) + wobble)

    def normal_force_n(self, t_s: float) -> float:
        return self.ratio * self.mill.force_n + self.block_force_n(t_s)

    def __call__(self, t_s: float) -> np.ndarray:
        """The wrench on the JR3 at ``t_s`` [F; M] (N, N*m): the plants brought up to it."""
        self.tcp.advance_to(round(t_s * 1e6))
        f = self.mill.force_n
        fn = self.normal_force_n(t_s)
        arm = self.length_m
        return np.array((f, fn, 0.0, -arm * fn, arm * f, 0.0))

    def block(self, times_s) -> np.ndarray:
        """:meth:`__call__` at each of ``times_s`` in order, ``(n, 6)`` rows: the same
        operations per sample (the plants brought up to it, then the forces), written out
        in one loop, one array built at the end instead of one per sample."""
        tcp, mill, arm, ratio = self.tcp, self.mill, self.length_m, self.ratio
        advance_to, block_force_n = tcp.advance_to, self.block_force_n
        times = times_s if type(times_s) is list else np.asarray(times_s, dtype=float).tolist()
        values: list[float] = []  # the rows, flat
        extend = values.extend
        for t_s in times:
            advance_to(round(t_s * 1e6))
            f = mill.force_n
            fn = ratio * mill.force_n + block_force_n(t_s)  # normal_force_n(t_s)
            extend((f, fn, 0.0, -arm * fn, arm * f, 0.0))
        return np.array(values).reshape(len(times), 6)

    def step(self, now_us: int) -> None:
        self.tcp.advance_to(now_us)

    def deflection_mm(self, now_us: int, normal_force_n: float | None = None) -> float:
        """The robot's deflection under the normal force at ``now_us`` (given: that force,
        already computed for the same instant)."""
        t_s = now_us * 1e-6
        fn = self.normal_force_n(t_s) if normal_force_n is None else normal_force_n
        z = self.z0_mm + self.tcp.feed_mm
        return self.compliance.deflection_mm(fn, z, t_s)

    def truth(self, now_us: int) -> dict[str, float]:
        tcp, mill = self.tcp, self.mill
        t_s = now_us * 1e-6
        normal_force = self.normal_force_n(t_s)  # once, for the deflection too
        deflection = self.deflection_mm(now_us, normal_force)
        tool = tcp.normal_mm - deflection
        noise = self.rng.normal(0.0, self.arm_sigma_mm, 2) if self.arm_sigma_mm else (0.0, 0.0)
        return {
            "process.force_n": mill.force_n,
            "process.normal_force_n": normal_force,
            "process.damping": self.schedule(t_s),
            "process.removed_mm": mill.removed_mm,
            "process.in_contact": float(mill.in_contact),
            "robot.feed_mm": tcp.feed_mm,
            "robot.feed_velocity_mm_s": tcp.velocity_mm_s,
            "robot.normal_mm": tcp.normal_mm,
            "tool.normal_mm": tool,
            "tool.deflection_mm": deflection,
            "arm.feed_mm": tcp.feed_mm + float(noise[0]),
            "arm.normal_mm": tool + float(noise[1]),
        }
