"""Stiffness compensation from a load experiment (issue 17).

The robot arm yields to the process force: the tool deflects perpendicular
to the feed by f_n / k(z), k varying over the workspace. A load experiment
applies known forces at grid points z_i along the path (noisy force readings
from the JR3, deflections read by a measurement arm) and gives the compliance
at each point by least squares through the origin,

    c_i = sum_j f_ij d_ij / sum_j f_ij^2      (mm/N; k_i = 1 / c_i),

which :class:`StiffnessMap` interpolates over z with a cubic spline
(``scipy.interpolate.CubicSpline``, not-a-knot ends; compliance, not stiffness,
is interpolated because the deflection is linear in it). During machining the
perpendicular position reference is offset by ``-f_n c(z)`` (:meth:`offset_mm`),
with f_n the measured normal force: the tool is placed where the arm's yield
brings it back onto the path. What stays is what the map cannot know:
the noise of the experiment, the interpolation error between grid points, the
robot's oscillation under load. Units: mm, N, mm/N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline


def compliance_at_points(forces_n, deflections_mm) -> np.ndarray:
    """Per grid point (rows), least-squares compliance through the origin."""
    f = np.asarray(forces_n, dtype=float)
    d = np.asarray(deflections_mm, dtype=float)
    if f.shape != d.shape or f.ndim != 2:
        raise ValueError(
            f"forces and deflections must be (points, loads), got {f.shape}, {d.shape}"
        )
    return np.sum(f * d, axis=1) / np.sum(f * f, axis=1)


@dataclass
class StiffnessMap:
    z_mm: np.ndarray
    compliance_mm_per_n: np.ndarray

    def __post_init__(self):
        self.z_mm = np.asarray(self.z_mm, dtype=float)
        self.compliance_mm_per_n = np.asarray(self.compliance_mm_per_n, dtype=float)
        if len(self.z_mm) < 4 or np.any(np.diff(self.z_mm) <= 0):
            raise ValueError("need at least 4 grid points with increasing z")
        self._spline = CubicSpline(self.z_mm, self.compliance_mm_per_n, bc_type="not-a-knot")

    @classmethod
    def from_experiment(cls, z_mm, forces_n, deflections_mm) -> "StiffnessMap":
        return cls(z_mm, compliance_at_points(forces_n, deflections_mm))

    def compliance(self, z_mm):
        return self._spline(z_mm)

    def stiffness(self, z_mm):
        return 1.0 / self._spline(z_mm)

    def offset_mm(self, normal_force_n, z_mm):
        """The perpendicular reference offset -f_n / k(z)."""
        return -np.asarray(normal_force_n) * self._spline(z_mm)
