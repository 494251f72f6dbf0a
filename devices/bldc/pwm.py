"""The BLDC drive's PWM kernel in pure Python: whole PWM periods and a held stretch's checks.

``DriveLoops._run_periods`` and ``DriveLoops._held_steps`` hand their loops to these three
functions on plain floats (the drive's, motor's and stage's state in, the new state out).
``devices/bldc/_pwm.c`` is the same three functions compiled, with the same float
operations in the same order; :data:`KERNEL` is the form the drive runs (the compiled one
when it is built and ``HIL_PURE_PYTHON`` is not set; ``hil.native`` says which).
tests/test_bldc_native.py checks the two forms give the same bits.
"""

from __future__ import annotations

import sys

from devices.bldc.electronics import CODE_MAX, CODE_MIN, DUTY_STEPS, LSB_V
from hil.native import load_kernel

PWM_US = 50  # loops.PWM_US (1 / od.PWM_FREQUENCY_HZ); the C kernel has it as a constant
#: a held stretch's check bound times this must stay under the level: far above the
#: rounding of the rows it bounds (a few 1e-16 relative)
BOUND_MARGIN = 1.0 + 1e-9


def voltage_periods(
    t,
    stop,
    checked,
    periods,
    i,
    x,
    v,
    a,
    u,
    c,
    safe_a,
    decay,
    mean_factor,
    coeffs,
    low_m,
    high_m,
    blocked,
    load,
):
    """Voltage mode, the duty ``c`` held: whole periods from ``t`` to ``stop`` (at most
    ``periods`` of them; -1: no limit). Stops before a period that starts with |i| not
    under ``safe_a`` (unless ``checked``: the first one's sample was checked; ``broke``
    True). The end stops as ``LinearMotorAxis.advance`` has them: a crossing puts the
    mover on the stop at rest, and at rest on a stop pushed into it the step is the
    blocked mover's (``blocked``: K_F, the spring's stiffness, and the blocked step's
    decay and gain of the period). ``load``: see :func:`load_force`.
    Returns (t, i, x, v, a, u, broke)."""
    (p00, p01, p02, g00, g01, p10, p11, p12, g10, g11, p20, p21, p22, g20, g21) = coeffs
    broke = False
    force_constant, stiffness, stop_decay, stop_gain = blocked
    piece = type(load) is tuple
    if piece:
        load, lo, hi, kx, x0, kv = load
    while t < stop and periods != 0:
        if not checked and not -safe_a < i < safe_a:
            broke = True
            break
        checked = False
        t_s = t * 1e-6
        if piece and lo <= t_s < hi:  # the world's affine law (load_force)
            force = 0.0 + (kx * (x - x0) - kv * v)
        else:
            force = load(t_s, x, v) if load is not None else 0.0
        gap = a - c
        a = c + gap * decay
        u = c + gap * mean_factor
        t += PWM_US
        periods -= 1
        if v == 0.0 and (x == low_m or x == high_m):  # at rest on a stop: pushed into it?
            push = force_constant * i - stiffness * x + force
            if (push <= 0.0) if x == low_m else (push >= 0.0):
                i = stop_decay * i + stop_gain * u  # the blocked mover's step
                continue
        i, x, v = (
            p00 * i + p01 * x + p02 * v + g00 * u + g01 * force,
            p10 * i + p11 * x + p12 * v + g10 * u + g11 * force,
            p20 * i + p21 * x + p22 * v + g20 * u + g21 * force,
        )
        if x < low_m:  # an end stop crossed: the mover on it, at rest
            x, v = low_m, 0.0
        elif x > high_m:
            x, v = high_m, 0.0
    return t, i, x, v, a, u, broke


