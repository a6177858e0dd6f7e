"""The paper's binary reward and the catch count, as pure functions of ball heights and distances.

Reward (paper, eq. for r_t): 1 per step while **both** balls are at least ``MIN_BALL_HEIGHT`` above the
floor, else 0. The episodic return is the juggling duration: the time until that first fails, capped at
the episode length. Ball height is the height of the ball's centre (m, floor at z = 0).

A **catch** is a ball arriving in the funnel after a flight. Each ball is classified every step by the
distance d of its centre from the ball seat (the resting ball's centre in the funnel):

* caught, when d < ``CATCH_DISTANCE`` (in the funnel, near its centre);
* away, when d > ``FLIGHT_DISTANCE`` (out of the funnel: beyond its rim);
* in between it keeps its previous class (hysteresis, so a ball sliding in the funnel is not counted twice).

Every change from away to caught is one catch. Ball 1 starts caught (seated), ball 2 away (at the launcher).

These definitions live here only; :mod:`jugglelib.sim` and the tracking code import them.
"""

from __future__ import annotations

import numpy as np

MIN_BALL_HEIGHT = 0.6  # m, the paper's juggling criterion: both balls at least 60 cm above the floor
CATCH_DISTANCE = 0.02  # m, ball centre within 2 cm of the ball seat: caught (a seated ball sits at ~0)
FLIGHT_DISTANCE = 0.10  # m, beyond the funnel rim (a ball on the rim is ~0.087 m from the seat): away

CAUGHT = 1
AWAY = -1


def juggling(heights) -> np.ndarray:
    """Step reward r_t in {False, True}: every ball's centre at least ``MIN_BALL_HEIGHT`` (m) high.

    ``heights`` (..., n_balls) in m; returns a bool array of shape (...). NaN heights count as failing.
    """
    heights = np.asarray(heights, dtype=float)
    return np.all(heights >= MIN_BALL_HEIGHT, axis=-1)


def first_failure(heights) -> np.ndarray:
    """Index of the first step whose reward is 0, or the number of steps if none: (..., n_steps, n_balls) -> (...)."""
    ok = juggling(heights)
    failed = ~ok
    return np.where(failed.any(axis=-1), failed.argmax(axis=-1), ok.shape[-1])


def juggling_duration(heights, dt: float) -> np.ndarray:
    """Episodic return (s): dt times the number of leading steps with reward 1.

    ``heights`` (..., n_steps, n_balls) are the ball heights at t_k = k dt, k = 0..n_steps-1; the return is
    capped at n_steps * dt, the episode length.

    >>> import numpy as np
    >>> heights = np.array([[1.2, 2.0], [1.0, 1.5], [0.59, 1.1], [1.0, 1.0]])  # ball 1 below 0.6 m at k = 2
    >>> float(juggling_duration(heights, dt=0.002))  # two leading steps of reward 1
    0.004
    """
    return first_failure(heights) * float(dt)


def ball_class(distances) -> np.ndarray:
    """Per-step class of each ball from its distance (m) to the ball seat: CAUGHT (1), AWAY (-1) or 0 (in between)."""
    d = np.asarray(distances, dtype=float)
    return np.where(d < CATCH_DISTANCE, CAUGHT, np.where(d > FLIGHT_DISTANCE, AWAY, 0)).astype(np.int8)


def count_catches(distances, previous, valid=None) -> tuple[np.ndarray, np.ndarray]:
    """Catches in a stretch of steps, with the hysteresis carried in from the previous stretch.

    ``distances`` (..., n_steps) of one ball (m); ``previous`` (...) its class before the stretch
    (CAUGHT or AWAY); ``valid`` (..., n_steps) optional bool mask, False on steps that must not count
    (after the episode ended). Returns (number of away -> caught changes, class after the stretch).
    """
    cls = ball_class(distances)
    previous = np.asarray(previous, dtype=np.int8)
    if valid is not None:
        cls = np.where(valid, cls, 0).astype(np.int8)
    cls = np.concatenate([previous[..., None], cls], axis=-1)
    steps = np.arange(cls.shape[-1])
    last_known = np.maximum.accumulate(np.where(cls != 0, steps, 0), axis=-1)
    held = np.take_along_axis(cls, last_known, axis=-1)  # forward-filled class, held[..., 0] = previous
    catches = np.sum((held[..., :-1] == AWAY) & (held[..., 1:] == CAUGHT), axis=-1)
    return catches, held[..., -1]
