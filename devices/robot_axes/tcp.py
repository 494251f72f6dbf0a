"""The robot's tool-centre-point axis pair as its controller moves it (issue 17).

:class:`TcpAxes` is what the robot firmware drives and what a world couples to: the
feed axis is :class:`devices.plants.robot_feed_axis.RobotFeedAxis` (G_v, exact ZOH)
stepped in fixed sub-steps of :data:`SUB_US` = 125 us (the JR3's 8 kHz sample
period, so a world can give the sensor the force at each of its sample instants);
the perpendicular axis follows its position command (the robot's position loop,
far stiffer than the process; its compliance is the world's).

:meth:`advance_to` integrates whole sub-steps up to a time with the reference held
(a partial sub-step waits for the next call); listeners (``on_substep``) see each
sub-step's start time, length and mean feed velocity, so a process coupled to the
tool is exact for the feed position. Whoever changes an input (the firmware at a
SYNC, a world before it reads) first advances to the present: the old reference
held until then.

Units: mm, mm/s, s; times in us.
"""

from __future__ import annotations

from typing import Callable

from devices.plants.robot_feed_axis import RobotFeedAxis

SUB_US = 125
SubstepListener = Callable[[int, float, float], None]  # (t_us start, h_s, mean v mm/s)


class TcpAxes:
    def __init__(self, t_us: int = 0, feed_mm: float = 0.0, normal_mm: float = 0.0):
        self.feed = RobotFeedAxis(step_s=SUB_US * 1e-6, position_mm=feed_mm)
        self.t_us = int(t_us)
        self.reference_mm_s = 0.0  # feed velocity reference v_r, held per sub-step
        #: the reference ramps towards 0 at this rate (mm/s^2; None: no ramp)
        self.ramp_mm_s2: float | None = None
        self.normal_mm = float(normal_mm)  # the perpendicular axis's position (commanded)
        self.on_substep: list[SubstepListener] = []

    @property
    def velocity_mm_s(self) -> float:
        return self.feed.velocity_mm_s

    @property
    def feed_mm(self) -> float:
        return self.feed.position_mm

    def advance_to(self, t_us: int) -> None:
        h = SUB_US * 1e-6
        step = self.feed.step
        while self.t_us + SUB_US <= t_us:
            ramp = self.ramp_mm_s2
            if ramp is not None:
                r = self.reference_mm_s
                dv = ramp * h
                self.reference_mm_s = 0.0 if abs(r) <= dv else (r - dv if r > 0 else r + dv)
            mean_v = step(self.reference_mm_s)
            for listener in self.on_substep:
                listener(self.t_us, h, mean_v)
            self.t_us += SUB_US
