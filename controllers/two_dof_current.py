"""The paper's two-degree-of-freedom current controller: LQ-servo feedforward + H-infinity feedback.

Structure (2-DOF current control of a voltage-driven BLDC linear motor, sampled
at T_s = 400 us, one-sample A/D delay; see `controllers.current_control`):

* Feedforward.  An LQ servo drives an internal model of the electrical part,
  G(s) = g / (L s + R) (D/A volts -> amperes), simulated inside the
  controller.  It minimises sum (Q (i_model - r)^2 + R_du du^2), the discrete
  form of  int (|y - r|_Q^2 + |du/dt|_R^2) dt: the state is augmented to
  [delta i_model, e = i_model - r] with du as the LQ input (scipy DARE), which
  gives, summed up, u_ff = -F_i i_model - F_q T_s sum(e): state feedback plus
  integral of the tracking error.  R_du is chosen (bisection) so that a
  reference step of ``step_a`` peaks at ``feedforward_peak_fraction`` of the
  +-10 V D/A range, leaving the rest to the feedback.
* Feedback.  An H-infinity series compensator K acts on the difference between
  the internal-model current (delayed one sample, like the measurement) and
  the measured current.  It is a mixed-sensitivity design (`control.mixsyn`,
  slycot) on the nominal G with the paper's weights

      W_S(s) = w_b / ((s + eps) (s + w_b)),  w_b = 2 pi 50 rad/s,
      W_T(s) = 2.2 T_s s / (T_s s + 1),

  (W_S as the paper prints it; it likely meant w_b^2 in the numerator, which changes
  the reported gamma by the factor w_b and not K: see ``sensitivity_weight``),

  W_T being the envelope of the multiplicative error e^(-j w T_s) - 1 of the
  one-sample delay.  The pure integrator of W_S is moved to s = -eps,
  eps = 1e-3 w_b, because the synthesis needs weights without poles on the
  imaginary axis.  A constant control weight W_U on K S makes the problem
  regular (D12 full rank); see `design_two_dof` for its value.  gamma_min is
  the smallest value (bisection to gamma_rtol) for which the synthesis with
  W1 = W_S / gamma, W2 = W_U, W3 = W_T reaches a closed-loop norm < 1, i.e.
  || [W_S S / gamma; W_U K S; W_T T] ||_inf < 1, which implies the paper's
  || [W_S S / gamma; W_T T] ||_inf < 1; the implemented K is synthesised at
  gamma = (1 + gamma_margin) gamma_min so its norm stays clear of 1.
  The synthesised controller carries very fast, negligible modes (poles beyond
  1e9 rad/s from the near-singular optimum); modes faster than
  ``fast_mode_rad_s`` are residualised (singular perturbation, DC gain kept),
  then K is discretised by Tustin at T_s and stored as numpy matrices.
* Per cycle: u = clamp(u_ff + u_hinf, +-command_limit_v).  Anti-windup: the
  LQ error integral is frozen while u_ff is clamped in its direction, and the
  H-infinity state is frozen while the total command is clamped and the
  error would drive the compensator (through its DC gain sign, as its
  near-integrator does) further out.  The internal model is driven by the
  (clamped) u_ff only, so it always shows a trajectory the drive can follow.

Units: D/A volts, amperes, seconds, rad/s.  Only numpy, scipy and python-control
(at design time) are used; the per-cycle step is plain floats and a 3x3 matrix.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg

from controllers.current_control import ElectricalModel

# python-control (and scipy.signal, which it and cont2discrete pull, with scipy.stats:
# about 2 s of CPU) are imported by the design-time functions that use them: a host
# program that runs a stored design (hil.host.design_store) needs only the controller.
if TYPE_CHECKING:
    import control

# Exceptions python-control/slycot raise when a gamma level is infeasible.
_SYNTHESIS_FAILURES = (ArithmeticError, ValueError, np.linalg.LinAlgError)


# ---------------------------------------------------------------- weights


def sensitivity_weight(
    corner_hz: float = 50.0, shift_rad_s: float = 0.0, numerator_power: int = 1
) -> control.TransferFunction:
    """W_S(s) = w_b^p / ((s + shift) (s + w_b)), w_b = 2 pi corner_hz: integral action up to w_b.

    p = 1 is the weight as the source prints it; it is tiny at every frequency
    (|W_S(j w_b)| = 1 / (sqrt(2) w_b)). p = 2 (|W_S| = 1 / sqrt(2) at w_b) is what the
    source likely meant: see `docs/current_control.md` for the check."""
    import control

    w_b = 2.0 * math.pi * corner_hz
    return control.tf([w_b**numerator_power], np.polymul([1.0, shift_rad_s], [1.0, w_b]))


def complementary_weight(sample_s: float, gain: float = 2.2) -> control.TransferFunction:
    """W_T(s) = gain T_s s / (T_s s + 1): covers |e^(-j w T_s) - 1| of a one-sample delay."""
    import control

    return control.tf([gain * sample_s, 0.0], [sample_s, 1.0])


def delay_multiplicative_error(omega_rad_s, sample_s: float) -> np.ndarray:
    """|e^(-j w T_s) - 1| = 2 |sin(w T_s / 2)|, the one-sample delay as a multiplicative error."""
    return np.abs(np.exp(-1j * np.asarray(omega_rad_s) * sample_s) - 1.0)


def plant_tf(model: ElectricalModel) -> control.TransferFunction:
    """G(s) = g / (L s + R): D/A volts in, motor amperes out (back-EMF left out)."""
    import control

    return control.tf([model.drive_gain], [model.inductance_h, model.resistance_ohm])


# ---------------------------------------------------------------- design


@dataclass(frozen=True, eq=False)
class TwoDofDesign:
    """Everything the per-cycle controller needs, plus the numbers that justify it.

    ``gamma_min`` is the smallest feasible level found (to gamma_rtol),
    ``gamma`` the level of the implemented controller (gamma_min plus
    gamma_margin, so the reduced, discretised K keeps a margin below the
    bound), ``mixsyn_norm`` mixsyn's norm at that level (< 1),
    ``mixsyn_norm_unscaled`` its norm with W1 = W_S (gamma = 1), for
    comparison with papers that quote that number instead.
    ``hinf_reduction_error`` is the largest relative error of the residualised
    K against the synthesised one up to the Nyquist frequency.
    Matrices are read-only numpy arrays.  ``hinf_a..hinf_d`` are the discrete
    (Tustin) H-infinity compensator, ``hinf_cont_*`` the continuous one it came
    from (after residualisation), used by `weighted_norms`.
    """

    model: ElectricalModel
    sample_s: float
    command_limit_v: float
    step_a: float
    # LQ servo (feedforward)
    lq_error_weight: float
    lq_du_weight: float
    lq_current_gain_v_per_a: float
    lq_integral_gain_v_per_a_s: float
    lq_peak_command_v: float
    # H-infinity feedback
    gamma: float
    gamma_min: float
    mixsyn_norm: float
    mixsyn_norm_unscaled: float
    epsilon_rad_s: float
    control_weight: float
    sensitivity_corner_hz: float
    complementary_gain: float
    hinf_order_synthesised: int
    hinf_reduction_error: float
    hinf_cont_a: np.ndarray = field(repr=False)
    hinf_cont_b: np.ndarray = field(repr=False)
    hinf_cont_c: np.ndarray = field(repr=False)
    hinf_cont_d: np.ndarray = field(repr=False)
    hinf_a: np.ndarray = field(repr=False)
    hinf_b: np.ndarray = field(repr=False)
    hinf_c: np.ndarray = field(repr=False)
    hinf_d: np.ndarray = field(repr=False)
    sensitivity_numerator_power: int = 1

    @property
    def hinf_order(self) -> int:
        return self.hinf_a.shape[0]

    def hinf_continuous(self) -> control.StateSpace:
        """The continuous H-infinity compensator K(s) (amperes of error -> D/A volts)."""
        import control

        return control.ss(self.hinf_cont_a, self.hinf_cont_b, self.hinf_cont_c, self.hinf_cont_d)

    def hinf_discrete(self) -> control.StateSpace:
        """K(z), Tustin at sample_s."""
        import control

        return control.ss(self.hinf_a, self.hinf_b, self.hinf_c, self.hinf_d, self.sample_s)


def lq_servo_gains(
    model: ElectricalModel, du_weight: float, error_weight: float = 1.0
) -> tuple[float, float]:
    """Discrete LQ servo on the internal model: (F_i [V/A], F_q [V/(A s)]).

    Augmented state [i[k] - i[k-1], e[k] = i[k] - r], input du[k] = u[k] - u[k-1];
    cost sum(error_weight e^2 + du_weight du^2).  Summing du = -F_di di - F_e e
    gives u = -F_i i - F_q T_s sum(e) with F_i = F_di, F_q = F_e / T_s.
    """
    a, bg = model.a, model.b * model.drive_gain
    phi = np.array([[a, 0.0], [a, 1.0]])
    gamma_in = np.array([[bg], [bg]])
    q = np.diag([0.0, error_weight])
    r = np.array([[du_weight]])
    p = scipy.linalg.solve_discrete_are(phi, gamma_in, q, r)
    gain = np.linalg.solve(r + gamma_in.T @ p @ gamma_in, gamma_in.T @ p @ phi)[0]
    return float(gain[0]), float(gain[1]) / model.sample_s


def lq_step_response(
    model: ElectricalModel,
    current_gain: float,
    integral_gain: float,
    step_a: float,
    n_samples: int = 250,
) -> tuple[np.ndarray, np.ndarray]:
    """(model current [A], command [V]) of the LQ servo alone for a reference step, unclamped."""
    a, bg, ts = model.a, model.b * model.drive_gain, model.sample_s
    current = [0.0]
    command = []
    i_a, integral_a_s = 0.0, 0.0
    for _ in range(n_samples):
        integral_a_s += (i_a - step_a) * ts
        u_v = -(current_gain * i_a + integral_gain * integral_a_s)
        command.append(u_v)
        i_a = a * i_a + bg * u_v
        current.append(i_a)
    return np.array(current), np.array(command)


def _lq_weight_for_peak(
    model: ElectricalModel, step_a: float, peak_v: float, error_weight: float
) -> float:
    """Smallest du weight whose step command peaks at most at peak_v (bisection on log10)."""

    def peak(log_weight: float) -> float:
        gains = lq_servo_gains(model, 10.0**log_weight, error_weight)
        return float(np.max(np.abs(lq_step_response(model, *gains, step_a, n_samples=1000)[1])))

    steady_v = abs(model.resistance_ohm * step_a / model.drive_gain)
    if steady_v >= peak_v:
        raise ValueError(
            f"a {step_a} A step needs {steady_v:.2f} V in steady state, "
            f"not less than the allowed feedforward peak {peak_v:.2f} V"
        )
    low, high = -12.0, 8.0
    if peak(low) <= peak_v:
        return 10.0**low
    for _ in range(40):
        middle = 0.5 * (low + high)
        if peak(middle) > peak_v:
            low = middle
        else:
            high = middle
    return 10.0**high


def _residualise(a, b, c, d, fast_rad_s: float):
    """Remove modes with |pole| > fast_rad_s by singular perturbation (keeps the DC gain).

    Real Schur form ordered slow-first, block-diagonalised by a Sylvester
    equation; the fast block's states are set to their quasi-steady values.
    """
    t, z, n_slow = scipy.linalg.schur(
        a, output="real", sort=lambda re, im: math.hypot(re, im) < fast_rad_s
    )
    if n_slow == a.shape[0]:
        return a, b, c, d
    bt, ct = z.T @ b, c @ z
    t11, t12, t22 = t[:n_slow, :n_slow], t[:n_slow, n_slow:], t[n_slow:, n_slow:]
    x = scipy.linalg.solve_sylvester(t11, -t22, t12)  # t11 x - x t22 = t12 decouples the blocks
    b1, b2 = bt[:n_slow] + x @ bt[n_slow:], bt[n_slow:]
    c1, c2 = ct[:, :n_slow], ct[:, n_slow:] - ct[:, :n_slow] @ x
    return t11, b1, c1, d - c2 @ np.linalg.solve(t22, b2)


def _frequency_response(a, b, c, d, omega) -> np.ndarray:
    """SISO C (jw I - A)^-1 B + D on a frequency grid (batched solve)."""
    n = a.shape[0]
    if n == 0:
        return np.full(len(omega), d[0, 0], dtype=complex)
    jw = 1j * np.asarray(omega)[:, None, None] * np.eye(n) - a
    x = np.linalg.solve(jw, np.broadcast_to(b, (len(omega), n, 1)))
    return (c @ x)[:, 0, 0] + d[0, 0]


def hinf_synthesis(
    model: ElectricalModel,
    gamma: float,
    *,
    control_weight: float,
    sensitivity_corner_hz: float = 50.0,
    integrator_shift: float = 1e-3,
    complementary_gain: float = 2.2,
    sensitivity_numerator_power: int = 1,
):
    """One mixsyn run with W1 = W_S / gamma, W2 = W_U, W3 = W_T: (K(s), achieved norm), or None.

    None when slycot reports the level as infeasible.  The norm is mixsyn's
    own ||[W1 S; W2 K S; W3 T]||_inf; the level gamma is feasible when it is < 1.
    """
    import control

    epsilon = integrator_shift * 2.0 * math.pi * sensitivity_corner_hz
    plant = control.ss(plant_tf(model))
    w_s = control.ss(
        sensitivity_weight(sensitivity_corner_hz, epsilon, sensitivity_numerator_power)
        * (1.0 / gamma)
    )
    w_u = control.ss([], [], [], [[control_weight]])
    w_t = control.ss(complementary_weight(model.sample_s, complementary_gain))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # augw uses the deprecated connect()
        try:
            k, _, info = control.mixsyn(plant, w_s, w_u, w_t)
        except _SYNTHESIS_FAILURES:
            return None
    return k, float(info[0])


def _frozen(array) -> np.ndarray:
    out = np.array(array, dtype=float)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=16)
def design_two_dof(
    model: ElectricalModel = ElectricalModel(),
    *,
    step_a: float = 2.0,
    command_limit_v: float = 10.0,
    feedforward_peak_fraction: float = 0.9,
    lq_error_weight: float = 1.0,
    sensitivity_corner_hz: float = 50.0,
    integrator_shift: float = 1e-3,
    complementary_gain: float = 2.2,
    control_weight: float | None = None,
    gamma_rtol: float = 1e-3,
    gamma_margin: float = 0.02,
    fast_mode_rad_s: float | None = None,
    sensitivity_numerator_power: int = 1,
) -> TwoDofDesign:
    """Synthesise the 2-DOF current controller (about 0.5 s; cached, a pure function of its args).

    ``control_weight`` W_U bounds |K S| <= 1 / W_U at every frequency; at high
    frequency K S is the compensator gain itself, which the one-sample delay
    limits to the P-gain limit k_lim = 1 / (g b) V/A (about 9.5 V/A; K acts
    on amperes, so the sensor scale does not enter).  The default
    W_U = 2 / k_lim = 2 g b keeps it at half that limit (upper gain margin about 2.2
    in the sampled loop).  Smaller W_U still meets the continuous bound, but
    the continuous design does not see the ZOH's extra half-sample lag: with
    the defaults, W_U = 0.1 leaves a gain margin of 1.4, W_U = 0.05 of 1.06,
    and W_U <= 0.03 gives an unstable sampled loop.  W_U must stay below
    g / R (|K S| -> 1 / G(0) at DC) for small gamma to be feasible.
    ``integrator_shift`` is eps / w_b.  ``gamma_margin`` lifts the
    implemented level above the bisected minimum so that its norm is not
    within round-off of 1.  ``fast_mode_rad_s`` (default
    100 / sample_s) is the residualisation threshold. ``sensitivity_numerator_power``
    p picks W_S = w_b^p / ((s + eps)(s + w_b)): 1 as the source prints it, 2 as it
    likely meant (`sensitivity_weight`). The bisection on gamma absorbs the weight's
    scale, so both give the same K; gamma differs by the factor w_b.
    """
    import control
    from scipy.signal import cont2discrete

    if not 0.0 < feedforward_peak_fraction <= 1.0:
        raise ValueError("feedforward_peak_fraction must be in (0, 1]")
    sample_s = model.sample_s
    # --- LQ servo feedforward
    du_weight = _lq_weight_for_peak(
        model, step_a, feedforward_peak_fraction * command_limit_v, lq_error_weight
    )
    current_gain, integral_gain = lq_servo_gains(model, du_weight, lq_error_weight)
    peak_v = float(np.max(np.abs(lq_step_response(model, current_gain, integral_gain, step_a)[1])))

    # --- H-infinity feedback
    if control_weight is None:
        # Half the one-sample-delay P limit, in V per A of current (1 / (g b)).
        control_weight = 2.0 * model.drive_gain * model.b
    epsilon = integrator_shift * 2.0 * math.pi * sensitivity_corner_hz

    def feasible(gamma):
        result = hinf_synthesis(
            model,
            gamma,
            control_weight=control_weight,
            sensitivity_corner_hz=sensitivity_corner_hz,
            integrator_shift=integrator_shift,
            complementary_gain=complementary_gain,
            sensitivity_numerator_power=sensitivity_numerator_power,
        )
        return result if result is not None and result[1] < 1.0 else None

    unscaled = hinf_synthesis(
        model,
        1.0,
        control_weight=control_weight,
        sensitivity_corner_hz=sensitivity_corner_hz,
        integrator_shift=integrator_shift,
        complementary_gain=complementary_gain,
        sensitivity_numerator_power=sensitivity_numerator_power,
    )
    norm_unscaled = math.inf if unscaled is None else unscaled[1]
    # Bracket the smallest feasible gamma by decades, then bisect geometrically.
    high, best = 1.0, (unscaled if norm_unscaled < 1.0 else None)
    while best is None:
        high *= 10.0
        if high > 1e6:
            raise ValueError("no gamma <= 1e6 meets the mixed-sensitivity bound")
        best = feasible(high)
    low = high / 10.0
    while (result := feasible(low)) is not None:
        high, best, low = low, result, low / 10.0
        if low < 1e-12:
            raise ValueError("gamma bisection found no infeasible lower bracket")
    while high / low > 1.0 + gamma_rtol:
        middle = math.sqrt(low * high)
        result = feasible(middle)
        if result is None:
            low = middle
        else:
            high, best = middle, result
    gamma_min = high
    gamma = gamma_min * (1.0 + gamma_margin)
    if gamma_margin > 0.0:
        best = feasible(gamma)
        if best is None:
            raise ValueError(
                f"gamma {gamma:.4g} above the bisected minimum {gamma_min:.4g} is infeasible"
            )
    k_full, mixsyn_norm = best
    a_full, b_full, c_full, d_full = (np.asarray(m, dtype=float) for m in control.ssdata(k_full))
    fast = fast_mode_rad_s if fast_mode_rad_s is not None else 100.0 / sample_s
    a_c, b_c, c_c, d_c = _residualise(a_full, b_full, c_full, d_full, fast)
    band = np.geomspace(1e-2, math.pi / sample_s, 2000)
    full = _frequency_response(a_full, b_full, c_full, d_full, band)
    reduced = _frequency_response(a_c, b_c, c_c, d_c, band)
    reduction_error = float(np.max(np.abs(reduced - full) / np.abs(full)))
    a_d, b_d, c_d, d_d, _ = cont2discrete((a_c, b_c, c_c, d_c), sample_s, method="bilinear")

    return TwoDofDesign(
        model=model,
        sample_s=sample_s,
        command_limit_v=command_limit_v,
        step_a=step_a,
        lq_error_weight=lq_error_weight,
        lq_du_weight=du_weight,
        lq_current_gain_v_per_a=current_gain,
        lq_integral_gain_v_per_a_s=integral_gain,
        lq_peak_command_v=peak_v,
        gamma=gamma,
        gamma_min=gamma_min,
        mixsyn_norm=mixsyn_norm,
        mixsyn_norm_unscaled=norm_unscaled,
        epsilon_rad_s=epsilon,
        control_weight=float(control_weight),
        sensitivity_corner_hz=sensitivity_corner_hz,
        complementary_gain=complementary_gain,
        hinf_order_synthesised=a_full.shape[0],
        hinf_reduction_error=reduction_error,
        hinf_cont_a=_frozen(a_c),
        hinf_cont_b=_frozen(b_c),
        hinf_cont_c=_frozen(c_c),
        hinf_cont_d=_frozen(d_c),
        hinf_a=_frozen(a_d),
        hinf_b=_frozen(b_d),
        hinf_c=_frozen(c_d),
        hinf_d=_frozen(d_d),
        sensitivity_numerator_power=sensitivity_numerator_power,
    )


def hinf_gamma(design: TwoDofDesign) -> float:
    """The achieved gamma of || [W_S S / gamma; W_T T] ||_inf < 1 (with the W_U row too)."""
    return design.gamma


def weighted_norms(design: TwoDofDesign, omega=None) -> dict:
    """Peaks of the weighted closed-loop transfer functions of the implemented continuous K.

    Evaluated on a frequency grid (default 0 and 1e-4 .. 1e6 rad/s log-spaced, 20000 points)
    with the nominal plant G and the synthesis weights (W_S with its integrator
    shifted to -eps: with the pure integrator the S row is unbounded as w -> 0
    because K has a pole at -eps, not 0).  Keys: ``ws_s_over_gamma``,
    ``wt_t``, ``wu_ks``, ``stacked`` (the paper's two rows) and
    ``stacked_with_wu`` (all three, the quantity mixsyn bounds), plus
    ``omega_at_peak``.
    """
    if omega is None:
        omega = np.concatenate([[0.0], np.geomspace(1e-4, 1e6, 20000)])
    omega = np.asarray(omega, dtype=float)
    s = 1j * omega
    g = design.model.drive_gain / (design.model.inductance_h * s + design.model.resistance_ohm)
    k = _frequency_response(
        design.hinf_cont_a, design.hinf_cont_b, design.hinf_cont_c, design.hinf_cont_d, omega
    )
    sens = 1.0 / (1.0 + g * k)
    comp = g * k * sens
    w_b = 2.0 * math.pi * design.sensitivity_corner_hz
    w_s = w_b**design.sensitivity_numerator_power / ((s + design.epsilon_rad_s) * (s + w_b))
    w_t = design.complementary_gain * design.sample_s * s / (design.sample_s * s + 1.0)
    ws_row = np.abs(w_s * sens) / design.gamma
    wt_row = np.abs(w_t * comp)
    wu_row = design.control_weight * np.abs(k * sens)
    stacked = np.sqrt(ws_row**2 + wt_row**2)
    stacked_all = np.sqrt(stacked**2 + wu_row**2)
    return {
        "ws_s_over_gamma": float(ws_row.max()),
        "wt_t": float(wt_row.max()),
        "wu_ks": float(wu_row.max()),
        "stacked": float(stacked.max()),
        "stacked_with_wu": float(stacked_all.max()),
        "omega_at_peak": float(omega[np.argmax(stacked_all)]),
    }


def closed_loop_hinf_norm(design: TwoDofDesign) -> float:
    """|| [W_S S / gamma; W_U K S; W_T T] ||_inf of the implemented K, by python-control's norm."""
    import control

    plant = control.ss(plant_tf(design.model))
    k = design.hinf_continuous()
    sens = control.feedback(control.ss([], [], [], [[1.0]]), plant * k)
    comp = control.feedback(plant * k, 1)
    w_s = control.ss(
        sensitivity_weight(
            design.sensitivity_corner_hz,
            design.epsilon_rad_s,
            design.sensitivity_numerator_power,
        )
    ) * (1.0 / design.gamma)
    rows = [
        w_s * sens,
        k * sens * design.control_weight,
        control.ss(complementary_weight(design.sample_s, design.complementary_gain)) * comp,
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        stacked = control.append(*rows)  # diagonal; feed one input to all rows
        stacked = stacked * control.ss([], [], [], np.ones((3, 1)))
        return float(control.norm(stacked, p="inf"))


def sampled_loop_poles(design: TwoDofDesign, plant_gain_scale: float = 1.0) -> np.ndarray:
    """Poles of the sampled feedback loop: ZOH plant (gain scaled), one-sample A/D delay, K(z).

    The feedforward path does not enter stability.  States [i, i_delayed, x_K].
    """
    m = design.model
    bg = m.b * m.drive_gain * plant_gain_scale
    a_k, b_k, c_k, d_k = design.hinf_a, design.hinf_b, design.hinf_c, design.hinf_d
    n = a_k.shape[0]
    loop = np.zeros((n + 2, n + 2))
    loop[0, 0] = m.a
    loop[0, 1] = -bg * d_k[0, 0]
    loop[0, 2:] = bg * c_k[0]
    loop[1, 0] = 1.0
    loop[2:, 1] = -b_k[:, 0]
    loop[2:, 2:] = a_k
    return np.linalg.eigvals(loop)


def closed_loop_figures(design: TwoDofDesign, omega=None) -> dict:
    """What the H-infinity feedback achieves, from the design alone (nominal plant).

    ``sensitivity_bandwidth_hz``: the lowest frequency where |S| reaches 1/sqrt(2)
    (continuous K); ``peak_sensitivity``, ``peak_complementary``: max |S|, max |T|;
    ``sampled_spectral_radius``: the largest pole magnitude of the sampled loop with the
    one-sample A/D delay (`sampled_loop_poles`); ``sampled_gain_margin``: the plant gain
    factor at which that loop becomes unstable (bisection, 1e-3 relative, up to 100).
    """
    if omega is None:
        omega = np.geomspace(1.0, math.pi / design.sample_s, 4000)
    omega = np.asarray(omega, dtype=float)
    m = design.model
    g = m.drive_gain / (m.inductance_h * 1j * omega + m.resistance_ohm)
    k = _frequency_response(
        design.hinf_cont_a, design.hinf_cont_b, design.hinf_cont_c, design.hinf_cont_d, omega
    )
    sens = np.abs(1.0 / (1.0 + g * k))
    comp = np.abs(g * k / (1.0 + g * k))
    above = np.nonzero(sens >= 1.0 / math.sqrt(2.0))[0]
    bandwidth = float(omega[above[0]]) / (2.0 * math.pi) if above.size else math.inf

    def radius(scale: float) -> float:
        return float(np.max(np.abs(sampled_loop_poles(design, scale))))

    low, high = 1.0, 100.0
    if radius(low) >= 1.0:
        margin = 0.0
    elif radius(high) < 1.0:
        margin = math.inf
    else:
        while high / low > 1.0 + 1e-3:
            middle = math.sqrt(low * high)
            low, high = (middle, high) if radius(middle) < 1.0 else (low, middle)
        margin = high
    return {
        "sensitivity_bandwidth_hz": bandwidth,
        "peak_sensitivity": float(sens.max()),
        "peak_complementary": float(comp.max()),
        "sampled_spectral_radius": radius(1.0),
        "sampled_gain_margin": margin,
    }


# ---------------------------------------------------------------- per-cycle controller


class TwoDofCurrentController:
    """Per-cycle 2-DOF current controller (LQ-servo feedforward on an internal model + H-inf
    feedback).

    ``step(reference_a, measured_a)``: ``measured_a`` is the A/D current in
    amperes (A/D volts / sensor_v_per_a), one sample old; it is compared with
    the internal-model current of the previous sample, so on a plant equal to
    the model the feedback stays at zero.  Returns the D/A command in volts.
    After a step:
    ``model_current_a`` (internal model at this sample), ``feedforward_v``,
    ``feedback_v``, ``command_v``, ``feedback_error_a``, ``saturated``.
    ``feedback_enabled=False`` runs the feedforward alone (for comparisons).
    """

    def __init__(self, design: TwoDofDesign, *, feedback_enabled: bool = True) -> None:
        self.design = design
        self.feedback_enabled = feedback_enabled
        m = design.model
        self._a = m.a
        self._bg = m.b * m.drive_gain
        self._ts = design.sample_s
        self._limit = design.command_limit_v
        self._f_i = design.lq_current_gain_v_per_a
        self._f_q = design.lq_integral_gain_v_per_a_s
        self._ka = [list(map(float, row)) for row in design.hinf_a]
        self._kb = [float(v) for v in design.hinf_b[:, 0]]
        self._kc = [float(v) for v in design.hinf_c[0]]
        self._kd = float(design.hinf_d[0, 0])
        # Sign of K(z=1): the direction in which a persistent error drives the compensator's output.
        n = design.hinf_a.shape[0]
        dc_gain = (
            design.hinf_c @ np.linalg.solve(np.eye(n) - design.hinf_a, design.hinf_b)
            + design.hinf_d
        )
        self._dc_sign = 1.0 if dc_gain[0, 0] >= 0.0 else -1.0
        self.reset()

    def reset(self) -> None:
        """Internal model, LQ integral and H-infinity state back to zero."""
        self.model_current_a = 0.0
        self._model_a = 0.0
        self._model_previous_a = 0.0
        self._integral_a_s = 0.0
        self._x = [0.0] * len(self._kb)
        self.feedforward_v = 0.0
        self.feedback_v = 0.0
        self.feedback_error_a = 0.0
        self.command_v = 0.0
        self.saturated = False

    def step(self, reference_a: float, measured_a: float) -> float:
        """One 400-us cycle: D/A volts, clamped to +-command_limit_v."""
        limit = self._limit
        # LQ servo on the internal model (position form of the du-input design).
        model_a = self._model_a
        error_a = model_a - reference_a
        held_v = -(self._f_i * model_a + self._f_q * self._integral_a_s)
        if not (abs(held_v) >= limit and error_a * held_v < 0.0):
            # Conditional integration: integrate unless already clamped in the error's direction.
            self._integral_a_s += error_a * self._ts
        feedforward_v = -(self._f_i * model_a + self._f_q * self._integral_a_s)
        feedforward_v = min(limit, max(-limit, feedforward_v))

        # H-infinity compensator on (model current one sample ago - measured current one sample
        # old).
        x = self._x
        feedback_error_a = self._model_previous_a - measured_a
        if self.feedback_enabled:
            feedback_v = self._kd * feedback_error_a
            for c, xi in zip(self._kc, x):
                feedback_v += c * xi
        else:
            feedback_v = 0.0
        total_v = feedforward_v + feedback_v
        self.saturated = abs(total_v) > limit
        if self.feedback_enabled and not (
            self.saturated and feedback_error_a * total_v * self._dc_sign > 0.0
        ):
            self._x = [
                sum(aij * xj for aij, xj in zip(row, x)) + bi * feedback_error_a
                for row, bi in zip(self._ka, self._kb)
            ]
        command_v = min(limit, max(-limit, total_v))

        # Internal model advances with the feedforward it was commanded.
        self._model_previous_a = model_a
        self._model_a = self._a * model_a + self._bg * feedforward_v
        self.model_current_a = model_a
        self.feedforward_v = feedforward_v
        self.feedback_v = feedback_v
        self.feedback_error_a = feedback_error_a
        self.command_v = command_v
        return command_v
