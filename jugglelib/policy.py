"""The paper's policy representation: joint-space via points of a juggling pattern.

A juggling pattern is an **entry stroke** followed by a repeated **cycle** of four via points. A via point
is a joint position q (rad, 4 joints), a joint velocity qd (rad/s) and the duration (s) of the segment that
leaves it. Consecutive via points are joined by cubic Hermite segments (:mod:`jugglelib.spline`), so the
reference is C1: continuous in position and velocity, across the cycle wrap and the stroke-to-cycle join.

Time line (t = 0 is the episode start, when the launcher releases ball 2)::

    start --hold--> start --d0--> stroke_1 --d1--> stroke_2 --d2--> stroke_3 --d3--> throw_1 ...
    ... throw_1 --c0--> catch_2 --c1--> throw_2 --c2--> catch_1 --c3--> throw_1 (repeats, period c0+..+c3)

The start pose (ball 1 resting in the funnel) and the hold (0.1 s) are fixed by the setup; the arm is at
rest there. The stroke ends on the cycle's first via point, throw 1. A via point marks the start of the
movement it names: in the juggling patterns the 0.1 s segments are the throws (``throw_1 -> catch_2``
tosses ball 1 up) and the 0.4 s segments swing down and across to catch the other ball.

Two parameter views, with an exact map between them:

* **full** (64 numbers, :data:`FULL_PARAMETER_NAMES`): every number of the stroke and the cycle that the
  setup does not fix -- positions and velocities of the 3 stroke and 4 cycle via points (4 joints each) and
  the 4 stroke and 4 cycle durations. (The paper counts "48 open parameters" without listing them; its
  reduction below is reproduced exactly.)
* **reduced** (21 numbers, :data:`PARAMETER_NAMES`, the paper's 21): zero velocity at every via point,
  shoulder roll fixed at 0, and mirror symmetry of the cycle: throw 2 and catch 1 are throw 1 and catch 2
  with shoulder yaw (and roll) negated, and the two halves of the cycle take equal times. That leaves
  3 joints x (2 cycle + 3 stroke via points) = 15 positions, 2 cycle and 4 stroke durations.

The map reduced -> full is ``full = E @ theta`` with a 64 x 21 matrix of 0 and +-1
(:func:`reduced_to_full_matrix`); it is applied by index, so it is exact in floating point.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from jugglelib import spline, validate
from jugglelib.io import atomic_write_json
from jugglelib.validate import InputError
from jugglelib.wam import JOINT_NAMES, N_JOINTS

SCHEMA = "jugglelib.policy"
SCHEMA_VERSION = 1

STROKE_POINTS: tuple[str, ...] = ("stroke_1", "stroke_2", "stroke_3")
CYCLE_POINTS: tuple[str, ...] = ("throw_1", "catch_2", "throw_2", "catch_1")
STROKE_SEGMENTS: tuple[str, ...] = (
    "start->stroke_1",
    "stroke_1->stroke_2",
    "stroke_2->stroke_3",
    "stroke_3->throw_1",
)
CYCLE_SEGMENTS: tuple[str, ...] = (
    "throw_1->catch_2",
    "catch_2->throw_2",
    "throw_2->catch_1",
    "catch_1->throw_1",
)
SEGMENT_LABELS: tuple[str, ...] = ("hold", *STROKE_SEGMENTS, *CYCLE_SEGMENTS)

#: Mirror of a joint vector across the robot's sagittal plane: shoulder yaw and roll change sign.
MIRROR = np.array([-1.0, 1.0, -1.0, 1.0])
MIRROR.setflags(write=False)
#: Joints the reduced view opens (shoulder roll is fixed at 0).
REDUCED_JOINTS: tuple[int, ...] = (0, 1, 3)

N_PARAMETERS = 21
N_FULL_PARAMETERS = 64


class PolicyError(InputError):
    """A policy (or its file) is malformed; the message names the field, the value and the rule."""


class NotInReducedViewError(PolicyError):
    """The pattern cannot be written as a reduced (21-number) vector without losing information."""


# --------------------------------------------------------------------------------------------------
# Parameter views
# --------------------------------------------------------------------------------------------------


def _full_layout() -> tuple[tuple[str, ...], dict[str, slice]]:
    names: list[str] = []
    blocks: dict[str, slice] = {}

    def block(key: str, new: list[str]) -> None:
        blocks[key] = slice(len(names), len(names) + len(new))
        names.extend(new)

    block("stroke_positions", [f"stroke.{p[-1]}.q.{j} [rad]" for p in STROKE_POINTS for j in JOINT_NAMES])
    block("stroke_velocities", [f"stroke.{p[-1]}.qd.{j} [rad/s]" for p in STROKE_POINTS for j in JOINT_NAMES])
    block("stroke_durations", [f"stroke.duration.{s.replace('->', '_to_')} [s]" for s in STROKE_SEGMENTS])
    block("cycle_positions", [f"cycle.{p}.q.{j} [rad]" for p in CYCLE_POINTS for j in JOINT_NAMES])
    block("cycle_velocities", [f"cycle.{p}.qd.{j} [rad/s]" for p in CYCLE_POINTS for j in JOINT_NAMES])
    block("cycle_durations", [f"cycle.duration.{s.replace('->', '_to_')} [s]" for s in CYCLE_SEGMENTS])
    return tuple(names), blocks


FULL_PARAMETER_NAMES, _FULL_BLOCKS = _full_layout()


def _reduced_layout() -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Names of the reduced view and, for each full entry, its source index in theta (-1: fixed 0) and sign."""
    full_index = {name: i for i, name in enumerate(FULL_PARAMETER_NAMES)}
    names: list[str] = []
    source = np.full(N_FULL_PARAMETERS, -1, dtype=np.intp)
    sign = np.zeros(N_FULL_PARAMETERS)

    def open_entry(name: str, targets: list[tuple[str, float]]) -> None:
        for target, s in targets:
            source[full_index[target]] = len(names)
            sign[full_index[target]] = s
        names.append(name)

    for half, (first, mirrored) in {"throw": ("throw_1", "throw_2"), "catch": ("catch_2", "catch_1")}.items():
        for j in REDUCED_JOINTS:
            joint = JOINT_NAMES[j]
            open_entry(
                f"cycle.{half}.{joint} [rad]",
                [(f"cycle.{first}.q.{joint} [rad]", 1.0), (f"cycle.{mirrored}.q.{joint} [rad]", MIRROR[j])],
            )
    for point in STROKE_POINTS:
        for j in REDUCED_JOINTS:
            joint = JOINT_NAMES[j]
            open_entry(f"stroke.{point[-1]}.{joint} [rad]", [(f"stroke.{point[-1]}.q.{joint} [rad]", 1.0)])
    open_entry(
        "cycle.duration.throw_to_catch [s]",
        [("cycle.duration.throw_1_to_catch_2 [s]", 1.0), ("cycle.duration.throw_2_to_catch_1 [s]", 1.0)],
    )
    open_entry(
        "cycle.duration.catch_to_throw [s]",
        [("cycle.duration.catch_2_to_throw_2 [s]", 1.0), ("cycle.duration.catch_1_to_throw_1 [s]", 1.0)],
    )
    for segment in STROKE_SEGMENTS:
        label = segment.replace("->", "_to_")
        open_entry(f"stroke.duration.{label} [s]", [(f"stroke.duration.{label} [s]", 1.0)])
    source.setflags(write=False)
    sign.setflags(write=False)
    return tuple(names), source, sign


