"""Scripted search for a juggling pattern: CMA-ES on the mean return under noise.

The search objective of a reduced via-point vector theta (21 numbers, :data:`jugglelib.policy.PARAMETER_NAMES`) is

    J(theta) = (1/K) sum_k R(theta, noise_k)

the mean return R over K noisy rollouts, R given by the configured objective (:mod:`jugglelib.objective`;
by default the juggling duration D in s, the episodic return of :mod:`jugglelib.reward`, capped at
``max_duration``). Within one iteration every candidate meets the **same** K noise draws (common
random numbers: the noise of rollout k depends only on the iteration's seed and k), so candidates are
ranked on equal terms. A candidate that fails :func:`jugglelib.safety.check` is never simulated; it scores
the return of 0 s juggled (0 for the built-in objectives), below every safe candidate. The noise model and
the model variant are settings of :class:`SearchConfig` like the others.

The search runs CMA-ES (:class:`jugglelib.baselines.CMAES`, pycma drawing from a seeded Generator) over a
chosen subset of the 21 parameters (the others stay at the start pattern's values), started at the start
pattern with a diagonal Gaussian of ``sigma_position`` (rad) on via-point positions and ``sigma_duration``
(s) on durations. CMA-ES maximises J through ``f = -J``. After the last iteration the start pattern, the
final CMA-ES mean and the best candidates seen are re-evaluated on ``validation_rollouts`` fresh noise
draws; the best of them by that validation mean is the result (so one lucky batch of noise does not pick
the result).

Command line: ``python -m jugglelib search --policy IN.json --out OUT.json --iterations 30 --seed 0``.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jugglelib import validate
from jugglelib.baselines import CMAES
from jugglelib.learning import policies_from_thetas
from jugglelib.objective import DURATION, Objective
from jugglelib.policy import PARAMETER_NAMES, JugglingPolicy
from jugglelib.seeds import SEARCH_STREAM, VALIDATION_STREAM, learner_seed
from jugglelib.sim.noise import NoiseModel
from jugglelib.sim.rollout import DEFAULT_NOISE, RolloutOptions
from jugglelib.sim.variant import NOMINAL, ModelVariant
from jugglelib.validate import InputError

#: Parameter groups that ``parameters=`` accepts besides single names (regular expressions over the names).
PARAMETER_GROUPS: dict[str, str] = {
    "all": r".",
    "cycle": r"^cycle\.",
    "stroke": r"^stroke\.",
    "positions": r"\[rad\]$",
    "durations": r"\[s\]$",
}


class SearchError(InputError):
    """A search setting is out of range; the message names the setting, its value and the rule."""


@dataclass(frozen=True)
class SearchConfig:
    """Settings of one pattern search (units: s, rad)."""

    iterations: int = 30  # CMA-ES generations
    popsize: int = 12  # candidates per generation
    rollouts: int = 16  # K, noisy rollouts per candidate (common random numbers within a generation)
    max_duration: float = 10.0  # s, cap of each rollout
    sigma_position: float = 0.02  # rad, initial search spread of via-point positions
    sigma_duration: float = 0.01  # s, initial search spread of durations
    parameters: tuple[str, ...] = ("all",)  # group names (PARAMETER_GROUPS) or exact parameter names
    validation_rollouts: int = 50  # fresh noisy rollouts that pick the result among the finalists
    finalists: int = 4  # best candidates (by their generation's objective) that go to validation
    seed: int = 0
    noise: NoiseModel | None = DEFAULT_NOISE  # the environment noise (None: deterministic)
    nthread: int | None = None
    objective: Objective = DURATION  # a rollout's return R
    variant: ModelVariant = NOMINAL  # edits of the simulated model and controller

    def __post_init__(self) -> None:
        for name, minimum in (
            ("iterations", 1),
            ("popsize", 2),
            ("rollouts", 1),
            ("validation_rollouts", 1),
            ("finalists", 0),
            ("seed", 0),
        ):
            validate.integer(getattr(self, name), name, minimum=minimum, error=SearchError)
        for name in ("max_duration", "sigma_position", "sigma_duration"):
            validate.positive(getattr(self, name), name, error=SearchError)
        if self.nthread is not None:
            validate.integer(self.nthread, "nthread", minimum=1, error=SearchError)
        if not isinstance(self.objective, Objective):
            raise SearchError(f"objective must be a jugglelib.objective.Objective, got {self.objective!r}")
        self.rollout_options()  # raises on a bad noise model or variant
        free_indices(self.parameters)  # raises on unknown names

    def rollout_options(self) -> RolloutOptions:
        """How the candidates' rollouts run."""
        return RolloutOptions(
            noise=self.noise, variant=self.variant, max_duration=self.max_duration, nthread=self.nthread
        )


