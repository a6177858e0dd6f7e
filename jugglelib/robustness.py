"""Robustness under model mismatch: policies evaluated on the nominal twin and on perturbed ones.

The study compares patterns that were made on the nominal model (jugglelib issue 18):

=================  ====================================================================================
group              the policies
=================  ====================================================================================
``learned``        eREPS's final means, one per seed, with the batch-size study's settings at N = 25
                   (the default :class:`~jugglelib.learning.LearnConfig`, ``python -m jugglelib sweep``)
``randomised``     the same protocol with domain randomisation: each episode on a variant drawn from
                   :data:`jugglelib.sim.catalogue.TRAINING`
``search_500``     the pattern search (:mod:`jugglelib.pattern_search`) from the expert with eREPS's
                   budget, 500 rollouts (:data:`EQUAL_BUDGET`), one per seed
``hand_tuned``     ``data/policies/hand_tuned.json``: the same search with 5,760 rollouts (reference row)
``expert``         ``data/policies/expert.json``, the start of both
=================  ====================================================================================

and any policy file given. Every policy is evaluated (:func:`jugglelib.experiments.evaluate_policy`: its
mean, ``rollouts`` rollouts capped at ``max_duration`` s, the evaluation noise stream of ``eval_seed``, so
every cell meets the same noise) on the variants of :data:`jugglelib.sim.catalogue.VARIANTS`; a group may
be given fewer variants (``columns``) and fewer rollouts per cell.

Work runs on an executor (:mod:`jugglelib.executors`) in two rounds: first the policies (learning runs and
searches, each into its own folder under ``out/runs/``; a finished one is reused, and a learned seed
whose run folder exists elsewhere, e.g. the batch-size study's, with the same settings is read from
there), then one task per (policy, variant) cell, each written to ``out/runs/cells/`` atomically and
reused by a rerun when the policy, the variant and the settings are the same. The results go to
``out/robustness.json`` (every rollout's duration and catches), ``out/robustness.md`` (the table) and
``out/robustness.png`` (the heat map); the evaluated policies are copied to ``out/policies/``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

from jugglelib import figures, validate
from jugglelib.executors import run_tasks
from jugglelib.experiments import evaluate_policy
from jugglelib.io import atomic_write_json, atomic_write_text, dumps_json
from jugglelib.learning import LearnConfig, RunFolder, learn_or_resume
from jugglelib.pattern_search import SearchConfig, search
from jugglelib.policy import JugglingPolicy
from jugglelib.sim.catalogue import HELD_OUT, TRAINING, VARIANTS
from jugglelib.sim.noise import NoiseModel, noise_to_dict
from jugglelib.sim.rollout import DEFAULT_NOISE, RolloutOptions
from jugglelib.validate import InputError

#: the pattern search with eREPS's budget of 20 episodes x 25 rollouts = 500 rollouts: 9 generations of
#: 10 candidates x 5 rollouts (450) and the validation of 5 finalists (start, final mean and the 3 best)
#: on 10 rollouts each (50). Spreads as ``hand_tuned.json``'s search (0.01 rad, 0.01 s).
EQUAL_BUDGET = SearchConfig(
    iterations=9,
    popsize=10,
    rollouts=5,
    max_duration=10.0,
    sigma_position=0.01,
    sigma_duration=0.01,
    validation_rollouts=10,
    finalists=3,
)

GROUPS = ("learned", "randomised", "search_500")


class RobustnessError(InputError):
    """A setting of the robustness study is out of range; the message names it."""


def search_budget(config: SearchConfig) -> int:
    """Rollouts a pattern search simulates at most: generations x candidates x K, plus the validation of
    the start, the final mean and the finalists."""
    return (
        config.iterations * config.popsize * config.rollouts
        + (2 + config.finalists) * config.validation_rollouts
    )


def _sha(policy: JugglingPolicy) -> str:
    """A fingerprint of a policy's contents (its JSON form)."""
    return hashlib.sha256(dumps_json(policy.to_dict()).encode()).hexdigest()[:16]


