"""Improve: a budgeted search from the panel's current pattern, in a background thread, cancellable.

The search is the paper's learner, episodic REPS with the reverse-KL bounded M-step (:mod:`jugglelib.ereps`),
run by :func:`jugglelib.learning.learn` itself, into a temporary run folder that is removed at the end: by
default 20 episodes of 25 noisy rollouts, the learner's budget of 500. It starts at the current pattern with the pattern's Gaussian covariance (the exploration width of
the loaded policy), or, for a pattern without one, the expert's width (0.007 rad on positions and 0.007 s on
durations, chosen by the 60-seed study in ``data/results/exploration_width/``).

Why eREPS and not the pattern search (:mod:`jugglelib.pattern_search`, CMA-ES): at this budget the learner
is the one with the evidence. From ``expert.json`` its final mean juggles the full 10 s in 97% of 60 seeds
(``data/results/batch_size/``, N = 25), while the CMA-ES baseline with the same 500 rollouts reaches a final
mean of 7.95 s (``data/results/ablation/``); the scripted pattern search ranks candidates on 16 common-noise
rollouts each, so 500 rollouts buy it under three generations.

Only safe and feasible samples are simulated: the learner's screening
(:func:`jugglelib.learning.policies_from_thetas`) refuses a sample that fails the safety check
(:mod:`jugglelib.safety`) or the torque and clearance checks (:mod:`jugglelib.sim.feasibility`); it is
never simulated and scores 0 s.

The thread runs the rollouts (native code that releases the interpreter) and the learner updates at a
lower scheduling priority, so the kernel's thread stays free for the sliders. :meth:`Improver.cancel`
stops it at the end of the running episode.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jugglelib.learning import LearnConfig, learn
from jugglelib.policy import N_PARAMETERS, JugglingPolicy, PolicyError
from jugglelib.validate import InputError

__all__ = ["DEFAULT_WIDTH", "ImproveError", "ImproveProgress", "Improver", "describe", "improve_config"]

#: Exploration width (rad on positions, s on durations) for a pattern without a Gaussian: the expert's
#: (data/policies/expert.json; chosen by data/results/exploration_width/).
DEFAULT_WIDTH = 0.007


class ImproveError(InputError):
    """Improve cannot start from this pattern (the message says why)."""


class _Cancelled(Exception):
    """Raised from the episode callback to stop :func:`jugglelib.learning.learn` when Improve is cancelled."""


def improve_config(**settings) -> LearnConfig:
    """The learning settings of an Improve run: the paper's protocol (:class:`LearnConfig` defaults) with
    one simulation thread (the other core stays with the kernel); ``settings`` override them."""
    return LearnConfig(**{"policy": "(the panel's pattern)", "nthread": 1, **settings})


@dataclass(frozen=True)
class ImproveProgress:
    """Where a run stands after an episode (returns in s)."""

    episode: int  # episodes done
    episodes: int
    best: float  # best return of any rollout so far
    mean: float  # mean return of the last episode
    rollouts: int  # rollouts simulated so far (unsafe or infeasible samples are not)
    state: str  # "running", "done", "cancelled" or "failed"
    message: str = ""


class Improver:
    """One Improve run from ``start`` (a pattern in the reduced view) with ``config``.

    ``on_progress(progress)`` is called from the worker thread after every episode and at the end;
    ``on_done(improver)`` once at the end. :attr:`result` is the learner's final mean as a policy (with its
    Gaussian) when the run finished, None when it was cancelled or failed. Nothing is kept on disk (the
    run folder of :func:`jugglelib.learning.learn` is a temporary one).
    """

    def __init__(
        self,
        start: JugglingPolicy,
        config: LearnConfig | None = None,
        *,
        on_progress: Callable[[ImproveProgress], None] | None = None,
        on_done: Callable[[Improver], None] | None = None,
    ):
        if not isinstance(start, JugglingPolicy):
            raise ImproveError(f"start must be a JugglingPolicy, got {type(start).__name__}")
        self.config = improve_config() if config is None else config
        if not isinstance(self.config, LearnConfig):
            raise ImproveError(
                f"config must be a jugglelib.learning.LearnConfig, got {type(self.config).__name__}"
            )
        try:
            mean = start.to_vector(strict=True)
        except PolicyError as exc:
            raise ImproveError(f"Improve searches the reduced view; {exc}") from exc
        cov = start.cov if start.cov is not None else np.diag(np.full(N_PARAMETERS, DEFAULT_WIDTH**2))
        self.start = start.with_gaussian(mean, cov)
        self.on_progress, self.on_done = on_progress, on_done
        self.result: JugglingPolicy | None = None
        self.progress = ImproveProgress(0, self.config.episodes, 0.0, 0.0, 0, "running")
        self._cancel = threading.Event()
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name="jugglelib-improve", daemon=True)

    def start_thread(self) -> Improver:
        """Start the search in its thread; returns self."""
        self._thread.start()
        return self

    def cancel(self) -> None:
        """Stop after the running episode (nothing is loaded)."""
        self._cancel.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Until the run ended (True) or ``timeout`` s passed (False)."""
        return self.finished.wait(timeout)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        _lower_priority()
        config, start = self.config, self.start
        best, rollouts, state, message = 0.0, 0, "done", ""

        def on_episode(k: int, evaluation) -> None:
            nonlocal best, rollouts
            returns = evaluation.returns  # the config's objective (by default the juggling duration, s)
            rollouts += int(evaluation.safe.sum())
            best = max(best, float(returns.max()))
            self._report(
                ImproveProgress(k + 1, config.episodes, best, float(returns.mean()), rollouts, "running")
            )
            if self._cancel.is_set():
                raise _Cancelled

        try:
            if self._cancel.is_set():
                raise _Cancelled
            with tempfile.TemporaryDirectory(prefix="jugglelib-improve-") as folder:
                result = learn(
                    config, Path(folder) / "run", on_episode=on_episode, figures=False, start=start
                )
            mean = np.asarray(result.mean)
            self.result = start.from_vector(mean).with_gaussian(mean, result.cov)
        except _Cancelled:  # nothing to load
            state = "cancelled"
        except Exception as exc:  # the panel shows it; the traceback stays with the thread's exception
            state, message = "failed", f"{type(exc).__name__}: {exc}"
            raise
        finally:
            last = self.progress
            self.progress = ImproveProgress(
                last.episode, last.episodes, best, last.mean, rollouts, state, message
            )
            self._report(self.progress)
            try:
                if self.on_done is not None:
                    self.on_done(self)
            finally:
                self.finished.set()

    def _report(self, progress: ImproveProgress) -> None:
        self.progress = progress
        if self.on_progress is not None:
            self.on_progress(progress)


#: Niceness added to Improve's thread (and the simulation threads it starts): the kernel's thread, which
#: answers the sliders, gets the cores first. Linux gives each thread its own niceness (setpriority(2)).
NICENESS = 10


def _lower_priority() -> None:
    """Lower the calling thread's scheduling priority by :data:`NICENESS` where the OS allows (Linux)."""
    try:
        os.setpriority(
            os.PRIO_PROCESS, threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0) + NICENESS
        )
    except (AttributeError, OSError):  # no per-thread priorities here: Improve still runs, just unniced
        pass


def describe(progress: ImproveProgress) -> str:
    """The progress in words, for the panel."""
    head = {
        "running": f"episode {progress.episode} of {progress.episodes}",
        "done": f"done: {progress.episodes} episodes",
        "cancelled": f"cancelled after {progress.episode} of {progress.episodes} episodes",
        "failed": f"failed after {progress.episode} episodes: {progress.message}",
    }[progress.state]
    return (
        f"{head}; best return so far {progress.best:.2f} s, last episode's mean {progress.mean:.2f} s, "
        f"{progress.rollouts} rollouts"
    )
