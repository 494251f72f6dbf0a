"""The BLDC drive's compiled PWM kernel (devices/bldc/_pwm.c) against its pure-Python form
(devices/bldc/pwm.py), bit for bit, and the switch between them.

1. Call for call: every kernel call of the drive in the bit cases of
   tests/test_bldc_fast_vs_reference.py goes to both forms; every returned float has the
   same bits (signed zeros included) and every flag the same truth.
2. The edges: Python's round (half to even, on exact ties; an int has no -0), NaN and
   infinities raising as round() raises, the world's load raising or returning an int,
   the duty clamp, the bound's margin.
3. ``HIL_PURE_PYTHON=1`` selects the Python form, and ``hil.native`` says so (a subprocess
   each: the form is chosen at import).
"""

from __future__ import annotations

import math
import os
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from devices.bldc import pwm
from devices.bldc.drive import BldcDrive
from devices.bldc.electronics import LSB_V
from tests.test_bldc_fast_vs_reference import BIT_CASES, NOT_BUILT, native_pwm, run_bits

ROOT = Path(__file__).resolve().parents[1]
FUNCTIONS = ("voltage_periods", "current_periods", "held_bound")

needs_native = pytest.mark.skipif(
    native_pwm is None, reason=f"the C kernel devices.bldc._pwm is not built: {NOT_BUILT}"
)


def _bits(value):
    """A kernel result as comparable bits: floats by their IEEE bytes (signed zeros
    too), ints and the flags (bools) by value and type."""
    if isinstance(value, tuple):
        return tuple(_bits(v) for v in value)
    if isinstance(value, float):
        return struct.pack("<d", value)
    return type(value).__name__, value


def _outcome(function, args):
    try:
        return "ok", _bits(function(*args))
    except Exception as error:  # the same exception type is part of the contract
        return "raised", type(error)


class BothForms:
    """A PWM kernel that runs every call in both forms and records any difference."""

    def __init__(self):
        self.calls = {name: 0 for name in FUNCTIONS}
        self.differences = []
        for name in FUNCTIONS:
            setattr(self, name, self._both(name))

    def _both(self, name):
        python, native = getattr(pwm, name), getattr(native_pwm, name)

        def call(*args):
            self.calls[name] += 1
            result = python(*args)  # the drive goes on with the Python form's result
            a, b = ("ok", _bits(result)), _outcome(native, args)
            if a != b:
                self.differences.append((name, args, a, b))
            return result

        return call


@needs_native
@pytest.mark.parametrize("name", list(BIT_CASES))
def test_every_kernel_call_of_the_bit_cases_gives_the_same_bits(name, monkeypatch):
    both = BothForms()
    monkeypatch.setattr(BldcDrive, "pwm_kernel", both)
    run_bits(BldcDrive, BIT_CASES[name])
    assert not both.differences, both.differences[:3]
    assert both.calls["voltage_periods"] + both.calls["current_periods"] > 0


COEFFS = (
    0.96, 0.0, -0.093, 0.0049, -4.0e-07, 4.0e-09, 1.0, 5.0e-05, 6.8e-12, 2.2e-10,
    1.6e-04, 0.0, 0.9998, 4.0e-07, 8.6e-06,
)  # fmt: skip
BLOCKED = (19.0, 0.0, 0.9608, 0.0049)  # K_F, stiffness, the blocked step's decay and gain


def current_args(i=0.0, *, sensor=1.0, kp=40.0, ki=32000.0, limit=48.0, load=None, **over):
    args = dict(
        t=0, stop=50, periods=-1, i=i, x=0.0, v=0.0, a=0.0, u=0.0, c=0.0, integral=0.0,
        sample=0.0, reference=0.0, sensor=sensor, trip_a=1e9, kp=kp, ki=ki, limit=limit,
        pwm_s=50 * 1e-6, decay=0.456, mean_factor=0.693, coeffs=COEFFS, low_m=-0.15,
        high_m=0.15, blocked=BLOCKED, load=load,
    )  # fmt: skip
    args.update(over)
    return tuple(args.values())


def voltage_args(i=0.0, *, load=None, **over):
    args = dict(
        t=0, stop=500, checked=True, periods=-1, i=i, x=0.0, v=0.0, a=0.0, u=0.0, c=3.0,
        safe_a=5.0, decay=0.456, mean_factor=0.693, coeffs=COEFFS, low_m=-0.15, high_m=0.15,
        blocked=BLOCKED, load=load,
    )  # fmt: skip
    args.update(over)
    return tuple(args.values())


def assert_same(name, args):
    a = _outcome(getattr(pwm, name), args)
    b = _outcome(getattr(native_pwm, name), args)
    assert a == b, (name, args, a, b)
    return a


