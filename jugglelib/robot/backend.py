"""The robot side of the server: the :class:`RobotBackend` interface a lab implements once, and the pure
pieces every backend shares (references sampled at the control rate, the slow move, the tracking check).

The server (:mod:`jugglelib.robot.server`) does everything that does not touch hardware: the protocol,
the lease, authentication, the idempotency store, the safety check of every trajectory, the start check,
and turning a policy or a move into a :class:`Reference` sampled every control step. A backend only
follows such a reference in its real-time loop, watches the tracking error, holds, and reports its state:

* :meth:`RobotBackend.run` -- follow ``reference`` (q_ref, qd_ref at t_k = k dt), abort to hold when
  ``abort`` is set or max_j |q_j - q_ref_j| exceeds ``tracking_limit``; return the :class:`RunLog`.
* :meth:`RobotBackend.hold` -- command the current position at zero velocity (any thread, at once).
* :meth:`RobotBackend.state` -- the latest measured (time, q, qd) (any thread).

:class:`jugglelib.robot.sim_backend.SimBackend` is the MuJoCo twin; a lab's backend wraps its controller.
"""

from __future__ import annotations

import abc
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from jugglelib.policy import JugglingPolicy
from jugglelib.robot.protocol import RolloutKey
from jugglelib.wam import JOINT_NAMES

ReferenceFunction = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, eq=False)
class Reference:
    """A joint reference sampled every control step, t_k = k dt for k = 0 .. n-1 (rad, rad/s).

    ``function`` is the continuous reference t (s, 1-D) -> (q, qd), for a backend that needs values between
    the samples; ``q[k], qd[k] == function(k dt)``.
    """

    dt: float
    q: np.ndarray  # (n, 4) rad
    qd: np.ndarray  # (n, 4) rad/s
    function: ReferenceFunction

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    @property
    def duration(self) -> float:
        """Time (s) of the last sample."""
        return (self.n - 1) * self.dt

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.n) * self.dt

    @classmethod
    def sampled(cls, function: ReferenceFunction, end_time: float, dt: float) -> Reference:
        n = int(round(end_time / dt)) + 1
        q, qd = function(np.arange(n) * dt)
        for array in (q, qd):
            array.setflags(write=False)
        return cls(dt, q, qd, function)


@dataclass(frozen=True)
class JointState:
    time: float  # s, robot clock
    q: np.ndarray  # (4,) rad
    qd: np.ndarray  # (4,) rad/s


@dataclass(frozen=True)
class RunLog:
    """What a backend reports after following a reference (arrays cover the steps actually run)."""

    t: np.ndarray  # (n,) s, from the start of the run
    q: np.ndarray  # (n, 4) rad, measured
    qd: np.ndarray  # (n, 4) rad/s, measured
    q_ref: np.ndarray  # (n, 4) rad, commanded
    qd_ref: np.ndarray  # (n, 4) rad/s, commanded
    aborted: str | None = None  # why the run stopped early (None: it ran to its end)
    ball_t: np.ndarray | None = None  # (m,) s, ball observations (rollouts, where observed)
    ball_position: np.ndarray | None = None  # (m, 2, 3) m, NaN where unseen
    release_time: float | None = None  # s, ball 2's release on the run's clock, when the backend knows it

    @classmethod
    def empty(cls, reference: Reference) -> RunLog:
        """The log of a run that never started (aborted before its first step): no rows, nothing moved."""
        rows = np.empty((0, reference.q.shape[1]))
        return cls(
            np.empty(0), rows, rows.copy(), rows.copy(), rows.copy(), aborted="aborted before it started"
        )

    @property
    def tracking_error(self) -> float:
        """Largest |q - q_ref| (rad) over the run's joints and steps (0 for an empty run)."""
        return float(np.max(np.abs(self.q - self.q_ref))) if len(self.t) else 0.0


class AbortSignal(threading.Event):
    """Set by the server to stop a run early; ``reason`` says why (stop, hold, client lost, shutdown)."""

    def __init__(self) -> None:
        super().__init__()
        self.reason: str | None = None

    def abort(self, reason: str) -> None:
        if not self.is_set():
            self.reason = reason
            self.set()


class RobotFault(RuntimeError):
    """Raised by a backend whose robot faulted (it holds, or is stopped by its own safety layer)."""


