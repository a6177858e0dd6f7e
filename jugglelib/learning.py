"""The paper's learning protocol in simulation: episodes of rollouts, eREPS updates, a run folder on disk.

One episode: the learner's Gaussian over the reduced via-point vector is sampled ``rollouts`` times
(``ask``), each sample becomes a :class:`~jugglelib.policy.JugglingPolicy` (``expert.from_vector``), is
safety-checked and simulated once under environment noise, its return is given by the objective (by
default its juggling duration: s, the paper's binary reward summed, capped at ``max_duration``), and the
learner is updated (``tell``). A sample that fails the safety check is never simulated; it scores the
return of a rollout that juggled 0 s (on the robot it would be refused before moving), which teaches the
learner to stay inside the limits.

The research settings of a run are objects in its :class:`LearnConfig`: the noise model
(:class:`jugglelib.sim.NoiseModel`, or None), the objective (:mod:`jugglelib.objective`), the model
variant (:class:`jugglelib.sim.ModelVariant`), optionally a distribution of variants drawn once per
episode (domain randomisation, :mod:`jugglelib.sim.randomization`) and the learner with its options
(``algorithm`` and ``learner_options``, :mod:`jugglelib.learners`). ``config.json`` records all of them in full, so a run can
be repeated exactly, and ``resume`` refuses a config that differs from the stored one.

Reproducibility: the learner draws from its own seeded Generator (saved in its state); the simulation
noise of episode ``k`` comes from ``SeedSequence([seed, NOISE_STREAM, k])`` (:mod:`jugglelib.seeds`), so
an episode's rollouts do not depend on how earlier episodes were executed, interrupted or resumed.

Run folder (``out``)::

    config.json                 the LearnConfig
    start_policy.json           a copy of the start policy (with its Gaussian): resume needs no other file
    episodes/episode_007.npz    thetas (N, 21), returns (N,), catches (N,), safe (N,) of episode 7,
                                durations (N,) s when the objective is not the juggling duration itself,
                                and with domain randomisation the episode's variant (a JSON string)
    learner/episode_007.json    learner state after episode 7's update (resume point)
    final_policy.json           expert pattern at the final mean, with the final Gaussian
    summary.json                per-episode figures (mean/best return, KL, eta, xi)
    figures/learning_curve.png  return of every rollout per episode (the paper's Figure 4)

Every file is written atomically; an episode counts as done once its learner state is on disk.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jugglelib import learners, objective, validate
from jugglelib.asktell import AskTellLearner
from jugglelib.io import atomic_write_json, atomic_write_npz
from jugglelib.objective import DURATION, JugglingDuration, Objective
from jugglelib.policy import JugglingPolicy, PolicyError
from jugglelib.safety import UnsafeTrajectoryError, check
from jugglelib.seeds import RANDOMIZATION_STREAM, episode_seed, learner_seed
from jugglelib.sim.noise import NoiseModel, noise_from_dict, noise_to_dict
from jugglelib.sim.randomization import VariantDistribution
from jugglelib.sim.rollout import DEFAULT_NOISE, RolloutOptions
from jugglelib.sim.variant import NOMINAL, ModelVariant
from jugglelib.validate import InputError


class ConfigError(InputError):
    """A learning setting is out of range; the message names it, its value and the limit."""


@dataclass(frozen=True)
class LearnConfig:
    """Settings of one learning run (the paper's protocol by default), the research settings included."""

    policy: str = "data/policies/expert.json"  # start policy with a Gaussian (path)
    episodes: int = 20  # number of eREPS updates
    rollouts: int = 25  # rollouts per episode (N)
    epsilon: float = 2.0  # KL bound (nats)
    max_duration: float = 10.0  # s, a rollout stops after this much juggling
    seed: int = 0  # learner draws and simulation noise
    algorithm: str = "ereps"  # a name of jugglelib.learners.LEARNERS
    noise: NoiseModel | None = DEFAULT_NOISE  # the environment noise (None: deterministic simulation)
    nthread: int | None = None  # simulation threads (None: all cores)
    objective: Objective = DURATION  # a rollout's return
    variant: ModelVariant = NOMINAL  # edits of the simulated model and controller
    learner_options: dict[str, Any] = field(default_factory=dict)  # the learner's own options
    # domain randomisation: each episode's rollouts run on one variant drawn from this distribution, its
    # edits applied after ``variant``'s (None: every episode on ``variant``); see episode_variant
    randomization: VariantDistribution | None = None

    def __post_init__(self) -> None:
        validate.integer(self.episodes, "episodes", minimum=1, error=ConfigError)
        validate.integer(self.rollouts, "rollouts", minimum=2, error=ConfigError)
        validate.positive(self.epsilon, "epsilon", unit="nats", error=ConfigError)
        validate.positive(self.max_duration, "max_duration", unit="s", error=ConfigError)
        validate.integer(self.seed, "seed", minimum=0, error=ConfigError)
        validate.one_of(self.algorithm, "algorithm", sorted(learners.LEARNERS), error=ConfigError)
        if self.nthread is not None:
            validate.integer(self.nthread, "nthread", minimum=1, error=ConfigError)
        for name, kind in (
            ("noise", NoiseModel),
            ("objective", Objective),
            ("variant", ModelVariant),
            ("randomization", VariantDistribution),
        ):
            value = getattr(self, name)
            optional = name in ("noise", "randomization")
            if not isinstance(value, kind) and not (optional and value is None):
                raise ConfigError(
                    f"{name} must be a {kind.__module__}.{kind.__name__}"
                    + (" or None" if optional else "")
                    + f", got {value!r}"
                )
        validate.fields(
            self.learner_options,
            f"learner_options of {self.algorithm}",
            learners.learner_class(self.algorithm).OPTIONS,
            error=ConfigError,
        )

    def to_dict(self) -> dict[str, Any]:
        """Every setting as JSON values; the research settings in full (what ``config.json`` holds)."""
        return {
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)},
            "noise": noise_to_dict(self.noise),
            "objective": self.objective.to_dict(),
            "variant": self.variant.to_dict(),
            "learner_options": dict(self.learner_options),
            "randomization": None if self.randomization is None else self.randomization.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LearnConfig:
        """The config of a :meth:`to_dict`. A run folder written before the research settings were
        recorded has ``"noise": true`` or ``false`` (the default noise model or none) and lacks the rest
        (the defaults, which were then the only possible settings)."""
        validate.fields(data, "config", [f.name for f in dataclasses.fields(cls)], error=ConfigError)
        settings = dict(data)
        if settings.get("noise") is True or settings.get("noise") is False:
            settings["noise"] = DEFAULT_NOISE.to_dict() if settings["noise"] else None
        if "noise" in settings:
            settings["noise"] = noise_from_dict(settings["noise"])
        if "objective" in settings:
            settings["objective"] = objective.from_dict(settings["objective"])
        if "variant" in settings:
            settings["variant"] = ModelVariant.from_dict(settings["variant"])
        if settings.get("randomization") is not None:
            settings["randomization"] = VariantDistribution.from_dict(settings["randomization"])
        return cls(**settings)

    def without_threads(self) -> dict[str, Any]:
        """The settings that determine the result (the thread count does not)."""
        data = self.to_dict()
        data.pop("nthread")
        return data

    def rollout_options(self, episode: int | None = None) -> RolloutOptions:
        """How the episodes' rollouts run (those of ``episode``, with its drawn variant, when given)."""
        variant = self.variant if episode is None else episode_variant(self, episode)
        return RolloutOptions(
            noise=self.noise, variant=variant, max_duration=self.max_duration, nthread=self.nthread
        )


