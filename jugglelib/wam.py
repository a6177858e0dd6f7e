"""The 4-DoF Barrett WAM juggling setup as data: joint names, ranges, limits and gains.

This module is the one definition of these figures. They are read from ``assets/wam4.json`` (shipped in
the package), so a lab with a different arm edits data, not code. The MuJoCo model under
``assets/wam4/`` repeats the joint ranges and torque limits in MJCF; a test checks both agree.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

N_JOINTS = 4
ASSETS = resources.files("jugglelib") / "assets"


def _vector(raw: dict, key: str) -> np.ndarray:
    value = np.asarray(raw[key], dtype=float)
    if value.shape != (N_JOINTS,) or not np.all(np.isfinite(value)):
        raise ValueError(f"wam4.json: field {key!r} must be {N_JOINTS} finite numbers, got {raw[key]!r}")
    value.setflags(write=False)
    return value


@dataclass(frozen=True)
class WamSpec:
    """Published figures of the arm (SI units: rad, rad/s, rad/s^2, N m, s)."""

    joint_names: tuple[str, ...]
    position_lower: np.ndarray  # rad, joint range lower bound
    position_upper: np.ndarray  # rad, joint range upper bound
    velocity_limit: np.ndarray  # rad/s, |qd| limit of the safety check
    acceleration_limit: np.ndarray  # rad/s^2, |qdd| limit of the safety check
    position_margin: float  # rad, kept clear of either end of the joint range
    min_segment_duration: float  # s, shortest allowed spline segment
    torque_limit: np.ndarray  # N m, saturation of the commanded torque
    kp: np.ndarray  # N m / rad, PD stiffness
    kd: np.ndarray  # N m s / rad, PD damping
    control_dt: float  # s, period of the real-time loop (500 Hz)


@cache
def wam4() -> WamSpec:
    """The WAM figures from ``assets/wam4.json`` (cached; arrays are read-only)."""
    raw = json.loads((ASSETS / "wam4.json").read_text())
    names = tuple(raw["joint_names"])
    if len(names) != N_JOINTS:
        raise ValueError(f"wam4.json: field 'joint_names' must list {N_JOINTS} joints, got {names!r}")
    return WamSpec(
        joint_names=names,
        position_lower=_vector(raw, "position_lower"),
        position_upper=_vector(raw, "position_upper"),
        velocity_limit=_vector(raw, "velocity_limit"),
        acceleration_limit=_vector(raw, "acceleration_limit"),
        position_margin=float(raw["position_margin"]),
        min_segment_duration=float(raw["min_segment_duration"]),
        torque_limit=_vector(raw, "torque_limit"),
        kp=_vector(raw, "kp"),
        kd=_vector(raw, "kd"),
        control_dt=float(raw["control_dt"]),
    )


JOINT_NAMES: tuple[str, ...] = wam4().joint_names