@needs_native
def test_the_a_d_code_rounds_half_to_even_on_exact_ties():
    """i * sensor / LSB_V lands exactly on k + 0.5: Python's round() goes to the even k;
    the sample (code * LSB_V / sensor) shows which code the kernel took."""
    ties = [k + 0.5 for k in range(-12, 12)]
    for value in ties:
        i = value * LSB_V  # sensor 1 V/A: i * 1.0 / LSB_V == value exactly
        assert i * 1.0 / LSB_V == value
        result = assert_same("current_periods", current_args(i, stop=50))
        sample = struct.unpack("<d", result[1][8])[0]
        assert sample == round(value) * LSB_V / 1.0
    # -0.4 rounds to 0 (an int: no sign), so the sample is +0.0 in both forms
    result = assert_same("current_periods", current_args(-0.4 * LSB_V))
    assert result[1][8] == struct.pack("<d", 0.0)


@needs_native
def test_the_duty_rounds_like_python_round_and_is_clamped():
    """The PI command over the DC link in 1/1000 steps: ties, signed zeros, the clamp."""
    rng = random.Random(7)
    for k in range(-60, 61):  # commands on and around the duty steps' half points
        for command in (k * 0.048 + 0.024, k * 0.048, rng.uniform(-60.0, 60.0)):
            # reference - sample = command / kp with the integral at zero
            assert_same("current_periods", current_args(reference=command / 40.0))
    for reference in (-1e-300, -0.0, 0.0, 1e300, -1e300):
        assert_same("current_periods", current_args(reference=reference))


@needs_native
def test_random_states_give_the_same_bits_in_both_forms():
    rng = random.Random(14)

    def load(t_s, x_m, v_m_s):
        return -20.0 * x_m + 2.0 * math.sin(3.0 * t_s) - 5.0 * v_m_s

    for _ in range(400):
        state = dict(
            i=rng.uniform(-3, 3), x=rng.uniform(-0.1, 0.1), v=rng.uniform(-0.5, 0.5),
            a=rng.uniform(-40, 40), u=rng.uniform(-40, 40), stop=50 * rng.randint(0, 30),
        )  # fmt: skip
        periods = rng.choice((-1, 1, 3))
        assert_same(
            "current_periods",
            current_args(
                **state, integral=rng.uniform(-40, 40), sample=rng.uniform(-3, 3),
                reference=rng.uniform(-3, 3), sensor=rng.choice((1.0, 3.5)),
                trip_a=rng.choice((1e9, 2.0)), periods=periods, load=load,
            ),
        )  # fmt: skip
        assert_same(
            "voltage_periods",
            voltage_args(
                **state, c=rng.uniform(-48, 48), checked=rng.random() < 0.5,
                safe_a=rng.choice((5.0, 1.0)), periods=periods, load=load,
            ),
        )  # fmt: skip
    for n in (6, 8):
        for _ in range(200):
            w = tuple(rng.uniform(-2, 2) for _ in range(n))
            bounds = tuple(tuple(rng.uniform(0, 3) for _ in range(n)) for _ in range(2))
            final = [tuple(rng.uniform(-1, 1) for _ in range(n)) for _ in range(7)]
            args = (w, bounds, (1e-12, 1e-11), final, 8.0, 19.0, rng.uniform(0, 40), 48.0)
            assert_same("held_bound", args)


@needs_native
def test_the_end_stops_give_the_same_bits_in_both_forms():
    """On a stop at rest, pushed into it (the blocked step) or pulled off it, and stops
    crossed (clamped to the stop at rest), with a spring, in both period kernels; a push
    of exactly zero on each stop, signed zeros."""
    rng = random.Random(15)
    for _ in range(300):
        stop_m = rng.choice((-0.15, 0.15))
        state = dict(
            i=rng.uniform(-3, 3), x=rng.choice((stop_m, stop_m * 0.9999)),
            v=rng.choice((0.0, -0.0, rng.uniform(-2, 2))), a=rng.uniform(-40, 40),
            u=rng.uniform(-40, 40), stop=50 * rng.randint(1, 30),
            blocked=(19.0, rng.choice((0.0, 20.0)), 0.9608, 0.0049),
        )  # fmt: skip
        force = rng.uniform(-30, 30)
        loads = (None, lambda t_s, x_m, v_m_s, f=force: f - 10.0 * v_m_s)
        load = rng.choice(loads)
        assert_same(
            "current_periods",
            current_args(**state, reference=rng.uniform(-3, 3), load=load),
        )
        assert_same("voltage_periods", voltage_args(**state, c=rng.uniform(-48, 48), load=load))
    for stop_m in (-0.15, 0.15):  # K_F i - k x + F == 0 exactly: blocked on both stops
        args = dict(i=1.0, x=stop_m, v=0.0, blocked=(19.0, 0.0, 0.9608, 0.0049))
        zero = lambda t_s, x_m, v_m_s: -19.0  # noqa: E731
        result = assert_same("voltage_periods", voltage_args(**args, c=0.0, stop=50, load=zero))
        assert result[1][2] == struct.pack("<d", stop_m)  # x stays on the stop


