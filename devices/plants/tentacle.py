"""Cable-driven tentacle arm (the source paper's 3 segments x 3 cables) as a plant.

Input: the REAL shaft angles of the cable motors [rad], shape (S, n)
(segment-major, motor index s*n + i).  Output: the load torque on each shaft
[N*m], plus the cable tensions, the real bends and the cable lengths.  The
plant only does statics; tip position and backbone shape are left to
`controllers.tentacle_kinematics` applied to `bends` (this module imports
nothing of the project, so the small linear cable map is implemented here).

Model (quasi-static, per update):
  * Spool: a positive shaft angle pays cable out, payout = spool_radius*angle.
  * Each segment is a constant-curvature arc with bend vector
    u_s = theta_s*(cos phi_s, sin phi_s); cable paths change length by
    path = G u, dl[s, i] = -r*theta*cos(phi - beta_i) (beta_i = 2*pi*i/n),
    summed over the proximal segments too if `coupled_routing` (same routing
    conventions as the controllers' kinematics).
  * Cable elongation e = path - payout; tension T = preload + k*e, or 0 if
    that is negative (a cable can't push: it goes slack).
  * Backbone: an elastic rod, bending moment = (EI/L)*u per segment, balanced
    by the cables crossing the segment (moment r*T towards each cable, i.e.
    -G^T T) and by a tip payload's weight.  The payload moment uses the
    straight-arm lever (mid-segment to tip) along `gravity_direction_xy`
    (base axis horizontal), a small-deflection approximation.
  Equilibrium is the minimum of the convex elastic energy; it is solved
  exactly with an active set over the taut cables.  With stiff cables
  (k*r^2 >> EI/L) the bends tend to the least-squares kinematic inverse of
  the payouts; the backbone stiffness makes the cables carry a tension that
  grows with the bend, so large bends load the motors.
  * Shaft load torque = T * spool_radius, >= 0, acting in the pay-out (+angle)
    direction.

Defaults: preload 30 N (0.3 N*m), EI/L = 2 N*m/rad, k = 1e5 N/m (real bends
about 3 % below the kinematic command).  Bends up to 60 deg per segment stay
at about 1.1 N*m or less, well under the 2 N*m pull-out torque; a bend beyond
about 120 deg (less at speed, where the pull-out torque is lower), or a
payload above about 0.7 kg on the straight horizontal arm, exceeds it.

Units: m, rad, N, N*m, kg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.plants._fixed_order import dot, inverse, matvec

GRAVITY_M_S2 = 9.81


def _same_zero_signs(angles: tuple[float, ...], other: tuple[float, ...]) -> bool:
    """Whether the zero angles have the other call's signs (``-0.0 == 0.0``, but the sign of
    a zero can reach a result's last bit)."""
    return all(math.copysign(1.0, a) == math.copysign(1.0, b) for a, b in zip(angles, other))


class _Equilibrium:
    """One solve: its input (angles, the active set it started from) and its results."""

    __slots__ = (
        "angles",
        "start_active",
        "active",
        "bend_vectors",
        "path_change_m",
        "payouts_m",
        "tensions_n",
        "torques_nm",
        "_bends_flat",
    )

    def __init__(self, angles, start_active, active, u, paths, payouts, tensions, torques):
        self.angles, self.start_active, self.active = angles, start_active, active
        self.bend_vectors, self.path_change_m, self.payouts_m = u, paths, payouts
        self.tensions_n, self.torques_nm = tensions, torques
        self._bends_flat: tuple[float, ...] | None = None

    def bends_flat(self) -> tuple[float, ...]:
        """(theta_0, phi_0, theta_1, ...), worked out once (libm per segment, not numpy's SIMD
        hypot/arctan2)."""
        if self._bends_flat is None:
            u = self.bend_vectors
            out = []
            for x, y in zip(u[0::2], u[1::2]):
                theta = math.hypot(x, y)
                phi = math.atan2(y, x) if theta > 1e-12 else 0.0
                out += (theta, math.pi if phi <= -math.pi else phi)
            self._bends_flat = tuple(out)
        return self._bends_flat


