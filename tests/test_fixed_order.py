"""The fixed-order helpers per-cycle code uses instead of BLAS (same bits on every CPU)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from devices.plants._fixed_order import dot, inverse, matvec

ROOT = Path(__file__).resolve().parents[1]


def test_the_device_and_the_controller_copies_are_identical():
    assert (ROOT / "devices/plants/_fixed_order.py").read_text() == (
        ROOT / "controllers/_fixed_order.py"
    ).read_text()


def test_matvec_sums_each_row_left_to_right():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((9, 6))
    a[2, 3] = 0.0
    x = rng.standard_normal(6).tolist()
    expected = []
    for row in a.tolist():
        total = row[0] * x[0]
        for v, xj in zip(row[1:], x[1:]):
            total = total + v * xj
        expected.append(total)
    assert matvec(a)(x) == tuple(expected)
    np.testing.assert_allclose(matvec(a)(x), a @ np.array(x), rtol=1e-14, atol=1e-14)


def test_matvec_order_is_fixed_not_correctly_rounded():
    assert matvec([[1.0, 1e16, -1e16]])([1.0, 1.0, 1.0]) == (0.0,)  # (1 + 1e16) - 1e16


def test_matvec_takes_the_matrix_at_construction_and_rejects_non_finite_entries():
    a = np.eye(2)
    product = matvec(a)
    a[0, 0] = 5.0
    assert product([2.0, 3.0]) == (2.0, 3.0)
    assert matvec([[0.0, 0.0]])([1.0, 2.0]) == (0.0,)
    with pytest.raises(ValueError, match="finite"):
        matvec([[1.0, float("nan")]])


def test_dot_is_left_to_right():
    assert dot([1e16, 1.0, -1e16], [1.0, 1.0, 1.0]) == 0.0
    assert dot([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]) == 32.0


def test_inverse_of_a_well_conditioned_matrix_and_a_singular_one():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((6, 6)) + 6.0 * np.eye(6)
    np.testing.assert_allclose(np.array(inverse(a)) @ a, np.eye(6), atol=1e-13)
    with pytest.raises(ValueError, match="singular"):
        inverse([[1.0, 2.0], [2.0, 4.0]])