def episode_variant(config: LearnConfig, k: int) -> ModelVariant:
    """The model variant of episode ``k``: ``config.variant``, followed, with domain randomisation, by
    the edits of one draw of ``config.randomization`` from ``Generator(SeedSequence([seed,
    RANDOMIZATION_STREAM, k]))`` (so it depends on the seed and ``k`` only, see
    :mod:`jugglelib.sim.randomization` for why one draw per episode)."""
    if config.randomization is None:
        return config.variant
    rng = np.random.default_rng(episode_seed(config.seed, k, RANDOMIZATION_STREAM))
    drawn = config.randomization.draw(rng)
    return ModelVariant(f"{config.variant.name} + {drawn.name}", config.variant.edits + drawn.edits)


# --------------------------------------------------------------------------------------------------
# Rollouts of parameter vectors
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Evaluation:
    """Outcome of simulating parameter vectors: returns (the objective's), durations (s), catches, and
    which ones were safe (an unsafe one was never simulated: 0 s, 0 catches)."""

    returns: np.ndarray
    durations: np.ndarray
    catches: np.ndarray
    safe: np.ndarray
    reasons: tuple[str, ...] = field(default=())


def policies_from_thetas(
    base: JugglingPolicy, thetas: np.ndarray, variant: ModelVariant = NOMINAL
) -> tuple[list[JugglingPolicy | None], list[str]]:
    """Policies for each row of ``thetas`` (None where the sample is malformed, unsafe or infeasible on the
    model ``variant`` the rollouts run on: its torques or clearance, :mod:`jugglelib.sim.feasibility`) and
    the reasons."""
    policies: list[JugglingPolicy | None] = []
    reasons: list[str] = []
    for theta in thetas:
        try:
            policy = base.from_vector(theta)
            check(policy)
        except (PolicyError, UnsafeTrajectoryError) as exc:
            policies.append(None)
            reasons.append(str(exc))
        else:
            policies.append(policy)
            reasons.append("")
    from jugglelib.sim import feasibility  # torque and clearance need the model

    return feasibility.screen(policies, reasons, variant=variant)


