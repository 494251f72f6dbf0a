"""The ``impact_study`` world: a robot link strikes a JR3-instrumented arm dummy.

The impact study (``safety.impact``) struck a passive lower arm with a point
end-effector; this world is that rig on the bus. The link is a BLDC linear drive
(``bldc_drive``, default node 2): its mover is the robot link along the line of the
strike. The dummy is ``devices.plants.impact_dummy`` (an effective arm mass on a
support, a Hunt-Crossley soft-tissue contact under the point). The JR3 (``jr3_bridge``,
node 0x20) sits in the dummy under the skin pad, its z axis along the strike: it
measures the contact force as +F_z (the pad's own mass neglected).

Coupling: the drive's load input (called at its PWM steps with the mover's position
and velocity; the drive holds it over the rest of a velocity-loop segment) advances
the dummy to that instant and returns the reaction -F on the link. The bridge's 8 kHz
head samples read the force as it was at their instants: from the dummy's sub-step
history when the drive has already run the cycle, else with the dummy advanced to
them and the link extrapolated from its last known state (micrometres over a PWM
period). The dummy only goes forward in time, so a stepped run is exact and
repeatable.

``[world]``: ``link_node``, ``jr3_node`` (0: the cell's first), ``surface_m`` (the
skin surface in the drive's coordinates), and the dummy's ``arm_mass_kg``,
``tissue_stiffness_n_m``, ``tissue_damping_ns_m2``, ``support_stiffness_n_m``
(defaults and their sources: ``devices.plants.impact_dummy``).

``truth()``: ``dummy.force_n`` (the true contact force), ``dummy.peak_force_n`` (the
largest since the arm last lay at rest), ``dummy.work_mj`` (integral F d(link) since the
start, on the dummy's 25 us sub-steps), ``dummy.compression_mm``,
``dummy.arm_mm`` (the arm's displacement from its rest), ``link.position_mm`` (the
mover, not the encoder) and ``link.velocity_mm_s``.
"""

from __future__ import annotations

import math

import numpy as np

from devices.bldc.drive import BldcDrive
from devices.jr3.bridge import Jr3Bridge
from devices.plants.impact_dummy import DEFAULTS, DummyParameters, ImpactDummy
from devices.plants.linear_motor import LinearMotorParameters
from hil.config import Param
from hil.worlds.base import DEVICE_NODE, World, device_at

_TRAVEL_M = LinearMotorParameters().travel_m