# --------------------------------------------------------------------------------------------------
# Round 1: the policies
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PolicyTask:
    """One policy of a seed group: a learning run or a search, into ``out`` (reused when finished)."""

    group: str
    seed: int
    out: str
    learn: LearnConfig | None = None
    search: SearchConfig | None = None
    start: str = ""  # the search's start policy file
    reuse: str | None = None  # a run folder to read a finished learned seed from, when its config matches


def make_policy(task: PolicyTask) -> dict[str, Any]:
    """Learn or search the task's policy (or reuse a finished one); returns its file and where it came from."""
    return _learned_policy(task) if task.learn is not None else _searched_policy(task)


def _learned_policy(task: PolicyTask) -> dict[str, Any]:
    """The task's learning run: a matching finished run in ``task.reuse`` or ``task.out``, else learned (or
    resumed: a run folder of other settings is refused by :func:`jugglelib.learning.learn`)."""
    started = time.perf_counter()
    config = dataclasses.replace(task.learn, nthread=1)
    for folder, source in ((task.reuse, f"reused {task.reuse}"), (task.out, "reused")):
        if folder is not None and RunFolder(folder).finished(config):
            return {"policy": str(RunFolder(folder).final_policy_file), "source": source, "seconds": 0.0}
    learn_or_resume(config, task.out, figures=False)
    final = RunFolder(task.out).final_policy_file
    return {"policy": str(final), "source": "learned", "seconds": time.perf_counter() - started}


def _searched_policy(task: PolicyTask) -> dict[str, Any]:
    """The task's pattern search from ``task.start`` (reused when ``task.out`` holds one of the same
    settings)."""
    started = time.perf_counter()
    config = dataclasses.replace(task.search, seed=task.seed, nthread=1)
    out = Path(task.out)
    record = {"search": repr(dataclasses.replace(config, nthread=None)), "start": task.start}
    if (out / "policy.json").exists() and (out / "search.json").exists():
        if json.loads((out / "search.json").read_text()).get("settings") == record:
            return {"policy": str(out / "policy.json"), "source": "reused search", "seconds": 0.0}
    start = JugglingPolicy.load(task.start)
    result = search(start, config)
    description = (
        f"Pattern search with eREPS's budget ({search_budget(config)} rollouts: {config.iterations} "
        f"generations x {config.popsize} candidates x {config.rollouts} rollouts capped at "
        f"{config.max_duration:g} s, validation of {2 + config.finalists} finalists on "
        f"{config.validation_rollouts}), seed {config.seed}, from {task.start} "
        "(jugglelib.robustness.EQUAL_BUDGET). Validation mean "
        f"{result.validation_mean:.2f} s (start {result.start_validation_mean:.2f} s)."
    )
    policy = result.policy.with_gaussian(None, None)
    policy = JugglingPolicy.from_dict(
        {**policy.to_dict(), "name": f"{task.group} seed {task.seed}", "description": description}
    )
    policy.save(out / "policy.json", overwrite=True)
    atomic_write_json(
        out / "search.json",
        {"settings": record, "validation_mean": result.validation_mean, "history": list(result.history)},
    )
    return {
        "policy": str(out / "policy.json"),
        "source": "searched",
        "seconds": time.perf_counter() - started,
    }


def _policy_cost(task: PolicyTask) -> float:
    """Rough run time: rollouts simulated (a learning run: episodes x N; a search: its budget)."""
    if task.learn is not None:
        return task.learn.episodes * task.learn.rollouts
    return search_budget(task.search)


# --------------------------------------------------------------------------------------------------
# Round 2: the cells
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CellTask:
    """The evaluation of one policy on one model variant of :data:`~jugglelib.sim.catalogue.VARIANTS`."""

    label: str  # the policy's row label, e.g. "learned seed 3"
    group: str
    seed: int | None
    policy: str  # policy file
    variant: str  # a name of VARIANTS
    rollouts: int
    max_duration: float
    eval_seed: int
    noise: NoiseModel | None
    out: str  # the cell's file


