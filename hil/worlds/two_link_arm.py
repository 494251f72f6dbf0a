"""The ``two_link_arm`` world: two joint drives on the 2R arm of issue 18.

Joint 1 (the shoulder, theta1 from the horizontal) is driven by ``joint1_node``,
joint 2 (the elbow, theta2 relative to link 1) by ``joint2_node`` (0: the cell's
first/second joint_drive by node ID; the defaults are nodes 8 and 9). The arm is
``devices.plants.two_link_arm.TwoLinkArm`` (fixed-order RK4 on <= 0.25 ms sub-steps)
with the payload ``payload_kg`` at the tip, starting at rest at
(``theta1_rad``, ``theta2_rad``); ``m_c1``, ``m_c2``, ``l_c1``, ``l_c2`` are the source's
link masses and centre-of-mass distances (5 kg, 0.5 m; the sensitivity re-simulation
varies them; a mass change scales the rod's inertia with it, as in the plant).

Coupling: each drive brings the arm up to the SYNC instant before it latches its
encoder (``ArmMechanics.advance_to``; the first drive of a SYNC integrates, the
second finds the arm there already), with both drives' torques held since the
previous change. The drives' holding brakes are interlocked: while either drive's
power stage is off, the whole arm is held still (a joint cannot be braked alone in
this model; the host enables both before the first SYNC of its loop). ``step``
only keeps the arm up to date in real time between SYNCs.

``truth()``: ``arm.theta_rad.0/1``, ``arm.omega_rad_s.0/1`` (the arm's real state,
not the encoders' counts) and ``arm.torque_nm.0/1`` (the torque each drive applies).
"""

from __future__ import annotations

from devices.joint_drive.drive import JointDrive, Mechanics
from devices.plants.two_link_arm import TwoLinkArm, TwoLinkArmParameters
from hil.config import Param
from hil.worlds.base import DEVICE_NODE, World, device_at


class ArmMechanics(Mechanics):
    """The arm behind both drives: integrates with the drives' applied torques."""

    def __init__(self, arm: TwoLinkArm, drives, now_us: int):
        self.arm = arm
        self.drives = drives
        self._us = now_us

    def advance_to(self, now_us: int) -> None:
        if now_us <= self._us:
            return
        dt = (now_us - self._us) * 1e-6
        self._us = now_us
        d1, d2 = self.drives
        # brake_engaged (not power_on or safety_hold) of both drives, read as attributes
        if not (d1.power_on and d2.power_on) or d1.safety_hold or d2.safety_hold:
            return  # held by the brakes
        # applied_torque_nm: an int per mille x rating x 1e-6, a finite float
        self.arm.advance(dt, d1.applied_torque_nm, d2.applied_torque_nm)

    def joint_state(self, joint: int) -> tuple[float, float]:
        return self.arm.theta[joint], self.arm.omega[joint]


class TwoLinkArmWorld(World):
    kind = "two_link_arm"
    PARAMS = {
        "joint1_node": DEVICE_NODE,
        "joint2_node": DEVICE_NODE,
        "payload_kg": Param(
            float,
            0.0,
            0.0,
            50.0,
            unit="kg",
            doc="point mass at the tip (the controller's nominal model assumes none)",
        ),
        "m_c1": Param(float, 5.0, 0.0, low_open=True, unit="kg", doc="link 1 mass"),
        "m_c2": Param(float, 5.0, 0.0, low_open=True, unit="kg", doc="link 2 mass"),
        "l_c1": Param(float, 0.5, 0.0, 1.0, unit="m", doc="joint 1 to link 1's centre of mass"),
        "l_c2": Param(float, 0.5, 0.0, 1.0, unit="m", doc="joint 2 to link 2's centre of mass"),
        "theta1_rad": Param(float, 0.0, unit="rad", doc="start angle of link 1 (horizontal: 0)"),
        "theta2_rad": Param(float, 0.0, unit="rad", doc="start angle of link 2, relative"),
    }
    NEEDS = (("joint_drive", 2),)
    NODES = {"joint1_node": "joint_drive", "joint2_node": "joint_drive"}

    def __init__(self, devices, params: dict, seed: int = 0):
        d1 = device_at(devices, JointDrive, params["joint1_node"], "two_link_arm (joint 1)", 0)
        d2 = device_at(devices, JointDrive, params["joint2_node"], "two_link_arm (joint 2)", 1)
        if d1 is d2:
            raise ValueError("two_link_arm: joint1_node and joint2_node name the same drive")
        self.payload_kg = params["payload_kg"]
        self.arm = TwoLinkArm(
            TwoLinkArmParameters(
                m_c1=params["m_c1"],
                m_c2=params["m_c2"],
                l_c1=params["l_c1"],
                l_c2=params["l_c2"],
                payload_kg=self.payload_kg,
            ),
            theta=(params["theta1_rad"], params["theta2_rad"]),
        )
        self.drives = (d1, d2)
        self.mechanics = ArmMechanics(self.arm, self.drives, d1.clock.now_us)
        d1.couple(self.mechanics, 0)
        d2.couple(self.mechanics, 1)

    def step(self, now_us: int) -> None:
        self.mechanics.advance_to(now_us)

    def truth(self, now_us: int) -> dict[str, float]:
        theta, omega = self.arm.theta, self.arm.omega
        d1, d2 = self.drives
        return {
            "arm.theta_rad.0": theta[0],
            "arm.theta_rad.1": theta[1],
            "arm.omega_rad_s.0": omega[0],
            "arm.omega_rad_s.1": omega[1],
            "arm.torque_nm.0": d1.applied_torque_nm,
            "arm.torque_nm.1": d2.applied_torque_nm,
        }
