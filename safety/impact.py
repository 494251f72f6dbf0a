"""Force and energy-density limits for human-robot impacts.

Source: the impact study accompanying the safety monitoring system.  Two criteria:

- head-impact force for interaction levels L1/L2: 130 N is the "no pain" limit,
  660 N the "no injury" limit;
- impact energy density  e_A = (1/A) * integral F ds, taken over the impact from
  first contact to the point of deepest penetration, with A the end-effector
  contact area; above 2.52 J/cm^2 tissue injury is expected.

The study measured e_A for a point end-effector (A = 0.04 cm^2) at five robot
decelerations and six stop-point depths; the table is kept here
(``ENERGY_DENSITY_TABLE_J_CM2``) so that the check can be replayed against it.

Units: newtons, metres (displacement), cm^2 (area), J/cm^2 (energy density),
mm and mm/s^2 in the table axes.  numpy only.
"""

from __future__ import annotations

import numpy as np

NO_PAIN_FORCE_N = 130.0
NO_INJURY_FORCE_N = 660.0
INJURY_ENERGY_DENSITY_J_CM2 = 2.52
POINT_END_EFFECTOR_AREA_CM2 = 0.04

#: table columns: robot deceleration
DECELERATIONS_MM_S2 = (1000.0, 2000.0, 3000.0, 4000.0, 5000.0)
#: table rows: stop-point depth
STOP_DEPTHS_MM = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
#: measured e_A, rows = depth, columns = deceleration (point end-effector)
ENERGY_DENSITY_TABLE_J_CM2 = np.array(
    [
        [0.18, 0.18, 0.27, 0.25, 0.47],
        [0.27, 0.42, 0.49, 0.72, 1.25],
        [0.57, 0.66, 1.42, 1.35, 1.63],
        [0.41, 0.93, 1.32, 1.84, 2.59],
        [0.56, 1.37, 1.69, 2.04, 3.05],
        [0.67, 1.60, 2.00, 3.25, 3.80],
    ]
)


def energy_density_j_cm2(force_n, displacement_m, area_cm2: float) -> float:
    """e_A = (trapezoidal integral of F over s) / A, from contact to deepest penetration.

    Samples after the deepest penetration (the rebound) are ignored: the energy
    the tissue absorbs is the work done while it is being compressed.
    """
    force = np.asarray(force_n, dtype=float)
    s = np.asarray(displacement_m, dtype=float)
    if force.shape != s.shape or force.ndim != 1 or force.size < 2:
        raise ValueError("force and displacement must be 1-D of equal length >= 2")
    if area_cm2 <= 0.0:
        raise ValueError("contact area must be positive")
    deepest = int(np.argmax(s))
    f, x = force[: deepest + 1], s[: deepest + 1]
    work_j = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(x))) if deepest else 0.0
    return work_j / float(area_cm2)


def injury_check(e_a_j_cm2) -> bool | np.ndarray:
    """True where the energy density exceeds the tissue-injury threshold (2.52 J/cm^2)."""
    result = np.asarray(e_a_j_cm2, dtype=float) > INJURY_ENERGY_DENSITY_J_CM2
    return bool(result) if result.ndim == 0 else result


def head_force_check(force_n: float) -> str:
    """Classify a head-impact force for L1/L2: 'ok', 'pain' (> 130 N) or 'injury' (> 660 N)."""
    if force_n > NO_INJURY_FORCE_N:
        return "injury"
    if force_n > NO_PAIN_FORCE_N:
        return "pain"
    return "ok"
