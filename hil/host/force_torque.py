"""The Nitta PD3 array as a :class:`drivers.force_torque.ForceTorqueSensor`.

The array has no wrench of its own: nine channel forces become one through
the redundancy estimator that the ``ft_redundancy`` host program runs each
cycle. :class:`EstimatedWrench` exposes that estimate through the common
interface, valid once the array is calibrated and while the estimator is
sure which channels (if any) are faulty. A planar arrangement's
[F_x, F_y, M_θ] fills F_x, F_y and M_z.
"""

from __future__ import annotations

import numpy as np

from drivers.force_torque import WrenchReading


class EstimatedWrench:
    def __init__(self, program):
        self._program = program

    def read(self) -> None:
        """Nothing to do: the program read the DAQ and stepped the estimator this cycle."""

    @property
    def reading(self) -> WrenchReading:
        p = self._program
        if not p.estimates or np.isnan(p.estimates[-1]).any():
            return WrenchReading(source="pd3_array")
        wrench = np.asarray(p.estimates[-1], dtype=float)
        if p.planar:
            wrench = np.array([wrench[0], wrench[1], 0.0, 0.0, 0.0, wrench[2]])
        return WrenchReading(wrench.copy(), p.t[-1], not p.doubtful[-1], "pd3_array")