@dataclass(frozen=True)
class TentacleArmParameters:
    """Physical arm: geometry [m], cable stiffness [N/m] and preload [N],
    backbone bending stiffness EI per segment [N*m^2], tip payload [kg]."""

    segment_length_m: tuple[float, ...] = (0.25, 0.25, 0.25)
    cable_radius_m: float = 0.02
    n_cables: int = 3
    spool_radius_m: float = 0.01
    coupled_routing: bool = False
    cable_stiffness_n_per_m: float = 1.0e5
    cable_preload_n: float = 30.0
    bending_stiffness_nm2: tuple[float, ...] = (0.5, 0.5, 0.5)
    payload_kg: float = 0.0
    gravity_direction_xy: tuple[float, float] = (-1.0, 0.0)

    def __post_init__(self) -> None:
        if len(self.bending_stiffness_nm2) != len(self.segment_length_m):
            raise ValueError("one bending stiffness per segment")
        if min(self.segment_length_m) <= 0.0 or min(self.bending_stiffness_nm2) <= 0.0:
            raise ValueError("segment lengths and bending stiffnesses must be > 0")
        if self.n_cables < 3 or self.cable_stiffness_n_per_m <= 0.0 or self.cable_preload_n < 0.0:
            raise ValueError("need >= 3 cables, stiffness > 0, preload >= 0")


