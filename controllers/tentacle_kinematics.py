"""Constant-curvature kinematics of a cable-driven continuum (tentacle) arm.

Model of the source paper's simulator: N segments (default 3), each a circular
arc of constant length L; a segment's shape is its bend angle theta (the arc's
total turning angle, rad, >= 0) and its bending-plane direction phi (rad,
measured about the base z axis from +x).  Each segment is bent by n cables
(default 3) at angles beta_i = 2*pi*i/n around the backbone, at radius r.

Frames: base at the origin, undeformed backbone along +z.  A segment with
phi = 0 bends towards +x, i.e. in the X-Z plane.  The paper works in a plane
whose O-X axis is the undeformed arm axis; here that is z, and the paper's
lateral axis is x (see `planar_chord_points`).

Cable routing (`TentacleGeometry.coupled_routing`):
  * False (default, decoupled): the cables of segment s are anchored at the
    end of segment s and pass through the proximal segments along their
    neutral axis (in sheaths), so they change length with the bending of
    segment s only:  dl[s, i] = -r * theta_s * cos(phi_s - beta_i).
  * True (coupled): the cables of segment s run parallel to the backbone at
    radius r through every proximal segment j < s too, at the same angle
    beta_i, so  dl[s, i] = -r * sum_{j<=s} theta_j * cos(phi_j - beta_i).
Both maps are linear in the bend vectors u_s = theta_s * (cos phi_s, sin phi_s);
`cable_displacement_matrix_m` returns that linear map.

Sign conventions: dl > 0 lengthens the cable path (cable paid out by the
spool), dl < 0 shortens it (cable pulled in); a cable pulled in bends the
segment towards that cable.  Motor: positive shaft angle pays cable out,
dl = spool_radius * angle, steps = angle / (2*pi) * steps_per_rev.

Units: metres, radians, motor steps (pulses).  Only numpy is used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers._fixed_order import dot


@dataclass(frozen=True)
class TentacleGeometry:
    """Arm geometry: segment arc lengths [m], cable radius [m], cables per
    segment, spool radius [m], cable routing (see module docstring)."""

    segment_length_m: tuple[float, ...] = (0.25, 0.25, 0.25)
    cable_radius_m: float = 0.02
    n_cables: int = 3
    spool_radius_m: float = 0.01
    coupled_routing: bool = False

    def __post_init__(self) -> None:
        lengths = tuple(float(length) for length in self.segment_length_m)
        object.__setattr__(self, "segment_length_m", lengths)
        if not lengths or min(lengths) <= 0.0:
            raise ValueError("need at least one segment, all lengths > 0")
        if self.cable_radius_m <= 0.0 or self.spool_radius_m <= 0.0:
            raise ValueError("cable and spool radius must be > 0")
        if self.n_cables < 3:
            raise ValueError("need >= 3 cables per segment to bend in any plane")

    @property
    def n_segments(self) -> int:
        return len(self.segment_length_m)

    @property
    def cable_angles_rad(self) -> np.ndarray:
        """beta_i = 2*pi*i/n_cables, shape (n_cables,)."""
        return 2.0 * np.pi * np.arange(self.n_cables) / self.n_cables


def cable_displacement_matrix_m(geometry: TentacleGeometry) -> np.ndarray:
    """Linear map G [m/rad], shape (S*n, 2*S): dl.ravel() = G @ u.ravel(),
    u[s] = theta_s * (cos phi_s, sin phi_s), rows segment-major."""
    n_seg, n_cab = geometry.n_segments, geometry.n_cables
    beta = geometry.cable_angles_rad
    directions = np.array([[math.cos(b), math.sin(b)] for b in beta.tolist()])  # (n, 2), libm
    matrix = np.zeros((n_seg, n_cab, n_seg, 2))
    for s in range(n_seg):
        first = 0 if geometry.coupled_routing else s
        matrix[s, :, first : s + 1, :] = -geometry.cable_radius_m * directions[:, None, :]
    return matrix.reshape(n_seg * n_cab, n_seg * 2)


def bend_vectors(bends: np.ndarray) -> np.ndarray:
    """(theta, phi) per segment, shape (S, 2) -> u = theta*(cos phi, sin phi)."""
    rows = np.asarray(bends, dtype=float).reshape(-1, 2).tolist()
    return np.array([[t * math.cos(p), t * math.sin(p)] for t, p in rows]).reshape(-1, 2)


STRAIGHT_BEND_RAD = 1e-12
"""Bends below this are numerically straight: their phi is reported as 0."""


def bends_from_vectors(vectors: np.ndarray) -> np.ndarray:
    """Inverse of `bend_vectors`: theta >= 0, phi in (-pi, pi] (0 when straight)."""
    out = []
    for x, y in np.asarray(vectors, dtype=float).reshape(-1, 2).tolist():  # libm per segment
        theta = math.hypot(x, y)
        phi = math.atan2(y, x) if theta > STRAIGHT_BEND_RAD else 0.0
        out.append((theta, math.pi if phi <= -math.pi else phi))
    return np.array(out).reshape(-1, 2)


def cable_displacements_m(geometry: TentacleGeometry, bends: np.ndarray) -> np.ndarray:
    """Cable path length changes [m], shape (S, n), for bends (theta, phi) shape (S, 2)."""
    u = bend_vectors(bends).ravel().tolist()
    dl = [dot(row, u) for row in cable_displacement_matrix_m(geometry).tolist()]  # no BLAS
    return np.array(dl).reshape(geometry.n_segments, geometry.n_cables)


def bends_from_cable_displacements(geometry: TentacleGeometry, dl: np.ndarray) -> np.ndarray:
    """Least-squares bends (theta >= 0, phi in (-pi, pi]), shape (S, 2), from
    cable length changes [m] shape (S, n).  The common-mode part of dl (equal
    change of all cables of a segment: stretch or slack) is not a shape and is
    discarded by the fit."""
    dl = np.asarray(dl, dtype=float).reshape(-1)
    u, *_ = np.linalg.lstsq(cable_displacement_matrix_m(geometry), dl, rcond=None)
    return bends_from_vectors(u.reshape(geometry.n_segments, 2))


def _sinc(x: float) -> float:
    """numpy's sinc on one float, through libm."""
    y = math.pi * (x if x != 0.0 else 1.0e-20)
    return math.sin(y) / y


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b for 4x4 transforms, summed in a fixed order (no BLAS)."""
    columns = b.T.tolist()
    return np.array([[dot(row, column) for column in columns] for row in a.tolist()])


def _arc_transform(length_m: float, theta: float, phi: float) -> np.ndarray:
    """4x4 transform from the base to the end of one constant-curvature arc."""
    theta, phi = float(theta), float(phi)
    c_phi, s_phi = math.cos(phi), math.sin(phi)
    c_th, s_th = math.cos(theta), math.sin(theta)
    # (1 - cos t)/t and sin t/t, both regular at t = 0 (sinc(x) = sin(pi x)/(pi x))
    lateral = length_m * math.sin(theta / 2.0) * _sinc(theta / (2.0 * math.pi))
    axial = length_m * _sinc(theta / math.pi)
    v = c_th - 1.0
    transform = np.eye(4)
    transform[:3, :3] = [
        [1.0 + c_phi * c_phi * v, c_phi * s_phi * v, c_phi * s_th],
        [c_phi * s_phi * v, 1.0 + s_phi * s_phi * v, s_phi * s_th],
        [-c_phi * s_th, -s_phi * s_th, c_th],
    ]
    transform[:3, 3] = [c_phi * lateral, s_phi * lateral, axial]
    return transform


def segment_frames(geometry: TentacleGeometry, bends: np.ndarray) -> np.ndarray:
    """Frames at the base and at each segment end, shape (S+1, 4, 4); [-1] is the tip."""
    bends = np.asarray(bends, dtype=float)
    frames = np.empty((geometry.n_segments + 1, 4, 4))
    frames[0] = np.eye(4)
    for s, length in enumerate(geometry.segment_length_m):
        frames[s + 1] = _compose(frames[s], _arc_transform(length, bends[s, 0], bends[s, 1]))
    return frames


def tip_pose(geometry: TentacleGeometry, bends: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform of the tip in the base frame [m]."""
    return segment_frames(geometry, bends)[-1]


