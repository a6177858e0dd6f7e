"""Baselines behind the same ask/tell interface as :class:`jugglelib.asktell.EREPS`, for the ablations.

* :class:`PlainEREPS`: the original eREPS of the paper's appendix: the same sample weights (eta dual), but
  the new Gaussian is the plain weighted maximum-likelihood fit, whose KL(pi_k || pi_{k+1}) is not
  bounded. With N close to n (N = 25, n = 21) that fit is nearly singular and the KL overshoots epsilon
  by orders of magnitude; a tiny ridge keeps it a proper Gaussian so that sampling stays defined.
* :class:`CMAES`: CMA-ES from the ``cma`` package (pycma, [hansen2019] in docs/references.md). pycma **minimises**; the returns here are
  **maximised**, so the wrapper tells pycma ``f = -R``. pycma's default termination criteria stop it at
  once on flat binary rewards (all-equal returns trigger ``tolfun`` after one iteration and
  ``tolflatfitness`` when 3/4 of a population ties); :data:`CMA_FLAT_REWARD_OPTIONS` switches off the
  criteria that fire on flat or tied returns, so the search keeps going (pycma widens sigma instead).

All learners share :class:`jugglelib.asktell.AskTellLearner`: ``ask(n)``, ``tell(thetas, returns)``,
``mean``, ``cov``, ``history``, ``state()``/``from_state``, ``save``/``load``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import cma
import numpy as np
from scipy import linalg

from jugglelib import validate
from jugglelib.asktell import (
    STATE_FORMAT,
    AskTellLearner,
    GaussianLearner,
    batch_summary,
    check_batch,
    generator_from_state,
    generator_state,
)
from jugglelib.blas import single_threaded
from jugglelib.ereps import UpdateResult, kl_gaussian, update
from jugglelib.validate import InputError

__all__ = ["CMAES", "CMA_FLAT_REWARD_OPTIONS", "PlainEREPS"]


class PlainEREPS(GaussianLearner):
    """eREPS without the M-step constraint: mean and covariance are the weighted ML fit.

    ``ridge`` (dimensionless, >= 0) adds ``ridge * trace(cov_k)/n`` to the fit's diagonal so that it stays
    positive definite when N <= n or the weights concentrate on few samples; ``ridge = 0`` is the exact
    plain fit, and ``tell`` then raises a ValueError when that fit is singular. The result's ``kl`` is
    the KL(pi_k || pi_{k+1}) actually taken.
    """

    OPTIONS = ("ridge",)

    def __init__(
        self,
        mean: Any,
        cov: Any,
        epsilon: float = 2.0,
        seed: Any = None,
        ridge: float = 1e-10,
        *,
        cov_chol: Any = None,
    ) -> None:
        self._ridge = validate.number(ridge, "ridge", minimum=0.0, unit="relative to trace(cov)/n")
        super().__init__(mean, cov, epsilon=epsilon, seed=seed, cov_chol=cov_chol)

    def _config(self) -> dict:
        return {**super()._config(), "ridge": self._ridge}

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> UpdateResult:
        result = update(
            thetas, returns, self._mean, None, self._epsilon, constrained=False, cov_chol=self._chol
        )
        cov = result.cov + self._ridge * float(np.trace(self._cov)) / self.dimension * np.eye(self.dimension)
        try:
            mean, cov, chol = validate.gaussian(result.mean, cov, names=("mean", "fitted cov"))
        except ValueError as error:
            raise ValueError(
                f"PlainEREPS: the weighted fit of N = {thetas.shape[0]} rollouts in n = {self.dimension} "
                f"dimensions (effective sample size {result.ess:.3g}) is singular with ridge = {self._ridge}; "
                f"use ridge > 0 ({error})"
            ) from None
        kl = kl_gaussian(self._mean, None, mean, cov, cov0_chol=self._chol)
        return dataclasses.replace(result, cov=cov, chol=chol, kl=kl)


CMA_FLAT_REWARD_OPTIONS: dict[str, Any] = {
    # all-equal returns: current and historic f-range 0 < tolfun/tolfunhist would stop pycma at once
    "tolfun": 0.0,
    "tolfunhist": 0.0,
    # >= 3/4 of the population tied at the best f (common with binary rewards) counts as "flat"
    "tolflatfitness": math.inf,
    # a flat reward landscape shows no improvement and a mean that drifts slowly
    "tolstagnation": 0,
    "tolxstagnation": False,
    "maxiter": math.inf,
    "maxfevals": math.inf,
    # quiet and file-free
    "verbose": -9,
    "verb_log": 0,
    "verb_disp": 0,
}
"""pycma options that keep CMA-ES running on flat or tied returns (see the module docstring)."""


class _GeneratorNormal:
    """pycma's ``randn`` option drawing from a numpy Generator (pycma's default uses global numpy state)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.standard_normal(shape)