class TentaclePlant:
    """Quasi-static cable/backbone equilibrium of the arm (see module docstring)."""

    def __init__(self, params: TentacleArmParameters = TentacleArmParameters()) -> None:
        self.params = params
        n_seg, n_cab = len(params.segment_length_m), params.n_cables
        self._shape = (n_seg, n_cab)
        beta = 2.0 * np.pi * np.arange(n_cab) / n_cab
        directions = np.array([[math.cos(b), math.sin(b)] for b in beta.tolist()])  # libm
        matrix = np.zeros((n_seg, n_cab, n_seg, 2))
        for s in range(n_seg):
            first = 0 if params.coupled_routing else s
            matrix[s, :, first : s + 1, :] = -params.cable_radius_m * directions[:, None, :]
        self._path_matrix = matrix.reshape(n_seg * n_cab, n_seg * 2)
        self._backbone_stiffness = np.repeat(
            np.asarray(params.bending_stiffness_nm2) / np.asarray(params.segment_length_m), 2
        )
        lengths = np.asarray(params.segment_length_m)
        lever_m = lengths[::-1].cumsum()[::-1] - lengths / 2.0
        gravity = np.asarray(params.gravity_direction_xy, dtype=float)
        gravity = gravity / math.hypot(*gravity.tolist())
        weight_n = params.payload_kg * GRAVITY_M_S2
        self._payload_moment = (weight_n * lever_m[:, None] * gravity[None, :]).ravel()
        # per cycle in a fixed order (no BLAS, no LAPACK: the same equilibrium on every CPU)
        self._path_rows = self._path_matrix.tolist()
        self._paths = matvec(self._path_matrix)
        self._affine_by_active_set: dict[tuple[bool, ...], tuple] = {}
        # the last equilibrium and the one before it (none yet: an input no solve has)
        all_taut = (True,) * (n_seg * n_cab)
        self._last = _Equilibrium((), all_taut, all_taut, [], [], [], [], ())
        self._before: _Equilibrium | None = None
        self.solve([0.0] * (n_seg * n_cab))

    def _affine(self, active: tuple[bool, ...]) -> tuple:
        """The equilibrium of one set of taut cables as ``u = offset + gain(payout)``
        (cached per set). Taut cables: K_b u = -G_a^T (preload + k (G_a u - payout_a)) + M,
        so u = K^-1 (M - preload G_a^T 1) + k K^-1 G_a^T payout_a, K = K_b + k G_a^T G_a;
        worked out in a fixed order (a set first taut mid-run must not get CPU-dependent bits)."""
        affine = self._affine_by_active_set.get(active)
        if affine is None:
            p, k = self.params, self.params.cable_stiffness_n_per_m
            rows = [row for row, taut in zip(self._path_rows, active) if taut]
            columns = (
                [list(column) for column in zip(*rows)]
                if rows
                else [[] for _ in self._backbone_stiffness]
            )
            stiffness = [
                [(kb if i == j else 0.0) + k * dot(ci, cj) for j, cj in enumerate(columns)]
                for i, (kb, ci) in enumerate(zip(self._backbone_stiffness.tolist(), columns))
            ]
            compliance = inverse(stiffness)
            rhs = [
                m - p.cable_preload_n * dot(column, [1.0] * len(column))
                for m, column in zip(self._payload_moment.tolist(), columns)
            ]
            offset = tuple(dot(c_row, rhs) for c_row in compliance)
            gain = [
                [k * dot(c_row, row) if taut else 0.0 for row, taut in zip(self._path_rows, active)]
                for c_row in compliance
            ]
            affine = self._affine_by_active_set[active] = (offset, matvec(gain))
        return affine

    def update(self, shaft_angles_rad: np.ndarray) -> np.ndarray:
        """Equilibrium for the real shaft angles [rad], shape (S, n) or flat;
        returns the shaft load torques [N*m], shape (S, n)."""
        angles = np.asarray(shaft_angles_rad, dtype=float).reshape(-1).tolist()
        return np.reshape(self.solve(angles), self._shape)

    def solve(self, shaft_angles_rad: list[float]) -> tuple[float, ...]:
        """:meth:`update` for per-cycle callers: the real shaft angles [rad] as plain floats in
        motor order (s*n + i) in, the shaft load torques [N*m] in the same order out. Plain
        Python floats, no arrays (a handful of values: numpy's per-call cost would dominate);
        the same bits as numpy's elementwise arithmetic.

        Angles equal to the last call's (the motors at rest) return the last equilibrium
        without solving again, and so do angles equal to the call's before it, when that
        solve started from the active set the last one ended in: at rest the motors' load
        angle and the cables' tension settle into a loop of two equilibria a bit apart
        (each solve's torques lean the rotors by a last bit, which flips the next), and a
        solve is a function of its angles and its starting active set."""
        angles = tuple(shaft_angles_rad)
        last = self._last
        if angles == last.angles and (0.0 not in angles or _same_zero_signs(angles, last.angles)):
            return last.torques_nm
        before = self._before
        if (
            before is not None
            and angles == before.angles
            and before.start_active == last.active
            and (0.0 not in angles or _same_zero_signs(angles, before.angles))
        ):
            self._last, self._before = before, last
            return before.torques_nm
        p = self.params
        spool = p.spool_radius_m
        payouts = [spool * angle for angle in angles]
        preload, k = p.cable_preload_n, p.cable_stiffness_n_per_m
        start = active = last.active
        for _ in range(4 * len(active)):
            offset, gain = self._affine(active)
            u = [o + v for o, v in zip(offset, gain(payouts))]
            paths = self._paths(u)
            # what each cable would pull if it were taut (elongation * stiffness + preload)
            pulls = [preload + k * (path - out) for path, out in zip(paths, payouts)]
            taut = tuple([pull > 0.0 for pull in pulls])
            if taut == active:
                break
            active = taut
        else:
            raise RuntimeError("cable active set did not converge")
        tensions = [pull if pull > 0.0 else 0.0 for pull in pulls]  # = taut
        torques = tuple([tension * spool for tension in tensions])
        self._before = last
        self._last = _Equilibrium(angles, start, active, u, paths, payouts, tensions, torques)
        return torques

    def _grid(self, values) -> np.ndarray:
        return np.array(values, dtype=float).reshape(self._shape)

    @property
    def load_torques_nm(self) -> np.ndarray:
        """Torque of each cable on its shaft [N*m], shape (S, n), >= 0, in the +angle (pay-out)
        direction."""
        return self._grid(self._last.torques_nm)

    @property
    def load_torques_flat(self) -> tuple[float, ...]:
        """:attr:`load_torques_nm` as plain floats in motor order (for per-cycle callers)."""
        return self._last.torques_nm

    @property
    def cable_tensions_n(self) -> np.ndarray:
        """Cable tensions [N], shape (S, n), 0 for slack cables."""
        return self._grid(self._last.tensions_n)

    @property
    def cable_payout_m(self) -> np.ndarray:
        """Cable paid out by each spool [m] (= spool_radius * real shaft angle), shape (S, n)."""
        return self._grid(self._last.payouts_m)

    @property
    def cable_path_change_m(self) -> np.ndarray:
        """Geometric length change of each cable path for the real shape [m], shape (S, n)."""
        return self._grid(self._last.path_change_m)

    @property
    def bends(self) -> np.ndarray:
        """Real bends (theta >= 0, phi in (-pi, pi]; phi = 0 below 1e-12 rad) [rad], shape (S,
        2)."""
        return np.array(self.bends_flat).reshape(-1, 2)

    @property
    def bends_flat(self) -> tuple[float, ...]:
        """:attr:`bends` as plain floats (theta_0, phi_0, theta_1, ...), for per-cycle callers;
        worked out once per equilibrium."""
        return self._last.bends_flat()
