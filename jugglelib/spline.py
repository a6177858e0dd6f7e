"""Cubic Hermite segments between via points (the paper's spline, with its coefficients corrected).

A segment joins via point i, (q_i, qd_i), to via point i+1, (q_{i+1}, qd_{i+1}), in a duration t_i.
In local time tau in [0, t_i] (s):

    q(tau)   = a0 + a1 tau + a2 tau^2 + a3 tau^3                      [rad]
    qd(tau)  = a1 + 2 a2 tau + 3 a3 tau^2                             [rad/s]
    qdd(tau) = 2 a2 + 6 a3 tau                                        [rad/s^2]

    a0 = q_i
    a1 = qd_i
    a2 = 3 (q_{i+1} - q_i) / t_i^2 - (qd_{i+1} + 2 qd_i) / t_i
    a3 = 2 (q_i - q_{i+1}) / t_i^3 + (qd_{i+1} + qd_i) / t_i^2

The paper prints a2 and a3 multiplied by t_i^2 and t_i^3 instead of divided; with those the segment does
not reach q_{i+1}. These are the only coefficients that make q(0) = q_i, qd(0) = qd_i, q(t_i) = q_{i+1}
and qd(t_i) = qd_{i+1}, so consecutive segments join with continuous position and velocity (C1).

All functions broadcast over leading axes (segments, joints) and never modify their inputs.
"""

from __future__ import annotations

import numpy as np


def hermite_coefficients(q0, qd0, q1, qd1, duration) -> np.ndarray:
    """Coefficients (a0, a1, a2, a3) of the cubic from (q0, qd0) to (q1, qd1) in ``duration`` seconds.

    Inputs broadcast together; the result has the broadcast shape with a trailing axis of 4.

    >>> c = hermite_coefficients(0.0, 0.0, 1.0, 0.0, 0.5)  # from rest at 0 to rest at 1 rad in 0.5 s
    >>> q, qd, _ = evaluate(c, [0.0, 0.25, 0.5])
    >>> q.tolist(), qd.tolist()  # the ends are met; halfway, half the way at the peak speed 1.5 / 0.5
    ([0.0, 0.5, 1.0], [0.0, 3.0, 0.0])
    """
    q0, qd0, q1, qd1, t = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (q0, qd0, q1, qd1, duration))
    )
    a2 = 3.0 * (q1 - q0) / t**2 - (qd1 + 2.0 * qd0) / t
    a3 = 2.0 * (q0 - q1) / t**3 + (qd1 + qd0) / t**2
    return np.stack([q0, qd0, a2, a3], axis=-1)


def evaluate(coefficients, tau) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration of cubics with ``coefficients[..., 4]`` at local times ``tau``.

    ``tau`` broadcasts against ``coefficients[..., 0]``.
    """
    c = np.asarray(coefficients, dtype=float)
    a0, a1, a2, a3 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
    tau = np.asarray(tau, dtype=float)
    q = a0 + tau * (a1 + tau * (a2 + tau * a3))
    qd = a1 + tau * (2.0 * a2 + 3.0 * tau * a3)
    qdd = 2.0 * a2 + 6.0 * a3 * tau
    return q, qd, qdd
