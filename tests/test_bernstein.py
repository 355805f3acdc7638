"""Bernstein bases and the seed fit of the planner (autopath_data.planner.bernstein)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly

from autopath_data.planner.bernstein import (
    BernsteinBasis,
    bernstein,
    bernstein_matrices,
    resample_by_arclength,
)


@pytest.mark.parametrize("degree", [0, 1, 3, 7, 10])
def test_least_squares_reproduces_polynomials_up_to_the_order(degree):
    """A polynomial of degree <= 10 (monomial coefficients, numpy's own evaluation) sampled on
    the 50-point grid of a 4 s horizon is fitted exactly: values, velocities and accelerations
    at the samples and between them agree to 1e-9."""
    basis = BernsteinBasis(order=10, points=50, horizon=4.0)
    rng = np.random.default_rng(degree)
    coef = rng.uniform(-1, 1, (degree + 1, 2)) / 4.0 ** np.arange(degree + 1)[:, None]
    t = basis.times
    samples = np.stack([npoly.polyval(t, coef[:, d]) for d in range(2)], -1)
    c = basis.fit(samples)
    assert np.abs(basis.evaluate(c) - samples).max() < 1e-9
    fine = np.linspace(0.0, 4.0, 173)
    p, pd, pdd = bernstein_matrices(10, fine, 4.0)
    for mat, k in ((p, 0), (pd, 1), (pdd, 2)):
        want = np.stack([npoly.polyval(fine, npoly.polyder(coef[:, d], k)) for d in range(2)], -1)
        assert np.abs(mat @ c - want).max() < 1e-9


def test_basis_is_a_partition_of_unity_with_end_point_interpolation():
    u = np.linspace(0, 1, 33)
    b = bernstein(10, u)
    assert np.allclose(b.sum(1), 1.0, atol=1e-14)
    assert b[0, 0] == 1.0 and b[-1, -1] == 1.0
    p, pd, _ = bernstein_matrices(10, np.array([0.0, 4.0]), 4.0)
    c = np.arange(11.0)[:, None]  # x(0) = c_0, x(T) = c_n, x'(0) = n (c_1 - c_0) / T
    assert (p @ c)[:, 0].tolist() == [0.0, 10.0]
    assert np.isclose((pd @ c)[0, 0], 10 * 1.0 / 4.0)


def test_resample_by_arclength_spaces_points_evenly():
    # an L-shaped polyline 1 m + 2 m, unevenly sampled, and a degenerate (zero-length) one
    a = np.array([[0, 0], [0.2, 0], [1, 0], [1, 1.5], [1, 2]], float)
    b = np.zeros((5, 2))
    out, length = resample_by_arclength(np.stack([a, b]), 7)
    assert np.allclose(length, [3.0, 0.0])
    want = np.array([[0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1], [1, 1.5], [1, 2]])
    assert np.allclose(out[0], want, atol=1e-9)
    assert np.allclose(out[1], 0.0)
    # with a reach: the first 1.5 m of the L-shaped path, 7 points 0.25 m apart
    out, length = resample_by_arclength(np.stack([a, b]), 7, reach=1.5)
    assert np.allclose(length, [1.5, 0.0])
    want = np.array([[0, 0], [0.25, 0], [0.5, 0], [0.75, 0], [1, 0], [1, 0.25], [1, 0.5]])
    assert np.allclose(out[0], want, atol=1e-9)
    assert np.allclose(out[1], 0.0)
