"""The shell-shaped rigid end-effector on three compliant point contacts, and the planar model.

Source: the fault-tolerant 6-axis force/torque sensing system.  A rigid shell
rests on three small contact areas (point contacts, no moment transmitted),
each on a 3-axis force sensor (9 channels).  The external wrench
Gamma = [F^e; M^e] acts at the load point P^o (M^e about P^o); the support
forces F_i^s (sensor on body) balance it.  Nine unknowns, six equations: the
split is statically indeterminate, so on the real rig T^inv had to be
calibrated after fixing the end-effector.  Here the split is set by contact
compliance, which makes the device's true T^inv differ from the textbook
pseudo-inverse of the rigid-body contact matrix.

`ShellEndEffector` (quasi-static, sensor frame = world frame of the sensors):

  * body displacement d = [delta; theta] (translation of P^o, small rotation);
    contact i (lever r_i = P_i - P^o) moves u_i = delta + theta x r_i = A_i d,
    A_i = [I, -[r_i]x]; each contact is a 3-D spring K_i = diag(k_i) (per
    axis, anisotropic, unequal per contact), bilateral (the end-effector is
    fixed to the sensors, so it does not lift off).
  * force of the body ON sensor i (what channel 3i..3i+2 measures):
    f_i = K_i A_i d + p_i, p_i the mounting preload; F_i^s = -f_i.
  * A_i^T f = [f; r_i x f] is the wrench at P^o of a force f at P_i, and
    T = [A_1^T A_2^T A_3^T] (6x9) is the rigid-body contact matrix: Gamma = T f.
    Equilibrium of the body, with the load part f - p:
        K_total d = Gamma,  K_total = sum A_i^T K_i A_i,
    so f - p = T_inv_true Gamma, T_inv_true = [K_i A_i]_i K_total^-1 (9x6) and
    T T_inv_true = I.  With equal isotropic springs T_inv_true = pinv(T).  The
    indeterminacy is in-plane only: once the in-plane forces are known, the
    three z forces follow from F_z, M_x, M_y, so the z rows (and the z
    stiffnesses' influence on them) are the same in both; the three
    self-stress states are in-plane.  With the default in-plane stiffnesses
    (+-20 % apart) the true split of F_y is 1/3, 0.30, 0.37 instead of equal
    thirds, the significant entries differ by up to 13 %, and F_x leaks into
    the y channels (2 %) where pinv(T) has zeros.
  * sensor frames: with ``sensor_incline_rad`` > 0 each sensor sits on the
    shell's inclined inner surface, its z axis along the inward normal
    (`sensor_frame`), and its channels measure the contact force in its own
    axes: A_i above is then R_i^T [I, -[r_i]x], K_i is per sensor axis and
    the preload is in sensor axes. Inclined sensors mix the in-plane and
    normal directions, so every channel takes part in the redundancy (with
    incline 0 the three vertical channels are fixed by F_z, M_x, M_y alone and
    a fault on one of them is invisible to any residual). The residual space
    of three point contacts is the three edge-compression states, all in the
    contacts' plane, so only a channel's in-plane direction matters: two
    channels of one sensor whose axes project onto the same in-plane line
    (y and z when x is tangential) cannot be told apart; ``sensor_twist_rad``
    turns each sensor on its seat so its three axes project onto three
    different lines.
  * moments use the right-hand rule, M = r x F.  The source writes the moment
    balance M^e + sum F_i^s x (P_i - P^o) = 0 (the opposite cross-product
    order); here it reads M^e + sum (P_i - P^o) x F_i^s = 0 with M^e the
    physical moment about P^o.
  * preload: p (per contact per axis) is the force on the sensors at mounting
    with no load.  Its resultant Gamma^c = T p (the default: a clamp pressing
    the shell down, 1 N per contact, mostly z) is carried by the fixing
    (a constant external wrench on the body); a self-equilibrated part
    (T p = 0, see `misfit_preload_n`: feet not quite at the sensors' spacing)
    is internal stress.  Full balance:
        F^e + F^g + F^c + sum F_i^s = 0,
        M^e + M^g + M^c + sum (P_i - P^o) x F_i^s = 0,
    with Gamma^c = 0 for a self-equilibrated preload.  p is a constant offset
    of the readings, which the DAQ's autozero removes.
  * gravity: the shell's own weight at its centre of mass (and an attached
    mass at P^o), with the sensor frame tilted by gravity_tilt_rad about its x
    axis: g_sensor = R_x(tilt)^T (0, 0, -9.81) = (0, -g sin, -g cos).

`PlanarEndEffector`: the source's planar simulation, a disc (radius 0.12 m,
0.2 kg, I = m R^2 / 2 of a uniform disc) on three 2-axis sensors at 120 deg
around its rim, each contact a spring (900 N/m) and damper (10 N*s/m) per
axis, no moment.  State [x, y, theta, vx, vy, omega] of the centre; the wrench
(F_x, F_y, M) acts at the centre.  Small rotations (lever arms stay the
undeformed rim points: theta ~ 1e-3 rad for N-level loads), so the model is
linear and `step` is the exact zero-order-hold solution (matrix exponential
per distinct dt, cached).  In-plane translational stiffness 3*900 = 2700 N/m
in every direction (the symmetric contacts decouple translation from
rotation), rotational stiffness 3*900*R^2 = 38.9 N*m/rad: undamped 18.5 Hz
translation and 26.1 Hz rotation; damping ratios 0.65 and 0.91.

Units: m, rad, N, N*m, N/m, N*s/m, kg, s.  Only numpy/scipy/stdlib are imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from devices.plants._fixed_order import matvec

GRAVITY_M_S2 = 9.81


def _row_sums(matrix, names: list[str]) -> list[str]:
    """Each row of ``matrix`` as the expression ``matvec`` compiles for it: ``a * x`` terms of
    the non-zero entries (repr: exact), summed left to right; ``0.0`` for a row of zeros."""
    return [
        " + ".join(f"{float(a)!r} * {x}" for a, x in zip(row, names) if float(a) != 0.0) or "0.0"
        for row in np.asarray(matrix, dtype=float).tolist()
    ]


def affine_step(phi, gamma):
    """``x' = Phi x + Gamma u`` in one compiled function of (x, u) returning a list: row i is
    ``(Phi_i x) + (Gamma_i u)``, each product the expression of ``matvec`` (the same terms in
    the same order), so the result is, bit for bit, ``[a + b for a, b in zip(matvec(Phi)(x),
    matvec(Gamma)(u))]`` (``ReferencePlanarEndEffector.step``) without the two tuples."""
    phi, gamma = np.asarray(phi, dtype=float), np.asarray(gamma, dtype=float)
    if phi.ndim != 2 or gamma.ndim != 2 or phi.shape[0] != gamma.shape[0]:
        raise ValueError("affine_step needs Phi (n x n) and Gamma (n x m) with n rows each")
    if not (np.isfinite(phi).all() and np.isfinite(gamma).all()):
        raise ValueError("affine_step needs finite entries")
    xs = [f"x{j}" for j in range(phi.shape[1])]
    us = [f"u{j}" for j in range(gamma.shape[1])]
    rows = [f"({a}) + ({b})" for a, b in zip(_row_sums(phi, xs), _row_sums(gamma, us))]
    source = (
        f"def step(x, u):\n    {', '.join(xs)}, = x\n    {', '.join(us)}, = u\n"
        f"    return [{', '.join(rows)}]\n"
    )
    scope: dict = {}
    exec(compile(source, "<fixed-order affine step>", "exec"), scope)
    return scope["step"]


def _skew(v) -> np.ndarray:
    """[v]x: the matrix with [v]x w = v x w."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rim_points_m(radius_m: float, n: int = 3, z_m: float = 0.0, start_rad: float = 0.0):
    """n points on a circle of radius_m at height z_m, 360/n deg apart from start_rad."""
    return tuple(
        (
            radius_m * math.cos(start_rad + 2.0 * math.pi * i / n),
            radius_m * math.sin(start_rad + 2.0 * math.pi * i / n),
            z_m,
        )
        for i in range(n)
    )