def cell_settings(task: CellTask, policy: JugglingPolicy) -> dict[str, Any]:
    """What a cell's result depends on; a stored cell with the same settings is reused."""
    return {
        "policy_sha": _sha(policy),
        "variant": VARIANTS[task.variant].to_dict(),
        "rollouts": task.rollouts,
        "max_duration": task.max_duration,
        "eval_seed": task.eval_seed,
        "noise": noise_to_dict(task.noise),
    }


def run_cell(task: CellTask) -> dict[str, Any]:
    """Evaluate the task's policy on its variant (or read the stored cell); the cell as a plain dict."""
    policy = JugglingPolicy.load(task.policy)
    settings = cell_settings(task, policy)
    out = Path(task.out)
    if out.exists():
        stored = json.loads(out.read_text())
        if stored.get("settings") == settings:
            return stored
    started = time.perf_counter()
    result = evaluate_policy(
        policy,
        rollouts=task.rollouts,
        seed=task.eval_seed,
        options=RolloutOptions(
            noise=task.noise, variant=VARIANTS[task.variant], max_duration=task.max_duration, nthread=1
        ),
    )
    cell = {
        "label": task.label,
        "group": task.group,
        "seed": task.seed,
        "variant": task.variant,
        "settings": settings,
        "durations": result["durations"],
        "catches": result["catches"],
        "mean_duration": result["mean_duration"],
        "full_duration_fraction": result["full_duration_fraction"],
        "seconds": time.perf_counter() - started,
    }
    atomic_write_json(out, cell)
    return cell


def _cell_cost(task: CellTask) -> float:
    return task.rollouts * task.max_duration


# --------------------------------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Study:
    """The robustness study's settings (see the module docstring); ``out`` is its results folder."""

    out: str
    seeds: tuple[int, ...] = tuple(range(10))
    rollouts: int = 30  # per cell of a single policy (the paper's evaluation: 30 rollouts of 120 s)
    seed_rollouts: int = 30  # per cell of a seed group's policy
    max_duration: float = 120.0
    eval_seed: int = 0
    noise: NoiseModel | None = DEFAULT_NOISE
    learn: LearnConfig = LearnConfig()  # the learned group's settings (the batch-size study's at N = 25)
    search: SearchConfig = EQUAL_BUDGET
    start: str = "data/policies/expert.json"  # the equal-budget search's start
    policies: tuple[str, ...] = ()  # single policy files: hand_tuned, expert, any given
    reuse: str | None = None  # folder of learned run folders seed_XXX to reuse (the batch-size study's)
    # the variants a group is evaluated on, ((group, (variant, ...)), ...); a group not named: all of them
    columns: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def __post_init__(self) -> None:
        for name in ("rollouts", "seed_rollouts", "eval_seed"):
            validate.integer(
                getattr(self, name), name, minimum=0 if name == "eval_seed" else 1, error=RobustnessError
            )
        validate.positive(self.max_duration, "max_duration", unit="s", error=RobustnessError)
        for seed in self.seeds:
            validate.integer(seed, "seeds[]", minimum=0, error=RobustnessError)
        for group, names in self.columns:
            for name in names:
                validate.one_of(name, f"columns of {group}", list(VARIANTS), error=RobustnessError)

    def variants_of(self, group: str) -> tuple[str, ...]:
        return dict(self.columns).get(group, tuple(VARIANTS))

    def policy_tasks(self) -> list[PolicyTask]:
        out = Path(self.out) / "runs"
        tasks = []
        for seed in self.seeds:
            base = dataclasses.replace(self.learn, seed=seed)
            reuse = None if self.reuse is None else str(Path(self.reuse) / f"seed_{seed:03d}")
            tasks.append(
                PolicyTask(
                    "learned", seed, str(out / "learned" / f"seed_{seed:03d}"), learn=base, reuse=reuse
                )
            )
            tasks.append(
                PolicyTask(
                    "randomised",
                    seed,
                    str(out / "randomised" / f"seed_{seed:03d}"),
                    learn=dataclasses.replace(base, randomization=TRAINING),
                )
            )
            tasks.append(
                PolicyTask(
                    "search_500",
                    seed,
                    str(out / "search_500" / f"seed_{seed:03d}"),
                    search=self.search,
                    start=self.start,
                )
            )
        return tasks

    def cell_tasks(self, made: Sequence[dict[str, Any]]) -> list[CellTask]:
        """The cells, given the policy files of :meth:`policy_tasks` (in order)."""
        rows: list[tuple[str, str, int | None, str]] = []
        for task, result in zip(self.policy_tasks(), made, strict=True):
            rows.append((f"{task.group} seed {task.seed}", task.group, task.seed, result["policy"]))
        rows.sort(key=lambda row: (GROUPS.index(row[1]), row[2]))
        for path in self.policies:
            rows.append((Path(path).stem, Path(path).stem, None, str(path)))
        cells = []
        for label, group, seed, path in rows:
            rollouts = self.seed_rollouts if seed is not None else self.rollouts
            for variant in self.variants_of(group):
                file = Path(self.out) / "runs" / "cells" / label.replace(" ", "_") / f"{variant}.json"
                cells.append(
                    CellTask(
                        label,
                        group,
                        seed,
                        path,
                        variant,
                        rollouts,
                        self.max_duration,
                        self.eval_seed,
                        self.noise,
                        str(file),
                    )
                )
        return cells

    def size(self) -> int:
        """Tasks in all: the policies and the cells (for a progress bar)."""
        cells = sum(len(self.seeds) * len(self.variants_of(g)) for g in GROUPS)
        singles = sum(len(self.variants_of(Path(path).stem)) for path in self.policies)
        return len(self.policy_tasks()) + cells + singles


