"""Environment noise of the simulated juggling setup: seeded, documented, off with ``noise=None``.

What varies from rollout to rollout on the real system, and how it is realised here (all exact, native):

* **launcher release position**: ball 2 starts at the launcher's release point plus an offset
  N(0, release_position_sigma^2) per world axis (m).
* **launcher release time**: the episode clock starts at ball 2's release (as on the robot, where the
  release is detected and starts the episode). A release delta seconds later than the arm's schedule
  expects is the arm running delta ahead: the reference is evaluated at max(t + delta, 0), delta ~
  N(0, release_time_sigma^2). The arm rests at its start pose for the policy's hold (0.1 s) first, so
  for |delta| up to the hold this is exactly a release-time jitter; delta is clipped to +-hold.
* **seating of ball 1**: ball 1 starts off the ball seat by an offset N(0, seat_sigma^2) along each of the
  two axes across the funnel (m), raised along the funnel axis until it just touches the funnel wall
  (lift = |offset| / tan(alpha), alpha the funnel half-angle), at rest; it slides towards the seat.
* **torque noise**: white Gaussian torque N(0, torque_sigma_j^2) (N m) added to every joint's command at
  every control step (it rides on the actuator control, before the torque saturation).

Each rollout draws its noise from its own generator, spawned from the seed: rollout i's noise depends on
(seed, i) only, not on the batch size, the chunking or the thread count.

A noise model is a research setting: pass a :class:`NoiseModel` (or None, no noise) to the rollouts, the
learning protocol (:class:`jugglelib.learning.LearnConfig`), the experiments and the pattern search, or
a JSON file of its fields to the command line (``python -m jugglelib learn --noise FILE``); fields left
out keep their defaults::

    {"release_position_sigma": 0.02, "torque_sigma": [1.0, 1.0, 0.4, 0.4]}

Run folders record the whole model (:meth:`NoiseModel.to_dict`), so a run can be repeated exactly.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from jugglelib import validate
from jugglelib.io import read_json
from jugglelib.validate import InputError
from jugglelib.wam import N_JOINTS


class NoiseModelError(InputError):
    """A noise setting is malformed (negative, non-finite or of the wrong shape)."""


def _sigma(value: Any, name: str, unit: str) -> float:
    return validate.number(value, f"noise.{name}", minimum=0.0, unit=unit, error=NoiseModelError)


def _joint_sigmas(value: Any, name: str, unit: str) -> tuple[float, ...]:
    """One standard deviation per joint; a single number applies to every joint."""
    if validate.is_number(value):
        return (_sigma(value, name, unit),) * N_JOINTS
    array = validate.float_array(value, f"noise.{name}", shape=(N_JOINTS,), error=NoiseModelError)
    return tuple(_sigma(x, f"{name}[{j}]", unit) for j, x in enumerate(array.tolist()))


@dataclass(frozen=True)
class NoiseModel:
    """Standard deviations of the environment noise (SI units).

    Defaults: this project's choice; the paper names the launcher's purpose (consistent height, velocity
    and timing) and "minor variations caused by the environment initialization" but gives no figures
    [ploeger2020, Sec. 5.1, 5.3]. 1 cm and 5 ms for the launcher, 3 mm for the seating, and a torque noise
    that moves the arm by about 1 mrad (1 mm at the funnel) over a throw; their effect on learning is
    measured in data/results/ (README, "Results"). Scale: ball 2 falls straight down, so 1 cm
    at the release is 1 cm where it meets the funnel; the funnel moves at up to ~4 m/s, so 5 ms of timing
    is up to 2 cm of its position at a catch.
    """

    release_position_sigma: float = 0.01  # m, per world axis, ball 2's release point
    release_time_sigma: float = 0.005  # s, ball 2's release relative to the arm's schedule
    seat_sigma: float = 0.003  # m, per axis across the funnel, ball 1's start off the ball seat
    torque_sigma: tuple[float, ...] = (0.5, 0.5, 0.2, 0.2)  # N m per joint, white, every control step

    def __post_init__(self) -> None:
        for name, unit in (("release_position_sigma", "m"), ("release_time_sigma", "s"), ("seat_sigma", "m")):
            object.__setattr__(self, name, _sigma(getattr(self, name), name, unit))
        object.__setattr__(self, "torque_sigma", _joint_sigmas(self.torque_sigma, "torque_sigma", "N m"))

    def to_dict(self) -> dict[str, Any]:
        """Every standard deviation by its field name (SI units): what a run folder records."""
        return {**dataclasses.asdict(self), "torque_sigma": list(self.torque_sigma)}

    @classmethod
    def from_dict(cls, data: Any) -> NoiseModel:
        """A noise model from a dict of some or all of its fields (the others keep their defaults)."""
        names = [field.name for field in dataclasses.fields(cls)]
        return cls(**validate.fields(data, "noise", names, error=NoiseModelError))

    @classmethod
    def load(cls, path: str | os.PathLike) -> NoiseModel:
        """A noise model from a JSON file of some or all of its fields."""
        return cls.from_dict(read_json(path, "noise model", NoiseModelError))


def noise_to_dict(noise: NoiseModel | None) -> dict[str, Any] | None:
    """What a config records for a noise setting: the model's fields, or None for no noise."""
    return None if noise is None else noise.to_dict()