def free_indices(parameters: Sequence[str]) -> np.ndarray:
    """Sorted indices into the reduced vector of the named parameters (groups of :data:`PARAMETER_GROUPS` or names)."""
    if isinstance(parameters, str) or not parameters:
        raise SearchError(f"parameters must be a non-empty list of names or groups, got {parameters!r}")
    chosen: set[int] = set()
    for item in parameters:
        if item in PARAMETER_GROUPS:
            pattern = re.compile(PARAMETER_GROUPS[item])
            chosen.update(i for i, name in enumerate(PARAMETER_NAMES) if pattern.search(name))
        elif item in PARAMETER_NAMES:
            chosen.add(PARAMETER_NAMES.index(item))
        else:
            raise SearchError(
                f"parameters: {item!r} is neither a group {sorted(PARAMETER_GROUPS)} nor one of the 21 parameter "
                f"names (e.g. {PARAMETER_NAMES[0]!r})"
            )
    return np.array(sorted(chosen), dtype=np.intp)


def initial_sigmas(free: np.ndarray, sigma_position: float, sigma_duration: float) -> np.ndarray:
    """Initial standard deviation of each free parameter: rad for positions, s for durations."""
    return np.array([sigma_duration if PARAMETER_NAMES[i].endswith("[s]") else sigma_position for i in free])


@dataclass(frozen=True)
class CandidateScores:
    """J(theta) of a batch of candidates: the mean return over K common-noise rollouts; unsafe candidates
    are never simulated and score the return of 0 s juggled in every rollout."""

    returns: np.ndarray  # (n_candidates, K), the objective's
    durations: np.ndarray  # (n_candidates, K) s; zeros for unsafe candidates
    catches: np.ndarray  # (n_candidates, K)
    safe: np.ndarray  # (n_candidates,) bool

    @property
    def mean_return(self) -> np.ndarray:
        """J(theta) of each candidate, (n_candidates,)."""
        return self.returns.mean(axis=1)


def evaluate_candidates(
    base: JugglingPolicy,
    thetas: np.ndarray,
    *,
    seed: np.random.SeedSequence,
    rollouts: int,
    objective: Objective = DURATION,
    options: RolloutOptions | None = None,
    simulate: Callable | None = None,
    **settings: Any,
) -> CandidateScores:
    """Safety-check every candidate, then roll out each safe one ``rollouts`` times with the same noise ``seed``
    (``options``/``settings``: see :class:`jugglelib.sim.RolloutOptions`) and score it by ``objective``.

    ``simulate`` (default :func:`jugglelib.sim.rollouts`) is called as ``simulate(policy, rollouts, seed=...,
    options=...)`` only for candidates that passed the safety check.
    """
    from jugglelib import sim

    simulate = sim.rollouts if simulate is None else simulate
    options = RolloutOptions.of(options, settings)
    thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
    durations = np.zeros((len(thetas), rollouts))
    catches = np.zeros((len(thetas), rollouts), dtype=np.int64)
    safe = np.zeros(len(thetas), dtype=bool)
    # malformed, unsafe or (on this variant) infeasible candidates are never simulated
    policies, _ = policies_from_thetas(base, thetas, options.variant)
    for c, policy in enumerate(policies):
        if policy is None:
            continue
        safe[c] = True
        # the same noise for every candidate (sim.rollouts never advances a SeedSequence)
        result = simulate(policy, rollouts, seed=seed, options=options)
        durations[c] = result.durations
        catches[c] = result.catches
    returns = objective.returns(durations.ravel(), catches.ravel(), options.max_duration).reshape(
        durations.shape
    )
    return CandidateScores(returns, durations, catches, safe)


