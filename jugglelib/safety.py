"""Trajectory verification: the paper's "naive but sufficient" check, done exactly.

Every trajectory is checked before it can move anything. For each cubic segment (the hold, the 4 stroke
segments and one period of the cycle -- the cycle repeats, so one period covers all of it) and each joint,
the **true extrema** over the segment are computed in closed form, not by sampling:

* position  q(tau) = a0 + a1 tau + a2 tau^2 + a3 tau^3: at tau = 0, tau = T and the real roots in (0, T) of
  qd(tau) = a1 + 2 a2 tau + 3 a3 tau^2 = 0;
* velocity  qd(tau): at 0, T and the vertex tau = -a2 / (3 a3) when it lies in (0, T);
* acceleration qdd(tau) = 2 a2 + 6 a3 tau is linear: at 0 and T.

They are compared with :class:`Limits`: the joint box shrunk by a margin, |qd| <= velocity limit,
|qdd| <= acceleration limit, and every segment at least ``min_segment_duration`` long; all numbers finite.
Limits are data (defaults from :mod:`jugglelib.wam`, i.e. ``assets/wam4.json``), not constants in code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jugglelib.policy import JugglingPolicy
from jugglelib.validate import InputError, apart
from jugglelib.wam import JOINT_NAMES, N_JOINTS, wam4

QUANTITIES = ("position", "velocity", "acceleration")
UNITS = {"position": "rad", "velocity": "rad/s", "acceleration": "rad/s^2", "duration": "s"}


class LimitsError(InputError):
    """Limits given to the safety check are malformed."""


@dataclass(frozen=True, eq=False)
class Limits:
    """Joint limits of the safety check (rad, rad/s, rad/s^2, s); arrays are per joint in JOINT_NAMES order."""

    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    position_margin: float = 0.05
    min_segment_duration: float = 0.04

    def __post_init__(self) -> None:
        for name in ("position_lower", "position_upper", "velocity", "acceleration"):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != (N_JOINTS,) or not np.all(np.isfinite(value)):
                raise LimitsError(
                    f"limits.{name} must be {N_JOINTS} finite numbers, got {getattr(self, name)!r}"
                )
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for name in ("velocity", "acceleration"):
            if np.any(getattr(self, name) <= 0):
                raise LimitsError(f"limits.{name} must be > 0 for every joint, got {getattr(self, name)!r}")
        for name in ("position_margin", "min_segment_duration"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value >= 0):
                raise LimitsError(f"limits.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        lower, upper = self.safe_lower, self.safe_upper
        if np.any(lower >= upper):
            j = int(np.argmax(lower >= upper))
            raise LimitsError(
                f"limits: joint {JOINT_NAMES[j]} has an empty safe range [{lower[j]:.4g}, {upper[j]:.4g}] rad "
                f"after the margin of {self.position_margin} rad"
            )

    @classmethod
    def default(cls) -> Limits:
        """The WAM's published joint ranges and jugglelib's velocity/acceleration defaults (assets/wam4.json)."""
        spec = wam4()
        return cls(
            position_lower=spec.position_lower,
            position_upper=spec.position_upper,
            velocity=spec.velocity_limit,
            acceleration=spec.acceleration_limit,
            position_margin=spec.position_margin,
            min_segment_duration=spec.min_segment_duration,
        )

    @property
    def safe_lower(self) -> np.ndarray:
        """Lowest allowed position (rad): the joint's lower bound plus the margin."""
        return self.position_lower + self.position_margin

    @property
    def safe_upper(self) -> np.ndarray:
        """Highest allowed position (rad): the joint's upper bound minus the margin."""
        return self.position_upper - self.position_margin

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Limits) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))

    def to_dict(self) -> dict:
        """Plain-number form (JSON-ready); :meth:`from_dict` reads it back."""
        return {
            "position_lower": self.position_lower.tolist(),
            "position_upper": self.position_upper.tolist(),
            "velocity": self.velocity.tolist(),
            "acceleration": self.acceleration.tolist(),
            "position_margin": self.position_margin,
            "min_segment_duration": self.min_segment_duration,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Limits:
        """Limits from a mapping with the fields of :meth:`to_dict` (margin and minimum duration optional)."""
        if not isinstance(data, dict):
            raise LimitsError(f"limits must be a mapping, got {type(data).__name__}")
        missing = {"position_lower", "position_upper", "velocity", "acceleration"} - set(data)
        if missing:
            raise LimitsError(f"limits: missing field(s) {sorted(missing)}")
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


@dataclass(frozen=True)
class Violation:
    """One broken limit: which joint, segment and quantity, the value, the limit and when (s)."""

    joint: str
    segment: str
    quantity: str
    value: float
    limit: float
    time: float

    def describe(self) -> str:
        unit = UNITS[self.quantity]
        if self.quantity == "duration":
            return (
                f"segment {self.segment} lasts {self.value:.6g} s, shorter than the minimum "
                f"{self.limit:.6g} s (starts at t = {self.time:.4f} s)"
            )
        relation = "below the lower limit" if self.value < self.limit else "above the limit"
        value, limit = apart(self.value, self.limit)
        if self.quantity != "position":
            relation = "exceeds the limit"
            return (
                f"{self.joint} {self.quantity} |{value}| {unit} {relation} {limit} {unit} "
                f"in segment {self.segment} at t = {self.time:.4f} s"
            )
        return (
            f"{self.joint} position {value} {unit} is {relation} {limit} {unit} "
            f"(joint range with margin) in segment {self.segment} at t = {self.time:.4f} s"
        )


@dataclass(frozen=True)
class SegmentExtrema:
    """Extrema per segment and joint: ``minimum[s, j, k]`` for quantity k of QUANTITIES, with times (s)."""

    minimum: np.ndarray  # (S, 4, 3)
    maximum: np.ndarray  # (S, 4, 3)
    time_of_minimum: np.ndarray  # (S, 4, 3) s, global time
    time_of_maximum: np.ndarray  # (S, 4, 3) s, global time


@dataclass(frozen=True)
class SafetyReport:
    """Result of :func:`check`: the violations (empty when safe), the extrema and the limits used."""

    violations: tuple[Violation, ...]
    extrema: SegmentExtrema
    segment_labels: tuple[str, ...]
    limits: Limits

    @property
    def ok(self) -> bool:
        return not self.violations

    def describe(self) -> str:
        """The report in words, one line per violation."""
        if self.ok:
            return "safe: every segment stays within the joint range (with margin), velocity and acceleration limits"
        lines = [f"UNSAFE: {len(self.violations)} violation(s)"]
        lines += [f"- {v.describe()}" for v in self.violations]
        return "\n".join(lines)

    def peak(self, quantity: str) -> np.ndarray:
        """Largest |value| per joint of ``quantity`` over the whole pattern (rad, rad/s or rad/s^2)."""
        k = QUANTITIES.index(quantity)
        return np.maximum(np.abs(self.extrema.minimum[..., k]), np.abs(self.extrema.maximum[..., k])).max(
            axis=0
        )


class UnsafeTrajectoryError(InputError):
    """The trajectory breaks a limit; ``.report`` holds every violation."""

    def __init__(self, report: SafetyReport):
        self.report = report
        first = report.violations[:3]
        more = len(report.violations) - len(first)
        text = "; ".join(v.describe() for v in first) + (f"; and {more} more" if more > 0 else "")
        super().__init__(f"unsafe trajectory: {text}")


def _candidate_times(coefficients: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """Local times (S, J, 4) where q and qd can take their extrema: 0, T, the roots of qd and of qdd.

    Candidates outside [0, T] (or complex roots) are replaced by 0, which is always a candidate anyway.
    """
    a1, a2, a3 = coefficients[..., 1], coefficients[..., 2], coefficients[..., 3]
    T = np.broadcast_to(durations[:, None], a1.shape)
    # roots of 3 a3 tau^2 + 2 a2 tau + a1 = 0 (qd = 0): position extrema
    A, B, C = 3.0 * a3, 2.0 * a2, a1
    disc = B * B - 4.0 * A * C
    sqrt_disc = np.sqrt(np.where(disc >= 0, disc, 0.0))
    # numerically stable quadratic roots; fall back to the linear root where A == 0
    q_ = -0.5 * (B + np.copysign(sqrt_disc, B))
    with np.errstate(divide="ignore", invalid="ignore"):
        root1 = np.where(A != 0, q_ / A, np.where(B != 0, -C / B, 0.0))
        root2 = np.where(q_ != 0, C / q_, root1)
        vertex = np.where(a3 != 0, -a2 / (3.0 * a3), 0.0)  # qdd = 0: velocity extremum
    real = disc >= 0
    candidates = np.stack([np.where(real, root1, 0.0), np.where(real, root2, 0.0), vertex, T], axis=-1)
    inside = np.isfinite(candidates) & (candidates >= 0) & (candidates <= T[..., None])
    return np.where(inside, candidates, 0.0)


def segment_extrema(policy: JugglingPolicy) -> SegmentExtrema:
    """Exact extrema of position, velocity and acceleration of every segment and joint of ``policy``."""
    seg = policy.segments
    coefficients = seg.coefficients  # (S, J, 4)
    tau = _candidate_times(coefficients, seg.durations)  # (S, J, 4)
    tau = np.concatenate([np.zeros(tau.shape[:-1] + (1,)), tau], axis=-1)  # include tau = 0 explicitly
    c = coefficients[..., None, :]
    a0, a1, a2, a3 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
    values = np.stack(
        [
            a0 + tau * (a1 + tau * (a2 + tau * a3)),
            a1 + tau * (2.0 * a2 + 3.0 * tau * a3),
            2.0 * a2 + 6.0 * a3 * tau,
        ],
        axis=-1,
    )  # (S, J, n_candidates, 3)
    low, high = values.argmin(axis=2), values.argmax(axis=2)  # (S, J, 3)
    take = np.take_along_axis
    tau_q = np.broadcast_to(tau[..., None], values.shape)
    start = seg.start_times[:, None, None]
    return SegmentExtrema(
        minimum=take(values, low[:, :, None, :], axis=2)[:, :, 0, :],
        maximum=take(values, high[:, :, None, :], axis=2)[:, :, 0, :],
        time_of_minimum=start + take(tau_q, low[:, :, None, :], axis=2)[:, :, 0, :],
        time_of_maximum=start + take(tau_q, high[:, :, None, :], axis=2)[:, :, 0, :],
    )


def _violations(policy: JugglingPolicy, extrema: SegmentExtrema, limits: Limits) -> list[Violation]:
    seg = policy.segments
    found: list[Violation] = []
    for s, label in enumerate(seg.labels):
        if label != "hold" and seg.durations[s] < limits.min_segment_duration:  # the hold is a rest
            found.append(
                Violation(
                    "-",
                    label,
                    "duration",
                    float(seg.durations[s]),
                    limits.min_segment_duration,
                    float(seg.start_times[s]),
                )
            )
    bounds = {
        "position": (limits.safe_lower, limits.safe_upper),
        "velocity": (-limits.velocity, limits.velocity),
        "acceleration": (-limits.acceleration, limits.acceleration),
    }
    for k, quantity in enumerate(QUANTITIES):
        lower, upper = bounds[quantity]
        for s, label in enumerate(seg.labels):
            if label == "hold" and seg.durations[s] == 0:
                continue
            for j, joint in enumerate(JOINT_NAMES):
                low, high = extrema.minimum[s, j, k], extrema.maximum[s, j, k]
                if low < lower[j]:
                    limit = lower[j] if quantity == "position" else upper[j]
                    value = low if quantity == "position" else -low
                    found.append(
                        Violation(
                            joint,
                            label,
                            quantity,
                            float(value),
                            float(limit),
                            float(extrema.time_of_minimum[s, j, k]),
                        )
                    )
                if high > upper[j]:
                    found.append(
                        Violation(
                            joint,
                            label,
                            quantity,
                            float(high),
                            float(upper[j]),
                            float(extrema.time_of_maximum[s, j, k]),
                        )
                    )
    return found


def check(
    policy: JugglingPolicy, limits: Limits | None = None, *, raise_on_violation: bool = True
) -> SafetyReport:
    """Check every segment of ``policy`` against ``limits`` (default :meth:`Limits.default`).

    Returns a :class:`SafetyReport`; when a limit is broken and ``raise_on_violation`` is true, raises
    :class:`UnsafeTrajectoryError` naming joint, segment, quantity, value, limit and time instead.

    >>> from jugglelib.policy import demo_pattern
    >>> check(demo_pattern()).ok
    True
    >>> import dataclasses, numpy as np
    >>> slow = dataclasses.replace(Limits.default(), velocity=np.full(4, 0.5))  # 0.5 rad/s on every joint
    >>> check(demo_pattern(), slow)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    jugglelib.safety.UnsafeTrajectoryError: ...velocity...
    """
    if not isinstance(policy, JugglingPolicy):
        raise TypeError(f"policy must be a JugglingPolicy, got {type(policy).__name__}")
    limits = Limits.default() if limits is None else limits
    if not isinstance(limits, Limits):
        raise TypeError(f"limits must be a jugglelib.safety.Limits, got {type(limits).__name__}")
    with np.errstate(over="ignore", invalid="ignore"):
        extrema = segment_extrema(policy)
    if not (np.all(np.isfinite(extrema.minimum)) and np.all(np.isfinite(extrema.maximum))):
        # finite via points so large (e.g. 1e308 rad) that the cubic overflows: far outside any limit
        largest = float(np.abs(policy.to_full_vector()).max())
        raise ValueError(
            f"trajectory overflows double precision: a via-point value of magnitude {largest:.3g} is far beyond every limit"
        )
    report = SafetyReport(
        tuple(_violations(policy, extrema, limits)), extrema, policy.segments.labels, limits
    )
    if raise_on_violation and not report.ok:
        raise UnsafeTrajectoryError(report)
    return report