def noise_from_dict(data: Any) -> NoiseModel | None:
    """The inverse of :func:`noise_to_dict`: None stays None (a deterministic simulation)."""
    return None if data is None else NoiseModel.from_dict(data)


@dataclass(frozen=True)
class StartNoise:
    """The start-of-rollout draws of one batch of rollouts (``noise=None`` gives all zeros)."""

    release_offset: np.ndarray  # (N, 3) m, added to ball 2's release point
    release_delay: np.ndarray  # (N,) s, delta: the reference is evaluated at max(t + delta, 0)
    seat_offset: np.ndarray  # (N, 2) m, ball 1 off the seat across the funnel


def generators(seed, n: int) -> list[np.random.Generator]:
    """One independent generator per rollout, spawned from ``seed`` (int, SeedSequence or Generator).

    A SeedSequence is copied before spawning (spawning advances it), so passing the same one twice gives
    the same noise twice (common random numbers); a Generator is advanced, as a generator should be.
    """
    if isinstance(seed, np.random.Generator):
        return list(seed.spawn(n))
    if not (validate.is_integer(seed) or isinstance(seed, np.random.SeedSequence)):
        raise TypeError(f"seed must be an int, a numpy SeedSequence or a Generator, got {seed!r}")
    if isinstance(seed, np.random.SeedSequence):
        sequence = np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key, pool_size=seed.pool_size)
    else:
        sequence = np.random.SeedSequence(int(seed))
    return [np.random.default_rng(child) for child in sequence.spawn(n)]


def draw_starts(noise: NoiseModel | None, rngs: list[np.random.Generator], holds) -> StartNoise:
    """Start-of-rollout noise for each rollout; each generator draws release (3), delay (1), seat (2) in order.

    ``holds`` (N,) s: each rollout's hold at the start pose, the bound of |delta|.
    """
    n = len(rngs)
    if noise is None:
        return StartNoise(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 2)))
    release = np.empty((n, 3))
    delay = np.empty(n)
    seat = np.empty((n, 2))
    for i, rng in enumerate(rngs):
        release[i] = rng.normal(0.0, noise.release_position_sigma, 3)
        delay[i] = rng.normal(0.0, noise.release_time_sigma)
        seat[i] = rng.normal(0.0, noise.seat_sigma, 2)
    holds = np.asarray(holds, dtype=float)
    return StartNoise(release, np.clip(delay, -holds, holds), seat)


def draw_torques(noise: NoiseModel | None, rngs: list[np.random.Generator], nstep: int) -> np.ndarray | None:
    """Torque noise (len(rngs), nstep, 4) in N m for the next ``nstep`` control steps (None without noise).

    Each generator continues its own stream, so drawing in chunks gives the same numbers as one draw.
    """
    if noise is None or not any(noise.torque_sigma):
        return None
    sigma = np.asarray(noise.torque_sigma)
    return np.stack([rng.standard_normal((nstep, N_JOINTS)) for rng in rngs]) * sigma