class RobotBackend(abc.ABC):
    """The hardware side of the robot server; see the module docstring. Implementations must be
    thread-safe in :meth:`state`, :meth:`hold` and :attr:`fault`: the server calls them from its other
    threads while :meth:`run` or :meth:`idle` runs on the worker thread."""

    kind: str = "robot"  # reported in hello: "sim" for the twin
    robot_id: str = "robot"
    control_dt: float = 0.002  # s, the real-time loop period
    speed: float = 1.0  # robot-time seconds per wall-clock second (inf: the twin unpaced)
    steps_when_idle: bool = False  # True: the server calls idle() whenever no job runs

    @abc.abstractmethod
    def state(self) -> JointState:
        """The latest measured state."""

    @abc.abstractmethod
    def run(
        self,
        reference: Reference,
        *,
        abort: AbortSignal,
        tracking_limit: float,
        rollout: RolloutKey | None = None,
    ) -> RunLog:
        """Follow ``reference`` from its first sample (the arm is there, at rest), blocking until it ends or
        aborts, then hold. ``rollout`` is the key of a juggling rollout (None for a move): the backend
        records the balls during it."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Hold the current position at zero velocity, at once."""

    @property
    def fault(self) -> str | None:
        """Why the robot is faulted, or None."""
        return None

    def idle(self, seconds: float) -> None:
        """Called by the server's worker when no job runs (only if :attr:`steps_when_idle`)."""
        time.sleep(seconds)

    def close(self) -> None:  # noqa: B027  (optional hook: most backends have nothing to release)
        """Release the hardware (the server calls it last, after a final hold)."""


# --------------------------------------------------------------------------------------------------
# Pure helpers
# --------------------------------------------------------------------------------------------------


def end_time(policy: JugglingPolicy, duration: float) -> float:
    """Where a run of ``policy`` for ``duration`` (s) ends: the first via point at or after ``duration``.

    Via points of the paper's reduced view have zero velocity, so the reference comes to rest there and
    the hold that follows starts without a jump in the commanded velocity.
    """
    knots = policy.segments.start_times[:5]  # start of hold, stroke_1 .. start of the last stroke segment
    entry = np.append(knots, policy.cycle_start_time)[1:]
    candidates = entry[entry >= duration - 1e-12]
    if candidates.size:
        return float(candidates[0])
    start = (
        policy.cycle_start_time
        + math.floor((duration - policy.cycle_start_time) / policy.period) * policy.period
    )
    cycle = start + np.concatenate([[0.0], np.cumsum(policy.cycle_durations)])  # the last is start + period
    return float(cycle[np.argmax(cycle >= duration - 1e-12)])


def policy_reference(policy: JugglingPolicy, duration: float, dt: float) -> Reference:
    """The policy's reference sampled every ``dt`` up to :func:`end_time`."""

    def function(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, qd, _ = policy.reference(t)
        return q, qd

    return Reference.sampled(function, end_time(policy, duration), dt)


#: Peaks of the minimum-jerk profile s(u) = 10u^3 - 15u^4 + 6u^5 on u in [0, 1]: max s' and max |s''|.
_MIN_JERK_PEAK_VELOCITY = 1.875
_MIN_JERK_PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)


def move_duration(q0, q1, max_velocity: float, max_acceleration: float, dt: float) -> float:
    """Shortest duration (s, a multiple of dt, at least 2 dt) of a minimum-jerk move q0 -> q1 that keeps
    |qd| <= max_velocity (rad/s) and |qdd| <= max_acceleration (rad/s^2) on every joint.

    With T the duration and D = |q1 - q0|: peak velocity 1.875 D / T, peak acceleration 5.774 D / T^2.
    """
    distance = float(np.max(np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float))))
    T = max(
        _MIN_JERK_PEAK_VELOCITY * distance / max_velocity,
        math.sqrt(_MIN_JERK_PEAK_ACCELERATION * distance / max_acceleration),
        2 * dt,
    )
    return math.ceil(T / dt - 1e-9) * dt


def move_reference(
    q0, q1, max_velocity: float, max_acceleration: float, dt: float, settle: float = 0.0
) -> Reference:
    """Minimum-jerk move from rest at ``q0`` to rest at ``q1`` (rad), straight in joint space, then
    ``settle`` s holding ``q1`` so the lagging PD arm comes to rest there.

    q(t) = q0 + (q1 - q0) s(t/T), s(u) = 10u^3 - 15u^4 + 6u^5; T from :func:`move_duration`. The path
    stays inside the joint box spanned by q0 and q1.
    """
    q0 = np.array(q0, dtype=float)
    delta = np.array(q1, dtype=float) - q0
    T = move_duration(q0, q0 + delta, max_velocity, max_acceleration, dt)

    def function(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.clip(np.asarray(t, dtype=float) / T, 0.0, 1.0)[:, None]
        s = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
        ds = 30.0 * u**2 * (1.0 - u) ** 2 / T
        return q0 + delta * s, delta * ds

    return Reference.sampled(function, T + settle, dt)


def tracking_abort_reason(error: np.ndarray, t: float, limit: float) -> str:
    """Why a run aborts: the joint with the largest |q - q_ref| (rad) at time t (s) above ``limit``."""
    j = int(np.argmax(np.abs(error)))
    return (
        f"tracking error {abs(float(error[j])):.4f} rad on {JOINT_NAMES[j]} at t = {t:.3f} s exceeds the "
        f"limit {limit:g} rad; the arm holds"
    )
