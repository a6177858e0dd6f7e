"""Cubic Hermite segments: the corrected coefficients against scipy's CubicHermiteSpline."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.interpolate import CubicHermiteSpline

from jugglelib import spline

finite = st.floats(-5, 5, allow_nan=False)
duration = st.floats(0.01, 2.0)


@given(finite, finite, finite, finite, duration)
def test_segment_hits_both_via_points(q0, qd0, q1, qd1, T):
    c = spline.hermite_coefficients(q0, qd0, q1, qd1, T)
    q, qd, _ = spline.evaluate(c, np.array([0.0, T]))
    scale = 1 + abs(q0) + abs(q1) + T * (abs(qd0) + abs(qd1))
    np.testing.assert_allclose(q, [q0, q1], atol=1e-12 * scale / min(T, 1))
    np.testing.assert_allclose(qd, [qd0, qd1], atol=1e-11 * scale / min(T, 1) ** 2)


@given(finite, finite, finite, finite, duration)
def test_matches_scipy_cubic_hermite(q0, qd0, q1, qd1, T):
    reference = CubicHermiteSpline([0.0, T], [q0, q1], [qd0, qd1])
    tau = np.linspace(0.0, T, 37)
    q, qd, qdd = spline.evaluate(spline.hermite_coefficients(q0, qd0, q1, qd1, T), tau)
    scale = 1 + abs(q0) + abs(q1) + T * (abs(qd0) + abs(qd1))
    np.testing.assert_allclose(q, reference(tau), atol=1e-11 * scale)
    np.testing.assert_allclose(qd, reference(tau, 1), atol=1e-10 * scale / T)
    np.testing.assert_allclose(qdd, reference(tau, 2), atol=1e-9 * scale / T**2)


def test_papers_printed_coefficients_miss_the_end_point():
    """The paper multiplies a2, a3 by t^2, t^3; those cubics do not reach q1 (the typo this module fixes)."""
    q0, qd0, q1, qd1, T = 0.92, 0.0, 1.12, 0.0, 0.1
    a2 = 3 * (q1 - q0) * T**2 - (qd1 + 2 * qd0) * T
    a3 = 2 * (q0 - q1) * T**3 + (qd1 + qd0) * T**2
    printed_end = q0 + qd0 * T + a2 * T**2 + a3 * T**3
    assert abs(printed_end - q1) > 0.19
    q, _, _ = spline.evaluate(spline.hermite_coefficients(q0, qd0, q1, qd1, T), T)
    assert abs(q - q1) < 1e-12


def test_broadcasts_over_segments_and_joints_without_touching_inputs():
    rng = np.random.default_rng(0)
    q0, qd0, q1, qd1 = (rng.normal(size=(5, 4)) for _ in range(4))
    T = rng.uniform(0.1, 1.0, size=(5, 1))
    copies = [a.copy() for a in (q0, qd0, q1, qd1, T)]
    c = spline.hermite_coefficients(q0, qd0, q1, qd1, T)
    assert c.shape == (5, 4, 4)
    for a, b in zip((q0, qd0, q1, qd1, T), copies, strict=True):
        np.testing.assert_array_equal(a, b)