@needs_native
def test_a_load_s_affine_law_gives_the_same_bits_in_both_forms():
    """A load given as (callable, lo, hi, kx, x0, kv) (pwm.load_force): the law inside
    [lo, hi), the callable outside, edges on exact PWM instants; a malformed tuple raises
    alike."""
    rng = random.Random(17)

    def load(t_s, x_m, v_m_s):
        return -20.0 * x_m + 2.0 * math.sin(3.0 * t_s) - 5.0 * v_m_s

    for _ in range(300):
        lo = rng.choice((0.0, 50 * rng.randint(0, 10) * 1e-6, rng.uniform(0, 1e-3)))
        hi = rng.choice((math.inf, lo + 50 * rng.randint(0, 10) * 1e-6, rng.uniform(0, 1e-3)))
        law = (load, lo, hi, rng.uniform(-2e4, 0), rng.uniform(-0.1, 0.1), rng.uniform(0, 400))
        state = dict(
            i=rng.uniform(-3, 3), x=rng.uniform(-0.1, 0.1), v=rng.choice((0.0, -0.0, 0.3)),
            a=rng.uniform(-40, 40), u=rng.uniform(-40, 40), stop=50 * rng.randint(0, 30),
        )  # fmt: skip
        assert_same("current_periods", current_args(**state, reference=0.5, load=law))
        assert_same("voltage_periods", voltage_args(**state, c=rng.uniform(-48, 48), load=law))
        x, v = state["x"], state["v"]
        inside = 0.0 + (law[3] * (x - law[4]) - law[5] * v)
        assert pwm.load_force(law, lo, x, v) == (inside if lo < hi else load(lo, x, v))
    for bad in ((load, 0.0, 1.0), (load, 0.0, 1.0, "k", 0.0, 0.0)):
        assert assert_same("voltage_periods", voltage_args(load=bad))[0] == "raised"


@needs_native
def test_the_held_bound_margin_decides_alike_at_its_edge():
    """A bound exactly at the level, and one ulp on each side of it."""
    w = (1.0, 0.0, 0.0, 8.0, 8.0, 0.0)  # base = R i = 8: the tied columns vanish
    bounds = ((2.0, 0.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 6)
    level = 2.0 * pwm.BOUND_MARGIN  # the bound 2.0 times the margin, no slack
    for trip in (math.nextafter(level, 0.0), level, math.nextafter(level, 9.0)):
        result = assert_same("held_bound", (w, bounds, (0.0, 0.0), [], 8.0, 19.0, trip, 48.0))
        assert result[1][1][1] == (trip <= level)


@needs_native
def test_non_finite_values_and_the_load_s_errors_raise_alike():
    # round() of NaN raises ValueError, of an infinity OverflowError: in both forms
    assert assert_same("current_periods", current_args(math.nan)) == ("raised", ValueError)
    assert assert_same("current_periods", current_args(math.inf)) == ("raised", OverflowError)
    assert assert_same("current_periods", current_args(reference=math.nan))[1] is ValueError

    def failing(t_s, x_m, v_m_s):
        raise RuntimeError("world broke")

    for name, args in (
        ("current_periods", current_args(load=failing)),
        ("voltage_periods", voltage_args(load=failing)),
    ):
        assert assert_same(name, args) == ("raised", RuntimeError)
        with pytest.raises(RuntimeError, match="world broke"):
            getattr(native_pwm, name)(*args)
    # a load that returns an int, or a non-number
    assert assert_same("voltage_periods", voltage_args(load=lambda t, x, v: 3))[0] == "ok"
    assert assert_same("voltage_periods", voltage_args(load=lambda t, x, v: "3")) == (
        "raised",
        TypeError,
    )
    with pytest.raises(TypeError):
        native_pwm.voltage_periods(1, 2, 3)


def _form_in_subprocess(pure: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "HIL_PURE_PYTHON"}
    if pure is not None:
        env["HIL_PURE_PYTHON"] = pure
    env["PYTHONPATH"] = str(ROOT)
    code = (
        "from devices.bldc import pwm; from hil import native; "
        "print(pwm.KERNEL.__name__); print(native.summary())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_hil_pure_python_selects_the_python_form():
    out = _form_in_subprocess("1")
    assert out.splitlines()[0] == "devices.bldc.pwm"
    assert "devices.bldc._pwm: pure Python (HIL_PURE_PYTHON is set)" in out


@needs_native
def test_without_hil_pure_python_the_built_kernel_runs():
    for pure in (None, "0", ""):
        out = _form_in_subprocess(pure)
        assert out.splitlines() == ["devices.bldc._pwm", "devices.bldc._pwm: native"]


def test_the_profile_table_names_the_kernel_forms():
    """``hil run --profile`` prints ``ProfileReport.table()``: its last line says which form
    of each compiled kernel ran."""
    from hil.profile import ProfileReport

    table = ProfileReport(
        cycles=10,
        layers={"bldc_drive firmware": 5.0},
        total_us=6.0,
        unattributed_us=1.0,
        calls_per_cycle=3.0,
        wrapper_ns=50.0,
    ).table()
    last = table.splitlines()[-1]
    assert last.startswith("(compiled kernels, hil.native: ")
    assert "devices.bldc._pwm: " in last  # loaded with the drive (devices.bldc.pwm)