def misfit_preload_n(contact_points_m, edge_push_n) -> np.ndarray:
    """Self-equilibrated preload (3x3) of feet slightly too far apart (push > 0) or too close.

    edge_push_n[e] is the force pushing the two sensors of edge e = (0,1), (1,2),
    (2,0) apart along their line; equal, opposite and collinear pairs, so the
    resultant force and moment are exactly zero.
    """
    points = np.asarray(contact_points_m, dtype=float)
    preload = np.zeros((3, 3))
    for push, (i, j) in zip(edge_push_n, ((0, 1), (1, 2), (2, 0))):
        unit = (points[i] - points[j]) / np.linalg.norm(points[i] - points[j])
        preload[i] += push * unit
        preload[j] -= push * unit
    return preload


DEFAULT_CONTACT_POINTS_M = rim_points_m(0.03)
"""Three contacts at radius 30 mm, 120 deg apart (sensor 0 on +x), z = 0."""

DEFAULT_PRELOAD_N = tuple(
    tuple(float(v) for v in row)
    for row in (
        np.array([[0.0, 0.0, -1.0]] * 3)
        + misfit_preload_n(DEFAULT_CONTACT_POINTS_M, (0.3, 0.2, 0.1))
    )
)
"""Clamp pressing the shell down 1 N per contact, plus a 0.1-0.3 N in-plane mounting misfit."""


