"""The ask/tell interface of every learner, pycma-like, with its state on disk; and eREPS as a learner.

A learner keeps a search distribution over the reduced via-point vector and is driven by two calls:
``ask(n)`` draws ``n`` parameter vectors to roll out, ``tell(thetas, returns)`` updates the distribution
from their returns (maximised). Its whole state, random generator included, is a JSON-serialisable dict
(``state()``/``from_state``, ``save``/``load``), so an interrupted study continues bit-identically.

* :class:`AskTellLearner`: the interface (also that of :mod:`jugglelib.baselines`).
* :class:`GaussianLearner`: sampling from its own Gaussian N(mean, L L^T) with a seeded Generator, the
  checks of ``tell``, the history and the state; a subclass implements :meth:`GaussianLearner._update`.
* :class:`EREPS`: the paper's learner, one :func:`jugglelib.ereps.update` per ``tell``.
* :func:`generator_state`, :func:`generator_from_state`: a numpy Generator to JSON and back.

The learners by name (``"ereps"``, ``"plain-ereps"``, ``"cma-es"``) are in :mod:`jugglelib.learners`.
Every ``ask`` and ``tell`` runs with one BLAS thread (:mod:`jugglelib.blas`).
"""

from __future__ import annotations

import abc
import json
import os
from typing import Any, ClassVar

import numpy as np

from jugglelib import validate
from jugglelib.blas import single_threaded
from jugglelib.ereps import UpdateResult, update
from jugglelib.io import atomic_write_json
from jugglelib.validate import InputError

__all__ = [
    "EREPS",
    "STATE_FORMAT",
    "AskTellLearner",
    "GaussianLearner",
    "LearnerStateError",
    "batch_summary",
    "check_batch",
    "generator_from_state",
    "generator_state",
]


class LearnerStateError(InputError):
    """A learner state (a dict or a file) that this version cannot continue from."""


STATE_FORMAT = 1
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


def generator_state(rng: np.random.Generator) -> dict:
    """The JSON-serialisable state of a numpy Generator (its bit generator's ``state`` dict)."""
    return json.loads(json.dumps(rng.bit_generator.state))