def run_study(
    study: Study,
    *,
    executor: Executor | None = None,
    on_result: Callable[[int, Any], None] | None = None,
    command: str = "",
) -> dict[str, Any]:
    """Make the policies, evaluate every cell, write the results (see the module docstring)."""
    if not isinstance(study, Study):
        raise RobustnessError(f"study must be a jugglelib.robustness.Study, got {type(study).__name__}")
    out = Path(study.out)
    started = time.perf_counter()
    policy_tasks = study.policy_tasks()
    made = run_tasks(make_policy, policy_tasks, executor, on_result, cost=_policy_cost)
    policy_seconds = time.perf_counter() - started
    cell_tasks = study.cell_tasks(made)
    count = len(policy_tasks)

    def cell_done(i: int, result: Any) -> None:
        if on_result is not None:
            on_result(count + i, result)

    cells = run_tasks(run_cell, cell_tasks, executor, cell_done, cost=_cell_cost)
    for task in cell_tasks:  # the evaluated policies, for the notebook and the rerun test
        target = out / "policies" / f"{task.label.replace(' ', '_')}.json"
        if not target.exists() or target.read_bytes() != Path(task.policy).read_bytes():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(task.policy, target)
    report = {
        "command": command,
        "settings": {
            "seeds": list(study.seeds),
            "rollouts": study.rollouts,
            "seed_rollouts": study.seed_rollouts,
            "max_duration": study.max_duration,
            "eval_seed": study.eval_seed,
            "noise": noise_to_dict(study.noise),
            "learn": study.learn.to_dict(),
            "randomization": TRAINING.to_dict(),
            "search": repr(study.search),
            "search_budget": search_budget(study.search),
            "variants": {name: variant.to_dict() for name, variant in VARIANTS.items()},
            "held_out": list(HELD_OUT),
        },
        "policies": [
            {"group": t.group, "seed": t.seed, "source": m["source"], "seconds": m["seconds"]}
            for t, m in zip(policy_tasks, made, strict=True)
        ],
        "cells": [{k: v for k, v in cell.items() if k != "settings"} for cell in cells],
        "summary": summarise(cells, study.max_duration),
        "seconds": {"policies": policy_seconds, "total": time.perf_counter() - started},
    }
    atomic_write_json(out / "robustness.json", report)
    atomic_write_text(out / "robustness.md", table(report))
    save_heatmap(report, out / "robustness.png")
    atomic_write_json(out / "training_distribution.json", TRAINING.to_dict())
    return report