def _tuple_of_rows(value, shape: tuple[int, ...], name: str) -> tuple:
    array = np.asarray(value, dtype=float)
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be a finite array of shape {shape}, got {array.shape}")
    return (
        tuple(tuple(float(v) for v in row) for row in array)
        if array.ndim == 2
        else tuple(float(v) for v in array)
    )


@dataclass(frozen=True)
class ShellGeometry:
    """Contacts P_i [m] (rows), load point P^o [m], contact stiffness per contact per
    axis [N/m], mounting preload on each sensor [N], mass [kg] and its centre [m]."""

    contact_points_m: tuple = DEFAULT_CONTACT_POINTS_M
    load_point_m: tuple = (0.0, 0.0, 0.04)
    contact_stiffness_n_m: tuple = (
        (2.0e5, 2.0e5, 8.0e5),
        (2.4e5, 1.8e5, 7.0e5),
        (1.9e5, 2.2e5, 9.0e5),
    )
    preload_n: tuple = DEFAULT_PRELOAD_N
    mass_kg: float = 0.05
    centre_of_mass_m: tuple = (0.0, 0.0, 0.02)  # mid-height of the shell
    sensor_incline_rad: float = (
        0.0  # sensor z axes tilted inward from vertical (the shell's normal)
    )
    sensor_twist_rad: float = 0.0  # each sensor turned about its own z axis on its seat

    def __post_init__(self) -> None:
        for name, shape in (
            ("contact_points_m", (3, 3)),
            ("load_point_m", (3,)),
            ("contact_stiffness_n_m", (3, 3)),
            ("preload_n", (3, 3)),
            ("centre_of_mass_m", (3,)),
        ):
            object.__setattr__(self, name, _tuple_of_rows(getattr(self, name), shape, name))
        if min(min(row) for row in self.contact_stiffness_n_m) <= 0.0:
            raise ValueError("contact stiffnesses must be > 0")
        if self.mass_kg < 0.0:
            raise ValueError("mass_kg must be >= 0")
        p = np.asarray(self.contact_points_m)
        span_m = np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0]))
        if span_m < 1e-6 * max(1e-12, np.linalg.norm(p[1] - p[0]) ** 2):
            raise ValueError("the three contact points must not be collinear")