def backbone_points(geometry: TentacleGeometry, bends: np.ndarray, n: int = 20) -> np.ndarray:
    """Backbone points [m], shape (S*n + 1, 3): the base, then n equally spaced
    points along each segment (the last of each is the segment end)."""
    bends = np.asarray(bends, dtype=float)
    frames = segment_frames(geometry, bends)
    points = [np.zeros(3)]
    for s, length in enumerate(geometry.segment_length_m):
        theta, phi = bends[s]
        for fraction in np.arange(1, n + 1) / n:
            local = _arc_transform(length * fraction, theta * fraction, phi)
            points.append(_compose(frames[s], local)[:3, 3])
    return np.array(points)


def planar_bends(signed_bend_rad: np.ndarray) -> np.ndarray:
    """Planar (X-Z plane) signed bend angles, shape (S,) -> bends (theta, phi):
    positive bends towards +x (phi = 0), negative towards -x (phi = pi)."""
    signed = np.asarray(signed_bend_rad, dtype=float)
    return np.stack([np.abs(signed), np.where(signed < 0.0, np.pi, 0.0)], axis=1)


def planar_chord_points(geometry: TentacleGeometry, signed_bend_rad: np.ndarray) -> np.ndarray:
    """The paper's planar rule: joint points, shape (S+1, 2), as (X, Y) in the
    paper's plane (X = undeformed arm axis = 3D z, Y = 3D x).  Segment k is a
    chord of length 2 L sin(theta_k/2)/theta_k (-> L as theta -> 0) at angle
    sum_{j<k} theta_j + theta_k/2 to the O-X axis (signed bend angles)."""
    signed = np.asarray(signed_bend_rad, dtype=float)
    lengths = np.asarray(geometry.segment_length_m)
    chord_angle = np.cumsum(signed) - signed / 2.0
    chord_length = lengths * np.sinc(signed / (2.0 * np.pi))
    steps = np.stack(
        [chord_length * np.cos(chord_angle), chord_length * np.sin(chord_angle)], axis=1
    )
    return np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])


def cable_steps(geometry: TentacleGeometry, dl: np.ndarray, steps_per_rev: float) -> np.ndarray:
    """Motor steps (float; round to issue pulses) for cable length changes dl [m]:
    angle = dl / spool_radius, steps = angle / (2*pi) * steps_per_rev."""
    angle_rad = np.asarray(dl, dtype=float) / geometry.spool_radius_m
    return angle_rad / (2.0 * np.pi) * np.asarray(steps_per_rev, dtype=float)


def cable_displacement_from_steps(
    geometry: TentacleGeometry, steps: np.ndarray, steps_per_rev: float
) -> np.ndarray:
    """Cable length changes [m] for motor positions in steps (inverse of `cable_steps`)."""
    angle_rad = (
        np.asarray(steps, dtype=float) / np.asarray(steps_per_rev, dtype=float) * 2.0 * np.pi
    )
    return geometry.spool_radius_m * angle_rad
