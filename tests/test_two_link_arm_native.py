"""The two-link arm's compiled RK4 sub-steps (devices/plants/_two_link_arm.c) against the
pure-Python form (devices.plants.two_link_arm.rk4_steps), bit for bit, and the switch.

1. Random states, torques, payloads, friction, sub-step counts and lengths, and the
   edges (signed zeros, NaN, infinities, no sub-step): every returned float has the same
   IEEE bytes in both forms, and where the Python form raises, the kernel raises alike.
2. An arm stepped 2000 times by each form ends in the same bits.
3. ``HIL_PURE_PYTHON=1`` selects the Python form (a subprocess: the form is chosen at
   import), and ``hil.native`` names the kernel.
"""

from __future__ import annotations

import importlib
import math
import os
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from devices.plants import two_link_arm as tla

ROOT = Path(__file__).resolve().parents[1]
try:
    native = importlib.import_module("devices.plants._two_link_arm")
    NOT_BUILT = ""
except ImportError as error:  # the kernel is optional (setup.py)
    native, NOT_BUILT = None, str(error)

needs_native = pytest.mark.skipif(
    native is None, reason=f"devices.plants._two_link_arm is not built: {NOT_BUILT}"
)


def _bits(values):
    return tuple(struct.pack("<d", v) for v in values)


def _random_args(rng: random.Random):
    params = tla.TwoLinkArmParameters(
        payload_kg=rng.choice([0.0, 1.0, 7.0]),
        friction_nms=rng.choice([(0.0, 0.0), (0.5, 0.2), (0, 0)]),
        m_c1=rng.uniform(4.0, 6.0),
        l_c2=rng.uniform(0.3, 0.7),
    )
    a, b, c2, g1, g2 = tla._lumped(params)
    f1, f2 = params.friction_nms
    state = [rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0)]
    state += [rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0)]
    tau = [rng.uniform(-300.0, 300.0), rng.uniform(-300.0, 300.0)]
    n = rng.choice([1, 2, 4, 4, 14])
    h = rng.choice([2.5e-4, 1e-3 / 3, 1e-5, 5e-3])
    return (a, b, c2, g1, g2, f1, f2, *state, *tau, n, h)


@needs_native
def test_kernel_gives_the_python_forms_bits_on_random_arguments():
    rng = random.Random(18)
    for _ in range(3000):
        args = _random_args(rng)
        assert _bits(native.rk4_steps(*args)) == _bits(tla.rk4_steps(*args)), args


@needs_native
@pytest.mark.parametrize(
    "edit",
    [
        {11: -0.0, 12: 0.0, 9: -0.0, 10: 0.0},  # signed zeros in torques and velocities
        {7: 0.0, 8: -0.0, 9: 0.0, 10: -0.0, 11: -0.0, 12: -0.0},
        {9: math.nan},
        {11: math.inf, 12: -math.inf},  # cos of an infinity: ValueError in both
        {8: 1e300, 10: 1e200},  # overflow to inf inside the stages
        {8: math.nan, 11: math.inf},  # nan and inf together
        {1: 0.0, 2: 0.0},  # det = 0: ZeroDivisionError in both
        {13: 0},  # no sub-step: the state as given
    ],
)
def test_kernel_gives_the_python_forms_bits_at_the_edges(edit):
    args = list(_random_args(random.Random(3)))
    for index, value in edit.items():
        args[index] = value
    # NaN: the same bytes (sign and payload) in both forms; an error: the same one
    assert _outcome(native.rk4_steps, args) == _outcome(tla.rk4_steps, args)


def _outcome(form, args):
    try:
        return _bits(form(*args))
    except (ValueError, ZeroDivisionError) as error:
        return type(error), str(error)


@needs_native
def test_kernel_checks_its_arguments():
    args = _random_args(random.Random(4))
    with pytest.raises(TypeError):
        native.rk4_steps(*args[:-1])
    with pytest.raises(TypeError):
        native.rk4_steps(*args[:7], "x", *args[8:])
    with pytest.raises(TypeError):
        native.rk4_steps(*args[:13], 4.0, args[14])  # n is an int, as range(n) needs


@needs_native
def test_an_arm_stepped_by_each_form_ends_in_the_same_bits(monkeypatch):
    def run():
        arm = tla.TwoLinkArm(tla.TwoLinkArmParameters(payload_kg=1.0), theta=(-1.5, 0.2))
        for k in range(2000):
            arm.step(1e-3, (60.0 * math.sin(k * 1e-2), -20.0 + k * 1e-2))
        return (*arm.theta, *arm.omega)

    assert tla.KERNEL is native  # the built kernel is what the arm runs
    compiled = run()
    monkeypatch.setattr(tla, "KERNEL", tla)
    assert _bits(run()) == _bits(compiled)


def test_pure_python_switch_selects_the_python_form():
    code = (
        "from devices.plants import two_link_arm as t; from hil import native; "
        "print(t.KERNEL is t, native.FORMS['devices.plants._two_link_arm'])"
    )
    env = dict(os.environ, HIL_PURE_PYTHON="1", PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split()[0] == "True"
    assert "HIL_PURE_PYTHON" in out.stdout