def sensor_frame(contact_point_m, incline_rad: float, twist_rad: float = 0.0) -> np.ndarray:
    """Sensor axes at a contact (columns x, y, z in the rig frame): z along the shell's
    inward normal, inclined ``incline_rad`` from vertical towards the centre; x tangential
    (counter-clockwise seen from above) turned by ``twist_rad`` about z; y = z × x.
    Incline and twist 0 give the rig's own axes."""
    if incline_rad == 0.0 and twist_rad == 0.0:
        return np.eye(3)
    azimuth = math.atan2(contact_point_m[1], contact_point_m[0])
    radial = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    z = math.cos(incline_rad) * np.array([0.0, 0.0, 1.0]) - math.sin(incline_rad) * radial
    x = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])
    y = np.cross(z, x)
    x, y = (
        math.cos(twist_rad) * x + math.sin(twist_rad) * y,
        (-math.sin(twist_rad) * x + math.cos(twist_rad) * y),
    )
    return np.column_stack([x, y, z])


def gravity_in_sensor_frame(gravity_tilt_rad: float = 0.0) -> np.ndarray:
    """Gravity [m/s^2] in a sensor frame tilted by gravity_tilt_rad about its x axis."""
    return np.array(
        [
            0.0,
            -GRAVITY_M_S2 * math.sin(gravity_tilt_rad),
            -GRAVITY_M_S2 * math.cos(gravity_tilt_rad),
        ]
    )


class ShellEndEffector:
    """Quasi-static shell on three compliant contacts: wrench -> 9 channel forces."""

    def __init__(self, geometry: ShellGeometry = ShellGeometry()):
        self.geometry = geometry
        self.contact_points_m = np.asarray(geometry.contact_points_m)
        self.load_point_m = np.asarray(geometry.load_point_m)
        self.lever_arms_m = self.contact_points_m - self.load_point_m
        stiffness = np.asarray(geometry.contact_stiffness_n_m)
        self.preload_n = np.asarray(geometry.preload_n).ravel()
        self.sensor_frames = [
            sensor_frame(p, geometry.sensor_incline_rad, geometry.sensor_twist_rad)
            for p in self.contact_points_m
        ]
        # u_i = A_i d in sensor i's axes (its frame R_i: columns are its x, y, z in the world)
        self._a = [
            frame.T @ np.hstack([np.eye(3), -_skew(r)])
            for frame, r in zip(self.sensor_frames, self.lever_arms_m)
        ]
        self._t = np.hstack([a.T for a in self._a])
        k_a = np.vstack([np.diag(k) @ a for k, a in zip(stiffness, self._a)])  # (9, 6)
        self.stiffness_6x6 = self._t @ k_a  # sum A_i^T K_i A_i
        self._compliance = np.linalg.inv(self.stiffness_6x6)
        self._t_inv = k_a @ self._compliance
        self._split = matvec(self._t_inv)  # per sample in a fixed order (no BLAS)
        self._gravity_key = None
        self._gravity_wrench = np.zeros(6)

    def rigid_t(self) -> np.ndarray:
        """T (6x9): the wrench at P^o of channel forces (on the sensors), Gamma = T f."""
        return self._t.copy()

    def true_t_inv(self) -> np.ndarray:
        """The compliant support's map wrench -> load part of the channel forces (9x6)."""
        return self._t_inv.copy()

    def textbook_t_inv(self) -> np.ndarray:
        """pinv(T), the minimum-norm split a rigid-body model would assume (9x6)."""
        return np.linalg.pinv(self._t)

    def clamp_wrench(self) -> np.ndarray:
        """The wrench (6) the fixing exerts on the body to hold the preload: T p."""
        return self._t @ self.preload_n

    def body_displacement(self, wrench_6) -> np.ndarray:
        """d = [delta (m); theta (rad)] of the body under a total wrench at P^o."""
        return self._compliance @ np.asarray(wrench_6, dtype=float)

    def gravity_wrench(
        self, gravity_tilt_rad: float = 0.0, attached_mass_kg: float = 0.0, own_weight: bool = True
    ) -> np.ndarray:
        """Wrench at P^o (6) of the shell's weight (at its centre of mass) and an attached
        mass at P^o, in the sensor frame tilted by gravity_tilt_rad about x."""
        g = gravity_in_sensor_frame(gravity_tilt_rad)
        own_kg = self.geometry.mass_kg if own_weight else 0.0
        lever = np.asarray(self.geometry.centre_of_mass_m) - self.load_point_m
        force = (own_kg + attached_mass_kg) * g
        return np.concatenate([force, np.cross(lever, own_kg * g)])

    def support_forces(
        self,
        wrench_6,
        gravity_tilt_rad: float = 0.0,
        gravity: bool = True,
        attached_mass_kg: float = 0.0,
    ) -> np.ndarray:
        """Channel forces (9) [N]: the force of the body ON each sensor (sensor 0 x, y, z, ...),
        preload included, for the external wrench [F (N); M about P^o (N*m)] plus, if
        `gravity`, the weights of the shell and of attached_mass_kg (at P^o)."""
        key = (gravity_tilt_rad, gravity, attached_mass_kg)
        if key != self._gravity_key:
            self._gravity_key = key
            self._gravity_wrench = (
                self.gravity_wrench(gravity_tilt_rad, attached_mass_kg) if gravity else np.zeros(6)
            )
        wrench = np.asarray(wrench_6, dtype=float).reshape(6) + self._gravity_wrench
        return np.array(self._split(wrench.tolist())) + self.preload_n


