"""The learners by name: the one registry behind the configs, the command line, the session and run folders.

==============  =====================================  ===============================================
name            class                                   options (``learner_options`` in a config)
==============  =====================================  ===============================================
``ereps``       :class:`jugglelib.asktell.EREPS`        none: the KL bound is the study's ``epsilon``
``plain-ereps`` :class:`jugglelib.baselines.PlainEREPS` ``ridge`` (relative to trace(cov)/n)
``cma-es``      :class:`jugglelib.baselines.CMAES`      pycma's options; ``popsize`` is the batch size
==============  =====================================  ===============================================

A new learner implements :class:`jugglelib.asktell.AskTellLearner` (``create``, ``ask``, ``tell``,
``state``, ``from_state``) and is added to :data:`LEARNERS` under its name. Saved learner states name their
class (``"kind": "EREPS"``), which :func:`load` maps back through the same registry.
"""

from __future__ import annotations

import json
import os
from typing import Any

from jugglelib import validate
from jugglelib.asktell import EREPS, AskTellLearner, LearnerStateError
from jugglelib.baselines import CMAES, PlainEREPS

LEARNERS: dict[str, type[AskTellLearner]] = {"ereps": EREPS, "plain-ereps": PlainEREPS, "cma-es": CMAES}


def learner_class(algorithm: str) -> type[AskTellLearner]:
    """The class registered under ``algorithm`` (an error lists the names)."""
    return LEARNERS[validate.one_of(algorithm, "algorithm", sorted(LEARNERS))]


def create(
    algorithm: str,
    mean: Any,
    cov: Any,
    *,
    rollouts: int,
    epsilon: float,
    seed: Any,
    learner_options: dict | None = None,
) -> AskTellLearner:
    """A new learner of ``algorithm`` at N(mean, cov) for ``rollouts`` rollouts per update, KL bound
    ``epsilon`` (nats), drawing from ``seed``, with its own ``learner_options`` (see the table above)."""
    cls = learner_class(algorithm)
    options = dict(learner_options or {})
    return cls.create(mean, cov, rollouts=rollouts, epsilon=epsilon, seed=seed, learner_options=options)


def from_state(state: Any) -> AskTellLearner:
    """The learner that ``state`` (a dict from ``learner.state()``) describes, whichever its class."""
    kinds = {cls.kind: cls for cls in LEARNERS.values()}
    kind = state.get("kind") if isinstance(state, dict) else None
    if kind not in kinds:
        raise LearnerStateError(f"learner state of unknown kind {kind!r}; known: {sorted(kinds)}")
    return kinds[kind].from_state(state)


def load(path: str | os.PathLike) -> AskTellLearner:
    """Read a learner saved with ``learner.save(path)``, whichever its class."""
    with open(path, encoding="utf-8") as handle:
        return from_state(json.load(handle))