class CMAES(AskTellLearner):
    """CMA-ES (pycma) as an ask/tell learner that maximises returns.

    pycma runs in whitened coordinates z, with theta = mean_0 + L_0 z (L_0 the Cholesky factor of the
    initial ``cov``), started at z = 0 with sigma_0 = 1 and identity covariance, so its initial search
    distribution is N(mean, cov) (up to pycma's tie-breaking factor exp(1e-4 i/n) on the initial C).
    Every population has ``popsize`` members (pycma's default 4 + 3 ln n when None); ``tell`` must
    follow ``ask``. ``options`` (JSON-serialisable values) override :data:`CMA_FLAT_REWARD_OPTIONS`.
    pycma draws its normal variates from a Generator seeded by ``seed`` (a Generator passed as ``seed``
    is copied, not advanced), never from numpy's global state. ``state()`` records the initial
    configuration and every told batch; ``from_state`` replays them, which reproduces the run
    bit-identically.
    """

    OPTIONS = tuple(cma.CMAOptions())  # pycma's own option names

    def __init__(
        self, mean: Any, cov: Any, popsize: int | None = None, seed: Any = None, options: dict | None = None
    ) -> None:
        rng = np.random.default_rng(seed)
        self._setup(mean, cov, popsize, dict(options or {}), generator_state(rng))

    @classmethod
    def create(
        cls, mean: Any, cov: Any, *, rollouts: int, epsilon: float, seed: Any, learner_options: dict
    ) -> CMAES:
        """CMA-ES with one population per update (``popsize = rollouts``); it has no KL bound, so
        ``epsilon`` is not used. ``learner_options`` are pycma options (they override
        :data:`CMA_FLAT_REWARD_OPTIONS`)."""
        validate.fields(learner_options, "CMAES options (pycma's)", cls.OPTIONS)
        return cls(mean, cov, popsize=rollouts, seed=seed, options=learner_options)

    def _setup(self, mean: Any, cov: Any, popsize: int | None, options: dict, rng_state: dict) -> None:
        self._mean0, self._cov0, self._chol0 = validate.gaussian(mean, cov)
        n = self._mean0.shape[0]
        if popsize is None:
            popsize = 4 + int(3 * math.log(n))
        self._popsize = validate.integer(popsize, "popsize", minimum=2)
        try:
            json.dumps(options, allow_nan=False)
        except (TypeError, ValueError) as error:
            raise InputError(
                f"options must be JSON-serialisable (they are saved with the state): {error}"
            ) from None
        self._options = options
        self._rng_state0 = rng_state
        settings = {**CMA_FLAT_REWARD_OPTIONS, **options}
        settings.update(
            popsize=self._popsize, seed=math.nan, randn=_GeneratorNormal(generator_from_state(rng_state))
        )
        self._es = cma.CMAEvolutionStrategy(np.zeros(n), 1.0, settings)
        self._told: list[dict] = []
        self._history: list[dict] = []
        self._pending: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def popsize(self) -> int:
        """Rollouts per ask/tell."""
        return self._popsize

    def _search_z(self) -> tuple[np.ndarray, np.ndarray]:
        """pycma's search Gaussian in its whitened coordinates z: mean and sigma^2 * scaled C."""
        scaling = np.asarray(self._es.sigma_vec.scaling, dtype=float) * np.ones(self._mean0.shape[0])
        cov_z = self._es.sigma**2 * np.outer(scaling, scaling) * np.asarray(self._es.sm.covariance_matrix)
        return np.array(self._es.mean, dtype=float), 0.5 * (cov_z + cov_z.T)

    @property
    def mean(self) -> np.ndarray:
        mean = self._mean0 + self._chol0 @ self._search_z()[0]
        mean.setflags(write=False)
        return mean

    @property
    def cov(self) -> np.ndarray:
        cov = self._chol0 @ self._search_z()[1] @ self._chol0.T
        cov = 0.5 * (cov + cov.T)
        cov.setflags(write=False)
        return cov

    def stop(self) -> dict:
        """pycma's termination criteria met so far (empty while it keeps searching)."""
        return dict(self._es.stop())

    @single_threaded
    def ask(self, n: int | None = None) -> np.ndarray:
        """One population, (popsize, dimension); ``n`` must be None or equal ``popsize``."""
        n = self._popsize if n is None else validate.integer(n, "n", minimum=1)
        if n != self._popsize:
            raise ValueError(
                f"n = {n}: CMAES samples exactly popsize = {self._popsize} per ask (set at construction)"
            )
        z = np.asarray(self._es.ask(n), dtype=float)
        thetas = self._mean0 + z @ self._chol0.T
        self._pending = (z, thetas.copy())
        return thetas

    @single_threaded
    def tell(self, thetas: Any, returns: Any) -> None:
        """Tell pycma f = -returns for the population of the last ``ask`` (rows may be modified rollouts)."""
        thetas, returns = check_batch(thetas, returns, self.dimension)
        if self._pending is None:
            raise RuntimeError(
                "CMAES.tell must follow ask: pycma updates from the population it sampled last"
            )
        if thetas.shape[0] != self._popsize:
            raise ValueError(f"thetas has {thetas.shape[0]} rows, expected popsize = {self._popsize}")
        z, asked = self._pending
        if not np.array_equal(thetas, asked):
            z = linalg.solve_triangular(self._chol0, (thetas - self._mean0).T, lower=True).T
        # the KL is affine invariant: take it in pycma's coordinates; check pi_k before pycma moves on
        before = validate.gaussian(*self._search_z(), names=("CMA-ES mean", "CMA-ES covariance"))
        self._es.tell(list(z), list(-returns))  # pycma minimises: f = -return
        self._pending = None
        self._told.append({"thetas": thetas.tolist(), "returns": returns.tolist()})
        kl = kl_gaussian(before[0], before[1], *self._search_z())
        self._history.append(
            batch_summary(len(self._history) + 1, returns, kl=kl, sigma=float(self._es.sigma))
        )

    def state(self) -> dict:
        return {
            "kind": self.kind,
            "format": STATE_FORMAT,
            "mean": self._mean0.tolist(),
            "cov": self._cov0.tolist(),
            "popsize": self._popsize,
            "options": dict(self._options),
            "rng": dict(self._rng_state0),
            "told": [dict(batch) for batch in self._told],
            "pending_ask": self._pending is not None,
        }

    @classmethod
    def from_state(cls, state: dict) -> CMAES:
        state = cls._check_state(state, ("mean", "cov", "popsize", "options", "rng", "told", "pending_ask"))
        learner = cls.__new__(cls)
        learner._setup(state["mean"], state["cov"], state["popsize"], dict(state["options"]), state["rng"])
        for batch in state["told"]:
            learner.ask()
            learner.tell(batch["thetas"], batch["returns"])
        if state["pending_ask"]:
            learner.ask()
        return learner