PARAMETER_NAMES, _REDUCED_SOURCE, _REDUCED_SIGN = _reduced_layout()
#: Index into the full vector of each reduced entry (its first occurrence): ``theta = full[_REDUCED_PICK]``.
_REDUCED_PICK = np.array([int(np.flatnonzero(_REDUCED_SOURCE == k)[0]) for k in range(N_PARAMETERS)])


def expand(theta) -> np.ndarray:
    """Full vector (64,) of a reduced vector (21,): ``full = E @ theta`` applied by index (exact).

    >>> theta = demo_pattern().to_vector(strict=False)
    >>> full = expand(theta)
    >>> full.shape, bool((reduce(full) == theta).all())
    ((64,), True)
    """
    theta = _as_vector(theta, N_PARAMETERS, "theta")
    full = np.zeros(N_FULL_PARAMETERS)
    opened = _REDUCED_SOURCE >= 0
    full[opened] = _REDUCED_SIGN[opened] * theta[_REDUCED_SOURCE[opened]]
    return full


def reduce(full, *, strict: bool = True) -> np.ndarray:
    """Reduced vector (21,) of a full vector (64,).

    With ``strict`` (default) the full vector must lie in the reduced view (``expand(reduce(f)) == f``
    exactly), else :class:`NotInReducedViewError` names the first entries that break it. With
    ``strict=False`` the independent entries (throw 1, catch 2, first half of the cycle) are taken as they are.
    """
    full = _as_vector(full, N_FULL_PARAMETERS, "full")
    theta = full[_REDUCED_PICK].copy()
    if strict:
        mismatch = np.flatnonzero(expand(theta) != full)
        if mismatch.size:
            details = ", ".join(f"{FULL_PARAMETER_NAMES[i]} = {full[i]:.6g}" for i in mismatch[:4])
            raise NotInReducedViewError(
                f"pattern is not in the reduced 21-parameter view (zero via-point velocity, shoulder roll 0, "
                f"mirror-symmetric cycle); {mismatch.size} entries break it: {details}"
            )
    return theta