def evaluate_thetas(
    base: JugglingPolicy,
    thetas: np.ndarray,
    *,
    seed: np.random.SeedSequence | int,
    objective: Objective = DURATION,
    options: RolloutOptions | None = None,
    **settings: Any,
) -> Evaluation:
    """Simulate one rollout per safe row of ``thetas`` (``options``/``settings``: see
    :class:`jugglelib.sim.RolloutOptions`); unsafe rows are never simulated and score as 0 s juggled.
    Returns the ``objective``'s returns with the durations and catches behind them."""
    from jugglelib import sim

    options = RolloutOptions.of(options, settings)
    thetas = np.asarray(thetas, dtype=float)
    policies, reasons = policies_from_thetas(base, thetas, options.variant)
    safe = np.array([p is not None for p in policies])
    durations = np.zeros(len(policies))
    catches = np.zeros(len(policies), dtype=int)
    if safe.any():
        result = sim.rollouts(
            [p for p in policies if p is not None], seed=np.random.default_rng(seed), options=options
        )
        durations[safe] = result.durations
        catches[safe] = result.catches
    returns = objective.returns(durations, catches, options.max_duration)
    return Evaluation(returns, durations, catches, safe, tuple(reasons))


def run_episode(
    learner: AskTellLearner, start: JugglingPolicy, config: LearnConfig, k: int
) -> tuple[np.ndarray, Evaluation]:
    """Episode ``k`` of the protocol: ``config.rollouts`` samples of the learner and one rollout of each
    (the noise and the model variant of episode k) with the config's objective, before the update; unsafe
    or infeasible samples score as 0 s juggled, unsimulated."""
    thetas = learner.ask(config.rollouts)
    evaluation = evaluate_thetas(
        start,
        thetas,
        seed=episode_seed(config.seed, k),
        objective=config.objective,
        options=config.rollout_options(k),
    )
    return thetas, evaluation


# --------------------------------------------------------------------------------------------------
# The learning loop and its run folder
# --------------------------------------------------------------------------------------------------


def make_learner(config: LearnConfig, start: JugglingPolicy) -> AskTellLearner:
    """The configured learner with its options, started at the start policy's Gaussian."""
    if start.mean is None:
        raise ConfigError(f"policy {config.policy} has no Gaussian (mean and cov) to start learning from")
    return learners.create(
        config.algorithm,
        start.mean,
        start.cov,
        rollouts=config.rollouts,
        epsilon=config.epsilon,
        seed=np.random.default_rng(learner_seed(config.seed)),
        learner_options=config.learner_options,
    )