def current_periods(
    t,
    stop,
    periods,
    i,
    x,
    v,
    a,
    u,
    c,
    integral,
    sample,
    reference,
    sensor,
    trip_a,
    kp,
    ki,
    limit,
    pwm_s,
    decay,
    mean_factor,
    coeffs,
    low_m,
    high_m,
    blocked,
    load,
):
    """The current PI on the previous period's A/D sample, the duty quantised: whole
    periods from ``t`` to ``stop`` (at most ``periods``; -1: no limit). Stops before a
    period whose sample trips (``broke``); the end stops as in :func:`voltage_periods`.
    Returns (t, i, x, v, a, u, c, integral, sample, broke)."""
    (p00, p01, p02, g00, g01, p10, p11, p12, g10, g11, p20, p21, p22, g20, g21) = coeffs
    broke = False
    force_constant, stiffness, stop_decay, stop_gain = blocked
    piece = type(load) is tuple
    if piece:
        load, lo, hi, kx, x0, kv = load
    while t < stop and periods != 0:
        code = round(i * sensor / LSB_V)
        code = CODE_MIN if code < CODE_MIN else CODE_MAX if code > CODE_MAX else code
        sample_a = code * LSB_V / sensor
        if abs(sample_a) > trip_a:
            broke = True
            break
        error = reference - sample
        sample = sample_a
        command = kp * error + integral
        if -limit < command < limit:
            integral = integral + ki * error * pwm_s
        else:
            if command * error < 0:
                integral = integral + ki * error * pwm_s
            command = -limit if command < -limit else (limit if command > limit else command)
        c = round(command / limit * DUTY_STEPS) * limit / DUTY_STEPS
        t_s = t * 1e-6
        if piece and lo <= t_s < hi:  # the world's affine law (load_force)
            force = 0.0 + (kx * (x - x0) - kv * v)
        else:
            force = load(t_s, x, v) if load is not None else 0.0
        gap = a - c
        a = c + gap * decay
        u = c + gap * mean_factor
        t += PWM_US
        periods -= 1
        if v == 0.0 and (x == low_m or x == high_m):  # at rest on a stop: pushed into it?
            push = force_constant * i - stiffness * x + force
            if (push <= 0.0) if x == low_m else (push >= 0.0):
                i = stop_decay * i + stop_gain * u  # the blocked mover's step
                continue
        i, x, v = (
            p00 * i + p01 * x + p02 * v + g00 * u + g01 * force,
            p10 * i + p11 * x + p12 * v + g10 * u + g11 * force,
            p20 * i + p21 * x + p22 * v + g20 * u + g21 * force,
        )
        if x < low_m:  # an end stop crossed: the mover on it, at rest
            x, v = low_m, 0.0
        elif x > high_m:
            x, v = high_m, 0.0
    return t, i, x, v, a, u, c, integral, sample, broke


def held_bound(w, bounds, slack, final, r_ohm, k_e, trip, dc_link_v):
    """A held stretch (``loops.HeldMaps``) from the state vector ``w`` (6 floats: voltage
    mode; 8: current loop): the end state (the rows of ``final`` times ``w``, left to
    right) and, per check (current under ``trip``, PI command inside ``dc_link_v``; the
    second only with the current loop), whether the bound fails to show every boundary
    under its level (then ``_held_rows_exceed`` decides). Returns (state, over0, over1)."""
    if len(w) == 6:
        i0, x0, v0, a0, c0, f0 = w
        base = r_ohm * i0 + k_e * v0
        d = (abs(i0), abs(x0), abs(v0), abs(a0 - base), abs(c0 - base), abs(f0))
        size = abs(i0) + abs(x0) + abs(v0) + abs(a0) + abs(c0) + abs(f0)
        m0, m1, m2, m3, m4, m5 = bounds[0]
        bound = m0 * d[0] + m1 * d[1] + m2 * d[2] + m3 * d[3] + m4 * d[4] + m5 * d[5]
        over0 = not bound * BOUND_MARGIN + slack[0] * size < trip
        state = tuple(
            r0 * i0 + r1 * x0 + r2 * v0 + r3 * a0 + r4 * c0 + r5 * f0
            for r0, r1, r2, r3, r4, r5 in final
        )
        return state, over0, False
    i0, x0, v0, a0, n0, s0, q0, f0 = w  # n integral, s sample, q reference
    base = r_ohm * i0 + k_e * v0
    d = (
        abs(i0),
        abs(x0),
        abs(v0),
        abs(a0 - base),
        abs(n0 - base),
        abs(s0 - i0),
        abs(q0 - i0),
        abs(f0),
    )
    size = abs(i0) + abs(x0) + abs(v0) + abs(a0) + abs(n0) + abs(s0) + abs(q0) + abs(f0)
    over = []
    for group, level in ((0, trip), (1, dc_link_v)):
        m0, m1, m2, m3, m4, m5, m6, m7 = bounds[group]
        bound = (
            m0 * d[0]
            + m1 * d[1]
            + m2 * d[2]
            + m3 * d[3]
            + m4 * d[4]
            + m5 * d[5]
            + m6 * d[6]
            + m7 * d[7]
        )
        over.append(not bound * BOUND_MARGIN + slack[group] * size < level)
    state = tuple(
        r0 * i0 + r1 * x0 + r2 * v0 + r3 * a0 + r4 * n0 + r5 * s0 + r6 * q0 + r7 * f0
        for r0, r1, r2, r3, r4, r5, r6, r7 in final
    )
    return state, over[0], over[1]


def load_force(load, t_s, x, v):
    """The force of a kernel's ``load`` argument at ``t_s``: None (no force), the world's
    callable ``load(t_s, x, v)``, or a tuple ``(load, lo, hi, kx, x0, kv)``: for
    ``lo <= t_s < hi`` the affine law ``0.0 + (kx * (x - x0) - kv * v)`` the world vouches
    gives its callable's floats (``OperatorHand.piece``), the callable elsewhere. The
    period kernels do this inline, each period."""
    if type(load) is tuple:
        load, lo, hi, kx, x0, kv = load
        if lo <= t_s < hi:
            return 0.0 + (kx * (x - x0) - kv * v)
    return load(t_s, x, v) if load is not None else 0.0


#: the form the drive runs: the compiled kernel, or this module
KERNEL = load_kernel("devices.bldc._pwm") or sys.modules[__name__]