def reduced_to_full_matrix() -> np.ndarray:
    """The 64 x 21 matrix E of the reduced -> full map (entries 0, +1, -1; one non-zero per opened row)."""
    matrix = np.zeros((N_FULL_PARAMETERS, N_PARAMETERS))
    opened = np.flatnonzero(_REDUCED_SOURCE >= 0)
    matrix[opened, _REDUCED_SOURCE[opened]] = _REDUCED_SIGN[opened]
    return matrix


# --------------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------------


def _as_vector(value, size: int, name: str) -> np.ndarray:
    return validate.float_array(value, name, shape=(size,), error=PolicyError)


def _frozen(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = validate.float_array(value, name, shape=shape, error=PolicyError)
    array.setflags(write=False)
    return array


def _require_positive(durations: np.ndarray, labels: tuple[str, ...], name: str) -> None:
    for value, label in zip(durations, labels, strict=True):
        if not value > 0.0:
            raise PolicyError(f"{name} of segment {label} must be > 0 s, got {value!r} s")


@dataclass(frozen=True)
class Segments:
    """The distinct cubic segments of a pattern: the hold, the 4 stroke segments and one cycle.

    ``coefficients[s, j]`` holds (a0, a1, a2, a3) of joint j in segment s; ``start_times`` are the times (s)
    at which each segment is first entered, so cycle segments report their first occurrence.
    """

    labels: tuple[str, ...]
    start_times: np.ndarray  # (9,) s
    durations: np.ndarray  # (9,) s
    coefficients: np.ndarray  # (9, 4, 4)


# --------------------------------------------------------------------------------------------------
# The policy
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class JugglingPolicy:
    """A juggling pattern (stroke + cycle of via points), optionally with a Gaussian over its reduced vector.

    Arrays are copied and made read-only; a policy never changes after construction. Every "edit"
    (:meth:`from_vector`, :meth:`from_full_vector`, :meth:`with_gaussian`) returns a new policy.
    Joint order everywhere: :data:`jugglelib.wam.JOINT_NAMES`.
    """

    start_position: np.ndarray  # (4,) rad, the arm at rest with ball 1 seated
    stroke_positions: np.ndarray  # (3, 4) rad, stroke_1..stroke_3
    stroke_velocities: np.ndarray  # (3, 4) rad/s
    stroke_durations: np.ndarray  # (4,) s, start->stroke_1 .. stroke_3->throw_1
    cycle_positions: np.ndarray  # (4, 4) rad, throw_1, catch_2, throw_2, catch_1
    cycle_velocities: np.ndarray  # (4, 4) rad/s
    cycle_durations: np.ndarray  # (4,) s, throw_1->catch_2 .. catch_1->throw_1
    hold: float = 0.1  # s, the arm rests at the start pose before the stroke
    mean: np.ndarray | None = None  # (21,) Gaussian mean over the reduced vector
    cov: np.ndarray | None = None  # (21, 21) Gaussian covariance over the reduced vector
    name: str = ""
    description: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "start_position", _frozen(self.start_position, (N_JOINTS,), "start.position"))
        set_(self, "stroke_positions", _frozen(self.stroke_positions, (3, N_JOINTS), "stroke positions"))
        set_(self, "stroke_velocities", _frozen(self.stroke_velocities, (3, N_JOINTS), "stroke velocities"))
        set_(self, "stroke_durations", _frozen(self.stroke_durations, (4,), "stroke durations"))
        set_(self, "cycle_positions", _frozen(self.cycle_positions, (4, N_JOINTS), "cycle positions"))
        set_(self, "cycle_velocities", _frozen(self.cycle_velocities, (4, N_JOINTS), "cycle velocities"))
        set_(self, "cycle_durations", _frozen(self.cycle_durations, (4,), "cycle durations"))
        _require_positive(self.stroke_durations, STROKE_SEGMENTS, "stroke duration")
        _require_positive(self.cycle_durations, CYCLE_SEGMENTS, "cycle duration")
        hold = float(self.hold)
        if not (np.isfinite(hold) and hold >= 0.0):
            raise PolicyError(f"start.hold must be a finite duration >= 0 s, got {self.hold!r}")
        set_(self, "hold", hold)
        if (self.mean is None) != (self.cov is None):
            raise PolicyError("gaussian: mean and cov must be given together (or both omitted)")
        if self.mean is not None:
            set_(self, "mean", _frozen(self.mean, (N_PARAMETERS,), "gaussian.mean"))
            cov = _frozen(self.cov, (N_PARAMETERS, N_PARAMETERS), "gaussian.cov")
            _require_covariance(cov)
            set_(self, "cov", cov)

    # ---- time line ------------------------------------------------------------------------------

    @property
    def cycle_start_time(self) -> float:
        """Time (s) at which the stroke reaches throw 1 and the cycle begins."""
        return self.hold + float(self.stroke_durations.sum())

    @property
    def period(self) -> float:
        """Duration (s) of one cycle (throw 1 to throw 1)."""
        return float(self.cycle_durations.sum())

    @cached_property
    def segments(self) -> Segments:
        """The 9 distinct segments (hold, stroke, one cycle) with their Hermite coefficients."""
        rest = np.zeros(N_JOINTS)
        entry_q = np.vstack(
            [self.start_position, self.start_position, self.stroke_positions, self.cycle_positions[:1]]
        )
        entry_qd = np.vstack([rest, rest, self.stroke_velocities, self.cycle_velocities[:1]])
        cycle_q = np.vstack([self.cycle_positions, self.cycle_positions[:1]])
        cycle_qd = np.vstack([self.cycle_velocities, self.cycle_velocities[:1]])
        q0 = np.vstack([entry_q[:-1], cycle_q[:-1]])
        q1 = np.vstack([entry_q[1:], cycle_q[1:]])
        qd0 = np.vstack([entry_qd[:-1], cycle_qd[:-1]])
        qd1 = np.vstack([entry_qd[1:], cycle_qd[1:]])
        hold = self.hold if self.hold > 0 else 1.0  # a zero-length hold is never entered
        durations = np.concatenate([[hold], self.stroke_durations, self.cycle_durations])
        coefficients = spline.hermite_coefficients(q0, qd0, q1, qd1, durations[:, None])
        durations[0] = self.hold
        starts = np.concatenate([[0.0], np.cumsum(durations[:-1])])
        for array in (starts, durations, coefficients):
            array.setflags(write=False)
        return Segments(SEGMENT_LABELS, starts, durations, coefficients)

    def reference(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference (q, qd, qdd) at times ``t`` (s, 1-D, >= 0), each shaped (len(t), 4) in rad, rad/s, rad/s^2.

        Before :attr:`cycle_start_time` the hold and the stroke are followed; afterwards the cycle repeats
        with period :attr:`period`. Fully vectorised.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise PolicyError(f"t must be a 1-D array of times, got shape {t.shape}")
        bad = np.flatnonzero(~(np.isfinite(t) & (t >= 0.0)))
        if bad.size:
            raise PolicyError(f"t[{bad[0]}] must be a finite time >= 0 s, got {t[bad[0]]!r}")
        seg = self.segments
        cycle_start = self.cycle_start_time
        entry_knots = seg.start_times[:5]
        cycle_knots = np.concatenate([[0.0], np.cumsum(self.cycle_durations[:-1])])
        in_entry = t < cycle_start
        entry_index = np.clip(np.searchsorted(entry_knots, t, side="right") - 1, 0, 4)
        phase = np.mod(t - cycle_start, self.period)
        cycle_index = np.clip(np.searchsorted(cycle_knots, phase, side="right") - 1, 0, 3)
        index = np.where(in_entry, entry_index, 5 + cycle_index)
        tau = np.where(in_entry, t - entry_knots[entry_index], phase - cycle_knots[cycle_index])
        return spline.evaluate(seg.coefficients[index], tau[:, None])

    def via_points(self, n_cycles: int = 1) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
        """Names, times (s) and positions (rad, (k, 4)) of the via points of the stroke and ``n_cycles`` cycles."""
        names = ["start", "start", *STROKE_POINTS]
        positions = [self.start_position, self.start_position, *self.stroke_positions]
        times = list(self.segments.start_times[:5])
        t = self.cycle_start_time
        for _ in range(n_cycles):
            for point, q, d in zip(CYCLE_POINTS, self.cycle_positions, self.cycle_durations, strict=True):
                names.append(point)
                positions.append(q)
                times.append(t)
                t += float(d)
        names.append(CYCLE_POINTS[0])
        positions.append(self.cycle_positions[0])
        times.append(t)
        return tuple(names), np.array(times), np.array(positions)

    # ---- parameter views ------------------------------------------------------------------------

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names (with units) of the reduced vector's 21 entries, in order."""
        return PARAMETER_NAMES

    def to_full_vector(self) -> np.ndarray:
        """The 64 numbers of :data:`FULL_PARAMETER_NAMES`, in order."""
        return np.concatenate(
            [
                self.stroke_positions.ravel(),
                self.stroke_velocities.ravel(),
                self.stroke_durations,
                self.cycle_positions.ravel(),
                self.cycle_velocities.ravel(),
                self.cycle_durations,
            ]
        )

    def from_full_vector(self, full) -> JugglingPolicy:
        """A new policy with this one's start pose and hold and the pattern given by a full vector (64,).

        The Gaussian is not carried over (it describes the old parameters, not the new ones).
        """
        full = _as_vector(full, N_FULL_PARAMETERS, "full")
        part = {key: full[s] for key, s in _FULL_BLOCKS.items()}
        return JugglingPolicy(
            start_position=self.start_position,
            stroke_positions=part["stroke_positions"].reshape(3, N_JOINTS),
            stroke_velocities=part["stroke_velocities"].reshape(3, N_JOINTS),
            stroke_durations=part["stroke_durations"],
            cycle_positions=part["cycle_positions"].reshape(4, N_JOINTS),
            cycle_velocities=part["cycle_velocities"].reshape(4, N_JOINTS),
            cycle_durations=part["cycle_durations"],
            hold=self.hold,
            name=self.name,
            description=self.description,
        )

    def to_vector(self, *, strict: bool = True) -> np.ndarray:
        """The reduced vector (21,) of :data:`PARAMETER_NAMES` (see :func:`reduce` for ``strict``)."""
        return reduce(self.to_full_vector(), strict=strict)

    def from_vector(self, theta) -> JugglingPolicy:
        """A new policy with this one's start pose and hold and the pattern given by a reduced vector (21,)."""
        return self.from_full_vector(expand(theta))

    def with_gaussian(self, mean, cov) -> JugglingPolicy:
        """This pattern with a Gaussian N(mean, cov) over the reduced vector attached (None, None removes it)."""
        return dataclasses.replace(self, mean=mean, cov=cov)

    # ---- JSON -----------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The JSON document of this policy (schema :data:`SCHEMA`, version :data:`SCHEMA_VERSION`)."""

        def points(names, q, qd):
            return [
                {"name": n, "position": list(map(float, p)), "velocity": list(map(float, v))}
                for n, p, v in zip(names, q, qd, strict=True)
            ]

        doc: dict[str, Any] = {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "description": self.description,
            "joint_names": list(JOINT_NAMES),
            "units": {"position": "rad", "velocity": "rad/s", "time": "s"},
            "start": {"position": list(map(float, self.start_position)), "hold": self.hold},
            "stroke": {
                "via_points": points(STROKE_POINTS, self.stroke_positions, self.stroke_velocities),
                "durations": list(map(float, self.stroke_durations)),
                "segments": list(STROKE_SEGMENTS),
            },
            "cycle": {
                "via_points": points(CYCLE_POINTS, self.cycle_positions, self.cycle_velocities),
                "durations": list(map(float, self.cycle_durations)),
                "segments": list(CYCLE_SEGMENTS),
            },
            "gaussian": None,
        }
        if self.mean is not None:
            doc["gaussian"] = {
                "parameter_names": list(PARAMETER_NAMES),
                "mean": list(map(float, self.mean)),
                "cov": [list(map(float, row)) for row in self.cov],
            }
        return doc

    @classmethod
    def from_dict(cls, doc: Any) -> JugglingPolicy:
        """Build a policy from its JSON document; any malformed field raises :class:`PolicyError` naming it."""
        return _parse(doc)

    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write the policy as JSON atomically; an existing file is replaced only with ``overwrite=True``."""
        return atomic_write_json(path, self.to_dict(), overwrite=overwrite)

    @classmethod
    def load(cls, path: str | os.PathLike) -> JugglingPolicy:
        """Read a policy file; a missing, malformed, wrong-version or incomplete file raises PolicyError."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError as exc:
            raise PolicyError(f"policy file {path} does not exist") from exc
        except (OSError, UnicodeDecodeError) as exc:
            raise PolicyError(f"policy file {path} cannot be read: {exc}") from exc
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise PolicyError(f"policy file {path} is not valid JSON: {exc}") from exc
        try:
            return _parse(doc)
        except PolicyError as exc:
            raise PolicyError(f"policy file {path}: {exc}") from exc


def _require_covariance(cov: np.ndarray) -> None:
    if not np.array_equal(cov, cov.T):
        i, j = np.argwhere(cov != cov.T)[0]
        raise PolicyError(
            f"gaussian.cov must be symmetric, but cov[{i}][{j}] = {cov[i, j]!r} != cov[{j}][{i}] = {cov[j, i]!r}"
        )
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError as exc:
        smallest = float(np.linalg.eigvalsh(cov)[0])
        raise PolicyError(
            f"gaussian.cov must be positive definite, its smallest eigenvalue is {smallest:.3g}"
        ) from exc


# --------------------------------------------------------------------------------------------------
# JSON parsing: every field checked, errors name the field
# --------------------------------------------------------------------------------------------------


def _get(doc: Any, key: str, where: str, kind: type | tuple[type, ...]) -> Any:
    if not isinstance(doc, dict):
        raise PolicyError(f"{where or 'document'} must be a JSON object, got {type(doc).__name__}")
    if key not in doc:
        raise PolicyError(f"missing field {where + '.' if where else ''}{key}")
    value = doc[key]
    if not validate.is_a(value, kind):
        expected = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise PolicyError(f"field {where + '.' if where else ''}{key} must be {expected}, got {value!r}")
    return value


def _numbers(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    def ok(x: Any) -> bool:
        return validate.is_a(x, (int, float))

    flat_ok = (
        isinstance(value, list)
        and len(value) == shape[0]
        and all(
            (ok(x) if len(shape) == 1 else isinstance(x, list) and len(x) == shape[1] and all(map(ok, x)))
            for x in value
        )
    )
    if not flat_ok:
        raise PolicyError(f"field {where} must be numbers of shape {shape}, got {value!r}")
    return _frozen(value, shape, f"field {where}")


def _points(section: dict, where: str, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    points = _get(section, "via_points", where, list)
    if len(points) != len(names):
        raise PolicyError(
            f"field {where}.via_points must list {len(names)} via points {names}, got {len(points)}"
        )
    q, qd = [], []
    for i, (point, expected) in enumerate(zip(points, names, strict=True)):
        at = f"{where}.via_points[{i}]"
        name = _get(point, "name", at, str)
        if name != expected:
            raise PolicyError(f"field {at}.name must be {expected!r}, got {name!r}")
        q.append(_numbers(_get(point, "position", at, list), (N_JOINTS,), f"{at}.position"))
        qd.append(_numbers(_get(point, "velocity", at, list), (N_JOINTS,), f"{at}.velocity"))
    return np.array(q), np.array(qd)


def _parse(doc: Any) -> JugglingPolicy:
    schema = _get(doc, "schema", "", str)
    if schema != SCHEMA:
        raise PolicyError(f"field schema must be {SCHEMA!r}, got {schema!r}")
    version = _get(doc, "schema_version", "", int)
    if version != SCHEMA_VERSION:
        raise PolicyError(
            f"field schema_version must be {SCHEMA_VERSION} (this jugglelib's format), got {version!r}"
        )
    joints = _get(doc, "joint_names", "", list)
    if not all(isinstance(j, str) for j in joints) or tuple(joints) != JOINT_NAMES:
        raise PolicyError(f"field joint_names must be {list(JOINT_NAMES)}, got {joints!r}")
    start = _get(doc, "start", "", dict)
    stroke = _get(doc, "stroke", "", dict)
    cycle = _get(doc, "cycle", "", dict)
    stroke_q, stroke_qd = _points(stroke, "stroke", STROKE_POINTS)
    cycle_q, cycle_qd = _points(cycle, "cycle", CYCLE_POINTS)
    mean = cov = None
    gaussian = doc.get("gaussian") if isinstance(doc, dict) else None
    if gaussian is not None:
        _get(doc, "gaussian", "", dict)
        names = _get(gaussian, "parameter_names", "gaussian", list)
        if not all(isinstance(n, str) for n in names) or tuple(names) != PARAMETER_NAMES:
            raise PolicyError(
                "field gaussian.parameter_names must list this jugglelib's 21 reduced parameters in order"
            )
        mean = _numbers(_get(gaussian, "mean", "gaussian", list), (N_PARAMETERS,), "gaussian.mean")
        cov = _numbers(_get(gaussian, "cov", "gaussian", list), (N_PARAMETERS, N_PARAMETERS), "gaussian.cov")
    return JugglingPolicy(
        start_position=_numbers(_get(start, "position", "start", list), (N_JOINTS,), "start.position"),
        hold=_get(start, "hold", "start", (int, float)),
        stroke_positions=stroke_q,
        stroke_velocities=stroke_qd,
        stroke_durations=_numbers(_get(stroke, "durations", "stroke", list), (4,), "stroke.durations"),
        cycle_positions=cycle_q,
        cycle_velocities=cycle_qd,
        cycle_durations=_numbers(_get(cycle, "durations", "cycle", list), (4,), "cycle.durations"),
        mean=mean,
        cov=cov,
        name=_get(doc, "name", "", str) if "name" in doc else "",
        description=_get(doc, "description", "", str) if "description" in doc else "",
    )


def demo_pattern() -> JugglingPolicy:
    """The rudimentary public pattern of the lab's two-ball demo ([ploeger2022], ``main.py``), read literally.

    Cycle throw 1 (-0.08, 1.12, 0, 1.18), catch 2 (-0.12, 0.92, 0, 1.0) and their mirrors, at the demo's
    via-point times 0.1, 0.5, 0.6, 1.0 s (segments 0.4, 0.1, 0.4, 0.1 s); stroke from the start pose
    (-0.1, 1.12, 0, 1.28) held 0.1 s, with the same times. Zero velocities.

    A fixed, safe pattern for tests and benchmarks. It does **not** juggle in jugglelib's model: there the
    short segments must be the throws (low pose to high pose), so the working reading swaps the durations
    to 0.1, 0.4, 0.1, 0.4 s and a via point marks the start of the movement it names (``throw_1`` is the
    low pose where ball 1's throw starts). ``data/policies/expert.json`` is that reading.
    """
    throw, catch = np.array([-0.08, 1.12, 0.0, 1.18]), np.array([-0.12, 0.92, 0.0, 1.0])
    return JugglingPolicy(
        start_position=[-0.1, 1.12, 0.0, 1.28],
        stroke_positions=[[-0.1, 0.92, 0.0, 1.0], [0.08, 1.12, 0.0, 1.18], [0.115, 0.92, 0.0, 1.0]],
        stroke_velocities=np.zeros((3, N_JOINTS)),
        stroke_durations=[0.4, 0.1, 0.4, 0.1],
        cycle_positions=[throw, catch, MIRROR * throw, MIRROR * catch],
        cycle_velocities=np.zeros((4, N_JOINTS)),
        cycle_durations=[0.4, 0.1, 0.4, 0.1],
        hold=0.1,
        name="demo",
        description="The rudimentary public pattern of the lab's two-ball demo, unchanged.",
    )
