"""One host-side force/torque interface for every wrench sensor, whatever its protocol.

A controller that needs a wrench takes a :class:`ForceTorqueSensor` and calls
``read()`` once per cycle, then uses ``reading``: the wrench [Fx, Fy, Fz (N),
Mx, My, Mz (N·m)] in the sensor frame, the time it belongs to (s, the host
loop's or the sensor's clock, as the source says) and whether it is valid.
The JR3 driver (``drivers.jr3``) provides it directly; the Nitta PD3 array
provides it through its redundancy estimator (``hil.host.force_torque``), so a
controller runs unchanged on either sensor (the ros2_control idea: a state
interface, not a device).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class WrenchReading:
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))
    t_s: float = 0.0
    valid: bool = False
    source: str = ""

    @property
    def force_n(self) -> np.ndarray:
        return self.wrench[:3]

    @property
    def moment_nm(self) -> np.ndarray:
        return self.wrench[3:]


@runtime_checkable
class ForceTorqueSensor(Protocol):
    """What a controller sees of a force/torque sensor."""

    def read(self) -> None:
        """Take this cycle's data (decode the frames received since the last call)."""

    @property
    def reading(self) -> WrenchReading:
        """The latest wrench, its time and validity."""
