"""What a rollout's return is: the objective that the learners and the pattern search maximise.

The paper's return is the juggling duration: the binary reward of :mod:`jugglelib.reward` (1 per step while
both balls are at least 0.6 m high) summed over the episode, in seconds, capped at the rollout's length
[ploeger2020, Sec. 4.3]. An objective maps what a batch of rollouts measured to their returns:

    R_i = objective.returns(durations, catches, max_duration)[i]

with ``durations`` (N,) s the juggling durations, ``catches`` (N,) the catches counted by the catch rule and
``max_duration`` (s) the cap. A sample that fails the safety check is never run: it scores the return of a
rollout that juggled 0 s with 0 catches (:meth:`Objective.unsafe_return`), 0 for both objectives here.

============================  ==========================================================
:class:`JugglingDuration`     R = duration (s): the paper's episodic return, the default
:class:`Catches`              R = number of catches: rewards the pattern's rhythm, not its length
============================  ==========================================================

A researcher's own objective subclasses :class:`Objective` with a ``kind`` (its name in JSON) and
implements :meth:`Objective.returns`; its settings are dataclass fields, so it is recorded in a run's
``config.json`` as ``{"kind": ..., **fields}`` and read back by :func:`from_dict` (or :func:`load`, for
``python -m jugglelib learn --objective FILE``). Defining the class registers it.
"""

from __future__ import annotations

import abc
import dataclasses
import os
from typing import Any, ClassVar

import numpy as np

from jugglelib.io import read_json
from jugglelib.kinds import Kinds
from jugglelib.validate import InputError

__all__ = [
    "DURATION",
    "OBJECTIVES",
    "Catches",
    "JugglingDuration",
    "Objective",
    "ObjectiveError",
    "from_dict",
    "load",
]


class ObjectiveError(InputError):
    """An objective specification that cannot be read (unknown kind, bad field)."""


#: every objective class by its ``kind``, filled in as the classes are defined
OBJECTIVES: Kinds[Objective] = Kinds("objective", ObjectiveError)


@dataclasses.dataclass(frozen=True)
class Objective(abc.ABC):
    """The return of each rollout of a batch from what it measured (see the module docstring)."""

    kind: ClassVar[str]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        OBJECTIVES.register(cls)

    @abc.abstractmethod
    def returns(self, durations: np.ndarray, catches: np.ndarray, max_duration: float) -> np.ndarray:
        """The returns (N,) of N rollouts with juggling ``durations`` (N,) s and ``catches`` (N,), capped
        at ``max_duration`` s. Larger is better; a fresh array, the inputs untouched."""

    def unsafe_return(self, max_duration: float) -> float:
        """The return of a sample the safety check refused: that of a rollout that juggled 0 s."""
        return float(self.returns(np.zeros(1), np.zeros(1, dtype=np.int64), max_duration)[0])

    def to_dict(self) -> dict[str, Any]:
        """``{"kind": kind, **fields}``: what a run folder's config records."""
        return OBJECTIVES.to_dict(self)


@dataclasses.dataclass(frozen=True)
class JugglingDuration(Objective):
    """R = the juggling duration (s), the paper's episodic return [ploeger2020, Sec. 4.3]."""

    kind: ClassVar[str] = "juggling_duration"

    def returns(self, durations: np.ndarray, catches: np.ndarray, max_duration: float) -> np.ndarray:
        return np.array(durations, dtype=float, copy=True)


@dataclasses.dataclass(frozen=True)
class Catches(Objective):
    """R = the number of catches before the episode ended (ball arrivals in the funnel, see
    :mod:`jugglelib.reward`); a rollout capped at ``max_duration`` counts the catches up to the cap.

    >>> import numpy as np
    >>> durations, catches = np.array([10.0, 2.5]), np.array([19, 4])  # two rollouts, capped at 10 s
    >>> Catches().returns(durations, catches, 10.0).tolist(), DURATION.returns(durations, catches, 10.0).tolist()
    ([19.0, 4.0], [10.0, 2.5])
    """

    kind: ClassVar[str] = "catches"

    def returns(self, durations: np.ndarray, catches: np.ndarray, max_duration: float) -> np.ndarray:
        return np.array(catches, dtype=float, copy=True)


DURATION = JugglingDuration()
"""The paper's objective, the default of every study."""


def from_dict(data: Any) -> Objective:
    """The objective a ``to_dict()`` (or a JSON file's object) describes: ``{"kind": ..., **fields}``."""
    return OBJECTIVES.from_dict(data)


def load(path: str | os.PathLike) -> Objective:
    """The objective of a JSON file (e.g. ``{"kind": "catches"}``)."""
    return from_dict(read_json(path, "objective", ObjectiveError))