class PlanarEndEffector:
    """Disc on three 2-axis spring-damper contacts around its rim (see module docstring)."""

    def __init__(
        self,
        radius_m: float = 0.12,
        mass_kg: float = 0.2,
        stiffness_n_m: float = 900.0,
        damping_ns_m: float = 10.0,
        contact_angles_rad=(0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0),
    ):
        if radius_m <= 0.0 or mass_kg <= 0.0 or stiffness_n_m <= 0.0 or damping_ns_m < 0.0:
            raise ValueError("radius, mass and stiffness must be > 0, damping >= 0")
        self.radius_m, self.mass_kg = radius_m, mass_kg
        self.stiffness_n_m, self.damping_ns_m = stiffness_n_m, damping_ns_m
        self.inertia_kg_m2 = 0.5 * mass_kg * radius_m**2  # uniform disc
        self.contact_points_m = np.array(
            [[radius_m * math.cos(a), radius_m * math.sin(a)] for a in contact_angles_rad]
        )
        # contact displacement u_i = A_i q, q = [x, y, theta] (small rotation)
        a = np.vstack([[[1.0, 0.0, -py], [0.0, 1.0, px]] for px, py in self.contact_points_m])
        self._t = a.T  # (3, 6)
        stiffness_3x3 = stiffness_n_m * self._t @ a
        damping_3x3 = damping_ns_m * self._t @ a
        self.stiffness_3x3, self.damping_3x3 = stiffness_3x3, damping_3x3
        inv_mass = np.diag([1.0 / mass_kg, 1.0 / mass_kg, 1.0 / self.inertia_kg_m2])
        self._a_c = np.block(
            [[np.zeros((3, 3)), np.eye(3)], [-inv_mass @ stiffness_3x3, -inv_mass @ damping_3x3]]
        )
        self._b_c = np.vstack([np.zeros((3, 3)), inv_mass])
        self._force_map = np.hstack([stiffness_n_m * a, damping_ns_m * a])  # (6, 6)
        self._forces = matvec(self._force_map)  # per step in a fixed order (no BLAS)
        self._zoh: dict[float, tuple] = {}  # dt -> fixed-order Phi, Gamma
        self._steps: dict[float, object] = {}  # dt -> the compiled x' = Phi x + Gamma u
        self._state = [0.0] * 6  # [x, y, theta, vx, vy, omega], plain floats (per step)

    @property
    def translation_stiffness_n_m(self) -> float:
        """In-plane stiffness of the centre (every direction): n contacts x k."""
        return float(self.stiffness_3x3[0, 0])

    @property
    def rotation_stiffness_n_m_rad(self) -> float:
        return float(self.stiffness_3x3[2, 2])

    @property
    def state(self) -> np.ndarray:
        """[x, y, theta, vx, vy, omega] (m, rad, m/s, rad/s)."""
        return np.array(self._state)

    @state.setter
    def state(self, value) -> None:
        self._state = np.array(value, dtype=float).reshape(6).tolist()

    def reset(self, state=None) -> None:
        """Set [x, y, theta, vx, vy, omega] (default: at rest, springs relaxed)."""
        self.state = np.zeros(6) if state is None else state

    def _discretised(self, dt_s: float) -> np.ndarray:
        """The zero-order-hold [Phi Gamma] (6 x 9) over dt_s: expm of the augmented system."""
        if not dt_s >= 0.0:
            raise ValueError("dt_s must be >= 0")
        augmented = np.zeros((9, 9))
        augmented[:6, :6], augmented[:6, 6:] = self._a_c, self._b_c
        return expm(augmented * dt_s)[:6]

    def step(self, wrench_xy_m, dt_s: float) -> None:
        """Advance by dt_s with the wrench (F_x, F_y [N], M [N*m]) at the centre held (exact).

        Per sample: one compiled affine step (``affine_step``); ``ReferencePlanarEndEffector``
        keeps the two products and their sum, the same bits."""
        step = self._steps.get(dt_s)
        if step is None:
            zoh = self._discretised(dt_s)
            step = self._steps[dt_s] = affine_step(zoh[:, :6], zoh[:, 6:])
        if type(wrench_xy_m) is not list or len(wrench_xy_m) != 3:
            wrench_xy_m = np.asarray(wrench_xy_m, dtype=float).reshape(3).tolist()
        self._state = step(self._state, wrench_xy_m)

    def channel_forces(self) -> np.ndarray:
        """Spring + damper force (6) on each sensor: sensor 0 x, y, sensor 1 x, y, ..."""
        return np.array(self._forces(self._state))

    def channel_forces_list(self) -> list[float]:
        """:meth:`channel_forces` as a list of floats (per step)."""
        return list(self._forces(self._state))

    def channel_forces_xy0(self) -> list[float]:
        """:meth:`channel_forces` as nine floats, sensor s's x and y at 3s and 3s + 1 and
        0.0 at 3s + 2 (the layout of a 3-axis array whose z axes carry nothing; per step)."""
        x0, y0, x1, y1, x2, y2 = self._forces(self._state)
        return [x0, y0, 0.0, x1, y1, 0.0, x2, y2, 0.0]

    def static_t(self) -> np.ndarray:
        """T (3x6): the wrench (F_x, F_y, M) at the centre of the channel forces."""
        return self._t.copy()

    def natural_frequencies_rad_s(self) -> tuple[float, float]:
        """Undamped (translation, rotation): sqrt(n k / m), sqrt(n k R^2 / I)."""
        return (
            math.sqrt(self.translation_stiffness_n_m / self.mass_kg),
            math.sqrt(self.rotation_stiffness_n_m_rad / self.inertia_kg_m2),
        )


class ReferencePlanarEndEffector(PlanarEndEffector):
    """The disc stepped by the two fixed-order products and their sum (the form before
    ``affine_step``): what :meth:`PlanarEndEffector.step` is compared with, bit for bit
    (``tests/test_ft_fast_vs_reference.py``)."""

    def step(self, wrench_xy_m, dt_s: float) -> None:
        zoh = self._zoh.get(dt_s)
        if zoh is None:
            phi = self._discretised(dt_s)
            zoh = self._zoh[dt_s] = (matvec(phi[:, :6]), matvec(phi[:, 6:]))
        phi, gamma = zoh
        if type(wrench_xy_m) is not list or len(wrench_xy_m) != 3:
            wrench_xy_m = np.asarray(wrench_xy_m, dtype=float).reshape(3).tolist()
        self._state = [a + b for a, b in zip(phi(self._state), gamma(wrench_xy_m))]