def generator_from_state(state: dict) -> np.random.Generator:
    """Rebuild a numpy Generator from :func:`generator_state` output."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise LearnerStateError(
            f"rng state names bit generator {name!r}; supported: {', '.join(_BIT_GENERATORS)}"
        )
    bit_generator = getattr(np.random, name)()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def check_batch(thetas: Any, returns: Any, dimension: int) -> tuple[np.ndarray, np.ndarray]:
    """One batch of rollouts: ``thetas`` (N, dimension) and ``returns`` (N,), finite; fresh float copies."""
    thetas = validate.float_array(thetas, "thetas", shape=(None, dimension))
    return thetas, validate.float_array(returns, "returns", shape=(thetas.shape[0],))


def batch_summary(iteration: int, returns: np.ndarray, **figures: float) -> dict:
    """One history record: iteration, n_samples, return_max, return_mean and the given figures (floats)."""
    record = {"iteration": iteration, "n_samples": int(returns.shape[0])}
    record.update({"return_max": float(returns.max()), "return_mean": float(returns.mean())})
    record.update({key: float(value) for key, value in figures.items()})
    return record


class AskTellLearner(abc.ABC):
    """The interface of every learner (eREPS and the baselines): pycma-like ask/tell, returns maximised.

    ``ask(n)`` gives ``n`` parameter vectors (n, dimension) to roll out; ``tell(thetas, returns)`` updates
    the search distribution from their returns (larger is better); ``mean``/``cov`` are the current search
    Gaussian (read-only); ``history`` holds one summary dict per update. ``state()`` is a JSON-serialisable
    dict from which ``from_state`` rebuilds a learner that continues bit-identically (random generator
    included); ``save``/``load`` write/read it as JSON atomically.
    """

    kind: ClassVar[str]
    _history: list[dict]
    #: names of the keyword options :meth:`create` accepts besides the study's settings
    OPTIONS: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.kind = cls.__name__

    @classmethod
    @abc.abstractmethod
    def create(
        cls, mean: Any, cov: Any, *, rollouts: int, epsilon: float, seed: Any, learner_options: dict
    ) -> AskTellLearner:
        """A learner for a study of ``rollouts`` rollouts per update with KL bound ``epsilon`` (nats),
        started at N(mean, cov), drawing from ``seed``; ``learner_options`` are its :attr:`OPTIONS`."""

    @property
    @abc.abstractmethod
    def mean(self) -> np.ndarray:
        """Mean of the current search distribution, (n,)."""

    @property
    @abc.abstractmethod
    def cov(self) -> np.ndarray:
        """Covariance of the current search distribution, (n, n)."""

    @property
    def dimension(self) -> int:
        """Number of parameters n."""
        return int(self.mean.shape[0])

    @property
    def history(self) -> tuple[dict, ...]:
        """One summary dict per update (iteration, n_samples, return_max, return_mean, kl, ...)."""
        return tuple(dict(record) for record in self._history)

    @abc.abstractmethod
    def ask(self, n: int) -> np.ndarray:
        """Draw ``n`` parameter vectors, (n, dimension)."""

    @abc.abstractmethod
    def tell(self, thetas: Any, returns: Any) -> Any:
        """Update from rollouts ``thetas`` (N, dimension) and their ``returns`` (N,), maximised."""

    @abc.abstractmethod
    def state(self) -> dict:
        """JSON-serialisable state; ``type(self).from_state(self.state())`` continues bit-identically."""

    @classmethod
    @abc.abstractmethod
    def from_state(cls, state: dict) -> AskTellLearner:
        """Rebuild a learner from :meth:`state` output."""

    def save(self, path: str | os.PathLike) -> None:
        """Write :meth:`state` to ``path`` as JSON (atomically)."""
        atomic_write_json(path, self.state())

    @classmethod
    def load(cls, path: str | os.PathLike) -> AskTellLearner:
        """Read a learner saved with :meth:`save`."""
        with open(path, encoding="utf-8") as handle:
            return cls.from_state(json.load(handle))

    @classmethod
    def _check_state(cls, state: Any, keys: tuple[str, ...]) -> dict:
        if not isinstance(state, dict):
            raise LearnerStateError(
                f"state must be a dict from {cls.__name__}.state(), got {type(state).__name__}"
            )
        if state.get("kind") != cls.kind:
            raise LearnerStateError(f"state is of kind {state.get('kind')!r}, expected {cls.kind!r}")
        if state.get("format") != STATE_FORMAT:
            raise LearnerStateError(
                f"state has format {state.get('format')!r}, this version reads format {STATE_FORMAT}"
            )
        missing = [key for key in keys if key not in state]
        if missing:
            raise LearnerStateError(f"state lacks the fields {missing}")
        return state


class GaussianLearner(AskTellLearner):
    """A learner that samples from its own Gaussian N(mean, cov) with a seeded Generator.

    Subclasses implement :meth:`_update` (one update from validated rollouts) and, when they have extra
    settings, :meth:`_config`. ``seed`` is anything :func:`numpy.random.default_rng` accepts (an existing
    Generator is used, not copied). Instead of ``cov`` (pass None) its lower Cholesky factor
    ``cov_chol`` may be given.
    """

    def __init__(
        self, mean: Any, cov: Any, epsilon: float = 2.0, seed: Any = None, *, cov_chol: Any = None
    ) -> None:
        self._mean, self._cov, self._chol = validate.gaussian(mean, cov, cov_chol)
        self._epsilon = validate.positive(epsilon, "epsilon", unit="nats")
        self._rng = np.random.default_rng(seed)
        self._history: list[dict] = []

    @classmethod
    def create(
        cls, mean: Any, cov: Any, *, rollouts: int, epsilon: float, seed: Any, learner_options: dict
    ) -> GaussianLearner:
        """``cls(mean, cov, epsilon=epsilon, seed=seed, **learner_options)``; the batch size is the caller's."""
        validate.fields(learner_options, f"{cls.kind} options", cls.OPTIONS)
        return cls(mean, cov, epsilon=epsilon, seed=seed, **learner_options)

    @property
    def mean(self) -> np.ndarray:
        return self._mean

    @property
    def cov(self) -> np.ndarray:
        """``chol @ chol.T``; the learner samples and updates through :attr:`chol`."""
        return self._cov

    @property
    def chol(self) -> np.ndarray:
        """Lower Cholesky factor of :attr:`cov` (read-only)."""
        return self._chol

    @property
    def epsilon(self) -> float:
        """The KL bound in nats."""
        return self._epsilon

    @property
    def iteration(self) -> int:
        """Number of updates so far."""
        return len(self._history)

    @single_threaded
    def ask(self, n: int) -> np.ndarray:
        """``n`` draws theta = mean + L z, z ~ N(0, I), L the Cholesky factor of cov; shape (n, dimension)."""
        n = validate.integer(n, "n", minimum=1)
        return self._mean + self._rng.standard_normal((n, self.dimension)) @ self._chol.T

    @single_threaded
    def tell(self, thetas: Any, returns: Any) -> UpdateResult:
        """Update from any finite rollouts (N, dimension) with finite returns (N,); returns the result."""
        thetas, returns = check_batch(thetas, returns, self.dimension)
        result = self._update(thetas, returns)
        if result.chol is None:
            raise ValueError(
                f"{self.kind}: the updated covariance is singular; the search distribution is unchanged"
            )
        self._mean, self._cov, self._chol = validate.gaussian(result.mean, cov_chol=result.chol)
        self._history.append(
            batch_summary(
                self.iteration + 1,
                returns,
                eta=result.eta,
                xi=result.xi,
                kl=result.kl,
                kl_weights=result.kl_weights,
                ess=result.ess,
            )
        )
        return result

    @abc.abstractmethod
    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> UpdateResult:
        """One update of (self.mean, self.cov) from validated rollouts."""

    def _config(self) -> dict:
        return {"epsilon": self._epsilon}

    def state(self) -> dict:
        return {
            "kind": self.kind,
            "format": STATE_FORMAT,
            "mean": self._mean.tolist(),
            "cov_chol": self._chol.tolist(),
            "config": self._config(),
            "rng": generator_state(self._rng),
            "history": [dict(record) for record in self._history],
        }

    @classmethod
    def from_state(cls, state: dict) -> GaussianLearner:
        state = cls._check_state(state, ("mean", "cov_chol", "config", "rng", "history"))
        seed = generator_from_state(state["rng"])
        learner = cls(state["mean"], None, **state["config"], seed=seed, cov_chol=state["cov_chol"])
        learner._history = [dict(record) for record in state["history"]]
        return learner


class EREPS(GaussianLearner):
    """eREPS with the reverse-KL constrained M-step (the paper's learner), pycma-like.

    >>> import numpy as np
    >>> learner = EREPS(np.zeros(2), np.eye(2), epsilon=2.0, seed=1)
    >>> thetas = learner.ask(25)
    >>> thetas.shape
    (25, 2)
    >>> step = learner.tell(thetas, -np.sum((thetas - 1.0) ** 2, axis=1))  # returns, maximised
    >>> bool(step.kl <= 2.0 + 1e-9)  # the step stays within the KL bound
    True
    >>> bool(np.all(learner.mean > 0.0))  # towards the optimum at (1, 1)
    True

    Each ``tell`` applies :func:`update`: KL(weights || uniform) = epsilon for the weights and
    KL(pi_k || pi_{k+1}) <= epsilon for the new Gaussian.
    """

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> UpdateResult:
        return update(thetas, returns, self._mean, None, self._epsilon, cov_chol=self._chol)