@dataclass(frozen=True)
class SearchResult:
    """The chosen pattern and the record of the search."""

    policy: JugglingPolicy  # best pattern found (no Gaussian attached)
    theta: np.ndarray  # (21,) its reduced vector
    validation_mean: float  # its mean return over the validation rollouts (s for the juggling duration)
    validation_catches: float  # its mean catches over the validation rollouts
    start_validation_mean: float  # the start pattern's mean return over the same validation rollouts
    history: tuple[dict, ...] = field(
        default=()
    )  # per generation: best / mean objective, sigma, unsafe count
    seconds: float = 0.0  # wall-clock time of the search


def search(
    policy: JugglingPolicy,
    config: SearchConfig = SearchConfig(),
    *,
    on_iteration: Callable[[dict], None] | None = None,
    simulate: Callable | None = None,
) -> SearchResult:
    """CMA-ES on J(theta) from ``policy``'s pattern over ``config.parameters``; see the module docstring."""
    if not isinstance(policy, JugglingPolicy):
        raise SearchError(f"policy must be a JugglingPolicy, got {type(policy).__name__}")
    if not isinstance(config, SearchConfig):
        raise SearchError(f"config must be a SearchConfig, got {type(config).__name__}")
    started = time.perf_counter()
    theta0 = policy.to_vector()
    free = free_indices(config.parameters)
    sigmas = initial_sigmas(free, config.sigma_position, config.sigma_duration)
    learner = CMAES(theta0[free], np.diag(sigmas**2), popsize=config.popsize, seed=learner_seed(config.seed))
    scoring = dict(objective=config.objective, options=config.rollout_options(), simulate=simulate)

    def full(x: np.ndarray) -> np.ndarray:
        thetas = np.tile(theta0, (len(x), 1))
        thetas[:, free] = x
        return thetas

    history: list[dict] = []
    candidates: list[tuple[float, np.ndarray]] = []
    for k in range(config.iterations):
        x = learner.ask()
        thetas = full(x)
        generation = evaluate_candidates(
            policy,
            thetas,
            seed=np.random.SeedSequence([config.seed, SEARCH_STREAM, k]),
            rollouts=config.rollouts,
            **scoring,
        )
        scores = generation.mean_return
        learner.tell(x, scores)
        best = int(np.argmax(scores))
        candidates.append((float(scores[best]), thetas[best]))
        record = {
            "iteration": k + 1,
            "best": float(scores[best]),
            "mean": float(scores.mean()),
            "best_catches": float(generation.catches[best].mean()),
            "unsafe": int((~generation.safe).sum()),
            "sigma": float(learner.history[-1]["sigma"]) if learner.history else float("nan"),
        }
        history.append(record)
        if on_iteration is not None:
            on_iteration(record)

    candidates.sort(key=lambda item: -item[0])
    finalists = [theta0, full(np.asarray(learner.mean)[None])[0]] + [
        t for _, t in candidates[: config.finalists]
    ]
    validation = evaluate_candidates(
        policy,
        np.array(finalists),
        seed=np.random.SeedSequence([config.seed, VALIDATION_STREAM]),
        rollouts=config.validation_rollouts,
        **scoring,
    )
    scores = np.where(validation.safe, validation.mean_return, -np.inf)
    pick = int(np.argmax(scores))
    theta = np.array(finalists[pick])
    theta.setflags(write=False)
    return SearchResult(
        policy=policy.from_vector(theta),
        theta=theta,
        validation_mean=float(validation.mean_return[pick]),
        validation_catches=float(validation.catches[pick].mean()),
        start_validation_mean=float(validation.mean_return[0]),
        history=tuple(history),
        seconds=time.perf_counter() - started,
    )