# --------------------------------------------------------------------------------------------------
# Summaries, the table and the heat map
# --------------------------------------------------------------------------------------------------


def summarise(cells: Sequence[dict[str, Any]], max_duration: float) -> dict[str, dict[str, dict[str, float]]]:
    """Per group and variant: over the group's policies, the median, minimum and maximum of the policies'
    mean juggling times (s), and the fraction of all their rollouts at the cap ``max_duration`` (s);
    ``policies`` counts them."""
    by: dict[str, dict[str, list[dict]]] = {}
    for cell in cells:
        by.setdefault(cell["group"], {}).setdefault(cell["variant"], []).append(cell)
    summary: dict[str, dict[str, dict[str, float]]] = {}
    for group, variants in by.items():
        summary[group] = {}
        for variant, group_cells in variants.items():
            means = np.array([c["mean_duration"] for c in group_cells])
            durations = np.concatenate([c["durations"] for c in group_cells])
            summary[group][variant] = {
                "median": float(np.median(means)),
                "min": float(means.min()),
                "max": float(means.max()),
                "at_cap": float(np.mean(durations >= max_duration)),
                "policies": len(group_cells),
            }
    return summary


def _order(report: dict[str, Any]) -> tuple[list[str], list[str]]:
    groups = list(dict.fromkeys(c["group"] for c in report["cells"]))
    return groups, list(report["settings"]["variants"])


def table(report: dict[str, Any]) -> str:
    """Markdown: one row per variant, one column per group; a seed group's entry is the median [range]
    of its policies' mean juggling times and the fraction of rollouts at the cap."""
    groups, variants = _order(report)
    summary = report["summary"]
    held_out = set(report["settings"]["held_out"])
    settings = report["settings"]
    header = ["variant"] + [
        f"{g} ({summary[g][next(iter(summary[g]))]['policies']} seeds)" if g in GROUPS else g for g in groups
    ]
    lines = [
        f"Mean juggling time of {settings['rollouts']} rollouts (single policies) or {settings['seed_rollouts']} "
        f"rollouts (each seed's policy) capped at {settings['max_duration']:g} s; for a seed group the median "
        "[min-max] over seeds; then the fraction of rollouts at the cap. * held-out variant (outside "
        "the randomised training distribution); - not evaluated.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for variant in variants:
        row = [variant + (" *" if variant in held_out else "")]
        for group in groups:
            s = summary[group].get(variant)
            if s is None:
                row.append("-")
            elif s["policies"] > 1:
                row.append(f"{s['median']:.1f} [{s['min']:.1f}-{s['max']:.1f}] s, {s['at_cap']:.2f}")
            else:
                row.append(f"{s['median']:.1f} s, {s['at_cap']:.2f}")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def heatmap_arrays(report: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    """(mean time, fraction at cap, row labels, column labels): one row per policy, NaN where not evaluated."""
    _, variants = _order(report)
    labels = list(dict.fromkeys(c["label"] for c in report["cells"]))
    mean = np.full((len(labels), len(variants)), np.nan)
    at_cap = np.full_like(mean, np.nan)
    for cell in report["cells"]:
        i, j = labels.index(cell["label"]), variants.index(cell["variant"])
        mean[i, j] = cell["mean_duration"]
        at_cap[i, j] = cell["full_duration_fraction"]
    return mean, at_cap, labels, variants


def save_heatmap(report: dict[str, Any], path: str | os.PathLike) -> None:
    mean, at_cap, rows, columns = heatmap_arrays(report)
    fig = figures.robustness(mean, at_cap, rows, columns, max_duration=report["settings"]["max_duration"])
    figures.save(fig, path)


def load(path: str | os.PathLike) -> dict[str, Any]:
    """A study's ``robustness.json``."""
    return json.loads(Path(path).read_text())