class ImpactStudyWorld(World):
    """``impact_study``: BLDC link + arm dummy + JR3 under the skin pad."""

    kind = "impact_study"
    PARAMS = {
        "link_node": DEVICE_NODE,
        "jr3_node": DEVICE_NODE,
        "surface_m": Param(
            float, 0.0, *_TRAVEL_M, unit="m", doc="skin surface in the link drive's coordinates"
        ),
        "arm_mass_kg": Param(
            float,
            DEFAULTS.arm_mass_kg,
            0.0,
            100.0,
            low_open=True,
            unit="kg",
            doc="effective arm mass at the struck point (fitted, impact_dummy)",
        ),
        "tissue_stiffness_n_m": Param(
            float, DEFAULTS.tissue_stiffness_n_m, 0.0, unit="N/m", doc="Hunt-Crossley k"
        ),
        "tissue_damping_ns_m2": Param(
            float, DEFAULTS.tissue_damping_ns_m2, 0.0, unit="N*s/m^2", doc="Hunt-Crossley lambda"
        ),
        "support_stiffness_n_m": Param(
            float,
            DEFAULTS.support_stiffness_n_m,
            0.0,
            unit="N/m",
            doc="pulls the arm back onto its rest",
        ),
    }
    NEEDS = (("bldc_drive", 1), ("jr3_bridge", 1))
    NODES = {"link_node": "bldc_drive", "jr3_node": "jr3_bridge"}

    def __init__(self, devices, params: dict, seed: int = 0):
        self.link = device_at(devices, BldcDrive, params["link_node"], "the impact_study world")
        self.bridge = device_at(devices, Jr3Bridge, params["jr3_node"], "the impact_study world")
        self.dummy = ImpactDummy(
            DummyParameters(
                arm_mass_kg=params["arm_mass_kg"],
                tissue_stiffness_n_m=params["tissue_stiffness_n_m"],
                tissue_damping_ns_m2=params["tissue_damping_ns_m2"],
                support_stiffness_n_m=params["support_stiffness_n_m"],
                surface_m=params["surface_m"],
            )
        )
        self.link.load = self._load
        self.bridge.wrench_source = self

    def _load(self, t_s: float, position_m: float, velocity_m_s: float) -> float:
        """The drive's load input: the dummy's reaction on the link at ``t_s``."""
        dummy = self.dummy
        if t_s >= dummy.t_s:
            return -dummy.advance(t_s, position_m, velocity_m_s)
        dummy.advance(t_s, position_m, velocity_m_s)  # carries the link's state to its time
        return -dummy.force_at(t_s)

    def __call__(self, t_s: float) -> tuple[float, ...]:
        """The wrench on the JR3 at ``t_s``: the contact force along its z axis, as it was
        at ``t_s`` (the dummy may be ahead: the drive has run the cycle first)."""
        dummy = self.dummy
        if t_s > dummy.t_s:  # the link extrapolated from its last known state
            ahead = dummy.link_m + dummy.link_m_s * (t_s - dummy.t_s)
            dummy.advance(t_s, ahead, dummy.link_m_s)
        return (0.0, 0.0, dummy.force_at(t_s), 0.0, 0.0, 0.0)

    def block(self, times_s) -> np.ndarray:
        """:meth:`__call__` at each of ``times_s`` in order (the JR3's samples of a cycle),
        the same bits and the same dummy afterwards: a sample ahead of a dummy at rest out
        of contact, with the extrapolated link still short of the skin, takes
        ``ImpactDummy.advance``'s quiet branch written out here (no sub-steps, one history
        entry, the force of ``contact_force``); any other sample goes through
        ``advance`` and ``force_at`` as one by one."""
        dummy = self.dummy
        surface = dummy.p.surface_m
        history = dummy.history
        contact_force = dummy.contact_force
        times = times_s if type(times_s) is list else np.asarray(times_s, dtype=float).tolist()
        quiet = self._quiet_run(times)
        values: list[float] = [0.0] * (6 * quiet)  # the rows, flat
        extend = values.extend
        for t_s in times[quiet:] if quiet else times:
            t0 = dummy.t_s
            if t_s > t0:
                x0, v = dummy.link_m, dummy.link_m_s
                ahead = x0 + v * (t_s - t0)
                if (
                    x0 != -math.inf
                    and dummy.arm_m == 0.0
                    and dummy.arm_m_s == 0.0
                    and dummy.compression_m <= 0.0
                    and x0 <= surface
                    and ahead <= surface
                ):  # advance(t_s, ahead, v), out of contact at rest: nothing moves
                    dummy.peak_force_n = 0.0
                    dummy.t_s, dummy.link_m = t_s, ahead
                    compression = dummy.compression_m = ahead - surface - dummy.arm_m
                    force = dummy.force_n = contact_force(compression, v - dummy.arm_m_s)
                    history.append((t_s, force))
                    extend((0.0, 0.0, force, 0.0, 0.0, 0.0))
                    continue
                dummy.advance(t_s, ahead, v)
            extend((0.0, 0.0, dummy.force_at(t_s), 0.0, 0.0, 0.0))
        return np.array(values).reshape(len(times), 6)

    def _quiet_run(self, times: list[float]) -> int:
        """The leading samples of ``times`` that take :meth:`block`'s quiet branch, taken
        at once; returns how many. A dummy at rest, out of contact, stays so while the
        extrapolated link is short of the skin: each sample only moves the link
        (``ahead``, from the previous one's, as one by one), with compression <= 0
        (``ahead - surface - 0.0``) and so the force 0.0; the dummy's state is set
        once, to the last sample's, and each sample's history entry is (t, 0.0)."""
        dummy = self.dummy
        x, v = dummy.link_m, dummy.link_m_s
        surface = dummy.p.surface_m
        if not (
            x != -math.inf
            and dummy.arm_m == 0.0
            and dummy.arm_m_s == 0.0
            and dummy.compression_m <= 0.0
            and x <= surface
        ):
            return 0
        t0 = dummy.t_s
        append = dummy.history.append
        k = 0
        for t_s in times:
            if not t_s > t0 or x == -math.inf:  # (a link at -inf goes through advance)
                break
            ahead = x + v * (t_s - t0)
            if ahead > surface:
                break
            append((t_s, 0.0))
            t0, x = t_s, ahead
            k += 1
        if k:
            dummy.peak_force_n = 0.0
            dummy.t_s, dummy.link_m = t0, x
            dummy.compression_m = x - surface - dummy.arm_m
            dummy.force_n = 0.0
        return k

    def step(self, now_us: int) -> None:
        pass  # the drive's PWM steps and the head's samples advance the dummy

    def truth(self, now_us: int) -> dict[str, float]:
        dummy, motor = self.dummy, self.link.motor
        return {
            "dummy.force_n": float(dummy.force_n),
            "dummy.peak_force_n": float(dummy.peak_force_n),
            "dummy.work_mj": float(dummy.work_j * 1e3),
            "dummy.compression_mm": float(max(dummy.compression_m, 0.0) * 1e3),
            "dummy.arm_mm": float(dummy.arm_m * 1e3),
            "link.position_mm": float(motor.position_m * 1e3),
            "link.velocity_mm_s": float(motor.velocity_m_s * 1e3),
        }