@dataclass(frozen=True)
class LearnResult:
    out: Path
    config: LearnConfig
    mean: np.ndarray
    cov: np.ndarray
    returns: np.ndarray  # (episodes, N), the objective's (s for the juggling duration)
    catches: np.ndarray  # (episodes, N)
    history: tuple[dict, ...]


class RunFolder:
    """The one owner of a learning run folder (the module docstring lists its files): every file name, every
    reader, and the check that it holds a finished run of given settings (as pycma's ``CMADataLogger`` owns
    its files).

    One numbering: episode ``k`` counts from 0 in the code and in the file names (``episode_000.npz`` is the
    first episode); only what people read (progress bars, figures, video labels, ``render --episodes``)
    counts from 1, converted where it is shown.
    """

    CONFIG = "config.json"
    START_POLICY = "start_policy.json"
    FINAL_POLICY = "final_policy.json"
    SUMMARY = "summary.json"
    LEARNING_CURVE = "figures/learning_curve.png"

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)

    def episode_file(self, k: int) -> Path:
        return self.out / "episodes" / f"episode_{k:03d}.npz"

    def learner_file(self, k: int) -> Path:
        """The learner state after episode ``k``'s update."""
        return self.out / "learner" / f"episode_{k:03d}.json"

    @property
    def config_file(self) -> Path:
        return self.out / self.CONFIG

    @property
    def start_policy_file(self) -> Path:
        """The copy of the start policy (with its Gaussian) the run began from."""
        return self.out / self.START_POLICY

    @property
    def final_policy_file(self) -> Path:
        return self.out / self.FINAL_POLICY

    @property
    def summary_file(self) -> Path:
        return self.out / self.SUMMARY

    @property
    def learning_curve_file(self) -> Path:
        return self.out / self.LEARNING_CURVE

    def completed_episodes(self) -> int:
        """Number of episodes whose rollouts and learner state are both on disk (consecutive from 0)."""
        k = 0
        while self.episode_file(k).exists() and self.learner_file(k).exists():
            k += 1
        return k

    def read_config(self) -> LearnConfig:
        try:
            return LearnConfig.from_dict(json.loads(self.config_file.read_text()))
        except FileNotFoundError as exc:
            raise ConfigError(f"{self.out} is not a learning run folder (no {self.CONFIG})") from exc

    def finished(self, config: LearnConfig) -> bool:
        """Whether the folder holds a finished run of ``config``'s settings (the thread count aside): the
        same config, all its episodes and the final policy."""
        return (
            self.final_policy_file.exists()
            and self.config_file.exists()
            and self.completed_episodes() == config.episodes
            and self.read_config().without_threads() == config.without_threads()
        )

    def start_policy(self) -> JugglingPolicy:
        """The policy the run started from: the folder's copy; for a folder written before runs kept one,
        the config's path as stored, else that relative path under a folder above the run."""
        if self.start_policy_file.exists():
            return JugglingPolicy.load(self.start_policy_file)
        stored = Path(self.read_config().policy)
        if stored.is_absolute() or stored.exists():
            return JugglingPolicy.load(stored)
        for parent in self.out.resolve().parents:
            if (parent / stored).exists():
                return JugglingPolicy.load(parent / stored)
        raise ConfigError(
            f"{self.out} has no {self.START_POLICY}, and its start policy {stored} is not found from here "
            f"nor above the folder"
        )

    def final_policy(self) -> JugglingPolicy:
        return JugglingPolicy.load(self.final_policy_file)

    def sampling_mean(self, k: int) -> np.ndarray:
        """The mean of the Gaussian episode ``k``'s rollouts were drawn from: the start policy's for k = 0,
        else the learner's after episode k - 1."""
        if k == 0:
            return self.start_policy().mean
        algorithm = self.read_config().algorithm
        return learners.learner_class(algorithm).load(self.learner_file(k - 1)).mean

    def load_episodes(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """Returns and catches (count, N) of episodes 0 .. count - 1."""
        returns, catches = [], []
        for k in range(count):
            with np.load(self.episode_file(k)) as data:
                returns.append(data["returns"])
                catches.append(data["catches"])
        return np.array(returns), np.array(catches)


def learn(
    config: LearnConfig,
    out: str | os.PathLike,
    *,
    resume: bool = False,
    on_episode: Callable[[int, Evaluation], None] | None = None,
    figures: bool = True,
    start: JugglingPolicy | None = None,
) -> LearnResult:
    """Run (or, with ``resume``, continue) the learning protocol into the run folder ``out``.

    ``on_episode(k, evaluation)`` is called after each episode (progress bars; an exception raised there
    stops the run, which ``resume`` continues). ``start``: the start policy (with a Gaussian) when it is
    not the file ``config.policy`` (the tuning panel's pattern); either way the folder keeps a copy, which
    a resumed run starts from. A resumed run gives the same result as an uninterrupted one with the same
    config, bit for bit.
    """
    folder = RunFolder(out)
    if resume:
        stored = folder.read_config()
        if stored.without_threads() != config.without_threads():
            raise ConfigError(
                f"cannot resume {folder.out}: its config {stored.to_dict()} differs from {config.to_dict()}"
            )
        start = folder.start_policy() if start is None else start
        done = folder.completed_episodes()
        learner = (
            make_learner(config, start)
            if done == 0
            else learners.learner_class(config.algorithm).load(folder.learner_file(done - 1))
        )
    else:
        if folder.config_file.exists():
            raise ConfigError(
                f"{folder.out} already holds a run; pass resume=True (--resume) or choose another folder"
            )
        start = JugglingPolicy.load(config.policy) if start is None else start
        learner = make_learner(config, start)
        start.save(folder.start_policy_file, overwrite=True)
        atomic_write_json(folder.config_file, config.to_dict())
        done = 0
    plain_duration = isinstance(config.objective, JugglingDuration)  # then returns are the durations
    for k in range(done, config.episodes):
        thetas, evaluation = run_episode(learner, start, config, k)
        durations = {} if plain_duration else {"durations": evaluation.durations}
        if config.randomization is not None:  # the variant this episode drew, as JSON
            durations["variant"] = np.array(json.dumps(episode_variant(config, k).to_dict()))
        atomic_write_npz(
            folder.episode_file(k),
            thetas=thetas,
            returns=evaluation.returns,
            catches=evaluation.catches,
            safe=evaluation.safe,
            **durations,
        )
        learner.tell(thetas, evaluation.returns)
        learner.save(folder.learner_file(k))
        if on_episode is not None:
            on_episode(k, evaluation)
    returns, catches = folder.load_episodes(config.episodes)
    final = start.from_vector(learner.mean).with_gaussian(learner.mean, learner.cov)
    final = _named(final, f"learned ({config.algorithm}, seed {config.seed})")
    final.save(folder.final_policy_file, overwrite=True)
    history = tuple(learner.history)
    atomic_write_json(
        folder.summary_file,
        {
            "config": config.to_dict(),
            "mean_return": returns.mean(axis=1),
            "best_return": returns.max(axis=1),
            "history": list(history),
        },
    )
    if figures:
        from jugglelib import figures as figs

        figs.save_learning_curve(
            returns, folder.learning_curve_file, title=f"{config.algorithm}, seed {config.seed}"
        )
    return LearnResult(folder.out, config, learner.mean, learner.cov, returns, catches, history)


def learn_or_resume(config: LearnConfig, out: str | os.PathLike, **options: Any) -> LearnResult:
    """:func:`learn` into ``out``, resuming the run there if the folder holds one (of the same settings:
    one of other settings is refused); ``options`` as for :func:`learn`."""
    return learn(config, out, resume=RunFolder(out).config_file.exists(), **options)


def _named(policy: JugglingPolicy, name: str) -> JugglingPolicy:
    return dataclasses.replace(
        policy, name=name, description=f"{name}: the learner's final mean, with its Gaussian."
    )
