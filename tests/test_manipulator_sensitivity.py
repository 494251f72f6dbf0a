"""Sensitivity analysis (controllers/manipulator_sensitivity.py): the model's maxima pinned,
the linear prediction against 14 finite-difference re-simulations, and the source's
qualitative claims checked one by one (confirmed ones asserted, the others asserted false)."""

import numpy as np
import pytest

from controllers import manipulator_sensitivity as ms

NAMES = ms.PARAMETERS
# normalised maxima S_jk (dp = 5 %), servo reading B, step theta = (1.0, 0.0) rad;
# printed by: python -m controllers.manipulator_sensitivity
PINNED = {
    "joint1": dict(
        zip(NAMES, (2.716e-04, 1.948e-04, 3.895e-04, 7.611e-04, 7.197e-05, 1.832e-04, 5.237e-04))
    ),
    "joint2": dict(zip(NAMES, (6.790e-04, 6.074e-04, 9.738e-04, 3.203e-03, 0.0, 0.0, 0.0))),
}


@pytest.fixture(scope="module")
def servo():
    return ms.sensitivity()


@pytest.fixture(scope="module")
def bare():
    return ms.sensitivity(servo=False)


def test_maxima_as_computed(servo):
    table = servo.table()
    for joint, row in PINNED.items():
        for name, want in row.items():
            if want == 0.0:  # structurally zero: joint 2 is decoupled from alpha0/alpha1/lambda
                assert table[joint][name] < 1e-9
            else:
                assert table[joint][name] == pytest.approx(want, rel=2e-3)


def test_linear_prediction_matches_finite_difference_resimulation(servo):
    """14 runs at +-5 %. The central difference (x(p+dp) - x(p-dp))/2 differs from Z dp by
    the cubic term, O((5 %)^2) ~ 0.25 % times the curvature; measured <= 0.25 %. Allowed
    1 % relative, plus 1e-9 absolute for the structural zeros (solver tolerance)."""
    fd = ms.finite_difference_check(servo)
    lin = servo.maxima()
    assert np.all(np.abs(fd - lin) <= 1e-2 * lin + 1e-9)


def test_source_claims_the_model_confirms(servo, bare):
    for result in (servo, bare):
        s = result.maxima()
        k = {n: i for i, n in enumerate(NAMES)}
        # l_c2 more than l_c1, per joint
        assert np.all(s[:, k["l_c2"]] > s[:, k["l_c1"]])
        # link 2 is the more sensitive link to every mechanical parameter
        for name in ("m_c1", "m_c2", "l_c1", "l_c2"):
            assert s[1, k[name]] > s[0, k[name]]
    # the servo cuts every sensitivity that is not structurally zero
    assert np.all((servo.maxima() < bare.maxima()) | (servo.maxima() < 1e-9))


def test_source_claims_the_model_does_not_confirm(servo, bare):
    k = {n: i for i, n in enumerate(NAMES)}
    for result in (servo, bare):
        s = result.maxima()
        # "max d theta1 from m_c2 7.13e-2 rad (7.1 %)": the model gives 100x less or more
        assert s[0, k["m_c2"]] < 1e-2
        # "link 1 most sensitive to m_c2": it is not (l_c2 with the servo, alpha0 without)
        assert int(np.argmax(s[0])) != k["m_c2"]
        # "m_c2 more than m_c1": not for a joint-1 step (m_c1 moves both joints more)
        assert s[0, k["m_c2"]] < s[0, k["m_c1"]] and s[1, k["m_c2"]] < s[1, k["m_c1"]]
        # "link 2 most sensitive to alpha0, ~2.5x m_c2": joint 2 does not see alpha0 at all
        assert s[1, k["alpha0"]] < 1e-9
    assert int(np.argmax(servo.maxima()[0])) == k["l_c2"]
    assert int(np.argmax(bare.maxima()[0])) == k["alpha0"]
