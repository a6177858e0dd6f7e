"""The paper's experiments in simulation: evaluation, batch-size study, endurance, ablation.

Each study is a pure-ish function of its settings and seeds that writes its results (JSON) and figure
into a folder; the command-line subcommands in :mod:`jugglelib.cli` are thin wrappers. Seed studies fan
out over an executor (:mod:`jugglelib.executors`); every task carries its own seed and runs with one
simulation thread, so a study's numbers do not depend on the executor.

The research settings reach every study: the learning studies take them in their
:class:`~jugglelib.learning.LearnConfig` (noise model, objective, model variant, learner and options),
the evaluation and the endurance test take :class:`~jugglelib.sim.RolloutOptions` (noise model, model
variant, cap; a learning run's own are ``LearnConfig.rollout_options()``). They
always report juggling durations (s), the paper's measure, whatever objective the learner maximised.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

from jugglelib import figures
from jugglelib.executors import run_tasks
from jugglelib.io import atomic_write_json
from jugglelib.learning import LearnConfig, RunFolder, learn_or_resume
from jugglelib.policy import JugglingPolicy
from jugglelib.seeds import ENDURANCE_STREAM, EVALUATION_STREAM, episode_seed
from jugglelib.sim.rollout import RolloutOptions

# --------------------------------------------------------------------------------------------------
# Evaluation of a policy's pattern (its mean)
# --------------------------------------------------------------------------------------------------


#: How an evaluation's rollouts run by default: the documented noise on the nominal model, capped at
#: 120 s (the paper's evaluation, ``PAPER["evaluation"]``)
EVALUATION_OPTIONS = RolloutOptions(max_duration=120.0)
#: How the endurance test's tries run by default: capped at 33 min (the paper's run, ``PAPER["endurance"]``)
ENDURANCE_OPTIONS = RolloutOptions(max_duration=33 * 60.0)


def evaluate_policy(
    policy: JugglingPolicy,
    *,
    rollouts: int = 30,
    seed: int = 0,
    options: RolloutOptions | None = None,
    **settings: Any,
) -> dict[str, Any]:
    """Juggling durations (s) and catches of ``rollouts`` rollouts of the policy's own pattern.

    ``options`` (default :data:`EVALUATION_OPTIONS`) with the keyword ``settings`` applied on top: how the
    rollouts run (noise, model variant, cap, threads; :class:`jugglelib.sim.RolloutOptions`), e.g. a run's
    ``LearnConfig.rollout_options()`` with another cap.
    """
    from jugglelib import safety, sim

    options = RolloutOptions.of(EVALUATION_OPTIONS if options is None else options, settings)
    max_duration = options.max_duration
    safety.check(policy)
    result = sim.rollouts(
        policy,
        rollouts,
        seed=np.random.default_rng(episode_seed(seed, 0, EVALUATION_STREAM)),
        options=options,
    )
    durations = np.asarray(result.durations, dtype=float)
    return {
        "policy": policy.name,
        "rollouts": rollouts,
        "max_duration": max_duration,
        "seed": seed,
        "durations": durations.tolist(),
        "catches": np.asarray(result.catches).tolist(),
        "mean_duration": float(durations.mean()),
        "full_duration_fraction": float(np.mean(durations >= max_duration)),
    }


def evaluate_policies(
    paths: Sequence[str | os.PathLike], out: str | os.PathLike | None = None, **kwargs
) -> dict[str, Any]:
    """Evaluate each policy file (same seeds for all; ``kwargs`` those of :func:`evaluate_policy`) and draw
    the comparison (the paper's Figure 3(b))."""
    results = {}
    for path in paths:
        policy = JugglingPolicy.load(path)
        results[policy.name or Path(path).stem] = evaluate_policy(policy, **kwargs)
    report = {"policies": results}
    if out is not None:
        out = Path(out)
        atomic_write_json(out / "evaluation.json", report)
        durations = {name: r["durations"] for name, r in results.items()}
        cap = next(iter(results.values()))["max_duration"]
        figures.save(
            figures.evaluation(durations, max_duration=cap),
            out / "evaluation.png",
        )
    return report


# --------------------------------------------------------------------------------------------------
# One seed of a study: learn, then evaluate the final mean
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SeedTask:
    """One learning run of a study and the evaluation of its final mean."""

    config: LearnConfig
    out: str  # run folder of this seed (resumed if it exists)
    eval_rollouts: int = 10
    eval_max_duration: float = 10.0


def run_seed(task: SeedTask) -> dict[str, Any]:
    """Learn (or resume) into ``task.out``, then evaluate the final policy mean; a plain dict of figures."""
    config = dataclasses.replace(task.config, nthread=1)
    result = learn_or_resume(config, task.out, figures=False)
    final = RunFolder(task.out).final_policy()
    evaluation = evaluate_policy(
        final,
        rollouts=task.eval_rollouts,
        seed=config.seed,
        options=config.rollout_options(),
        max_duration=task.eval_max_duration,
    )
    return {
        "seed": config.seed,
        "rollouts": config.rollouts,
        "algorithm": config.algorithm,
        "episode_mean_return": result.returns.mean(axis=1).tolist(),
        "kl": [record.get("kl", float("nan")) for record in result.history],
        "final_mean_duration": evaluation["mean_duration"],
        "final_durations": evaluation["durations"],
    }


def _task_cost(task: SeedTask) -> float:
    """Rough run time of a seed task: rollouts simulated (CMA-ES and eREPS cost alike)."""
    return task.config.episodes * task.config.rollouts


def _seed_tasks(
    base: LearnConfig, out: Path, seeds: Sequence[int], **variants: Sequence[Any]
) -> list[SeedTask]:
    key, values = next(iter(variants.items()))
    tasks = []
    for value in values:
        for seed in seeds:
            config = dataclasses.replace(base, seed=int(seed), **{key: value})
            tasks.append(SeedTask(config, str(out / "runs" / f"{key}_{value}" / f"seed_{seed:03d}")))
    return tasks


def batch_size_study(
    base: LearnConfig,
    out: str | os.PathLike,
    *,
    sizes: Sequence[int] = (10, 25, 50),
    seeds: Sequence[int] = range(20),
    executor: Executor | None = None,
    on_result: Callable[[int, Any], None] | None = None,
) -> dict[str, Any]:
    """Final-policy juggling time over ``seeds`` at each batch size (the paper's Figure 3(a))."""
    out = Path(out)
    tasks = _seed_tasks(base, out, list(seeds), rollouts=list(sizes))
    results = run_tasks(run_seed, tasks, executor, on_result, cost=_task_cost)
    by_size = {n: [r["final_mean_duration"] for r in results if r["rollouts"] == n] for n in sizes}
    report = {
        "config": base.to_dict(),
        "sizes": list(sizes),
        "seeds": list(seeds),
        "final_mean_duration": {str(n): v for n, v in by_size.items()},
        "full_duration_fraction": {
            str(n): float(np.mean(np.asarray(v) >= base.max_duration)) for n, v in by_size.items()
        },
        "runs": results,
    }
    atomic_write_json(out / "batch_size.json", report)
    figures.save(figures.batch_size_study(by_size, max_duration=base.max_duration), out / "batch_size.png")
    return report


def ablation_study(
    base: LearnConfig,
    out: str | os.PathLike,
    *,
    algorithms: Sequence[str] = ("ereps", "plain-ereps", "cma-es"),
    seeds: Sequence[int] = range(5),
    executor: Executor | None = None,
    on_result: Callable[[int, Any], None] | None = None,
) -> dict[str, Any]:
    """eREPS vs plain eREPS vs CMA-ES on the same seeds and budget, with the per-episode KL."""
    out = Path(out)
    tasks = _seed_tasks(base, out, list(seeds), algorithm=list(algorithms))
    results = run_tasks(run_seed, tasks, executor, on_result, cost=_task_cost)
    curves = {
        a: np.array([r["episode_mean_return"] for r in results if r["algorithm"] == a]) for a in algorithms
    }
    kls = {a: np.array([r["kl"] for r in results if r["algorithm"] == a]) for a in algorithms}
    report = {
        "config": base.to_dict(),
        "algorithms": list(algorithms),
        "seeds": list(seeds),
        "final_mean_duration": {
            a: [r["final_mean_duration"] for r in results if r["algorithm"] == a] for a in algorithms
        },
        "median_kl": {a: np.nanmedian(k, axis=0).tolist() for a, k in kls.items()},
        "runs": results,
    }
    atomic_write_json(out / "ablation.json", report)
    figures.save(figures.ablation(curves, kls, epsilon=base.epsilon), out / "ablation.png")
    return report


# --------------------------------------------------------------------------------------------------
# Endurance
# --------------------------------------------------------------------------------------------------


def endurance(
    policy: JugglingPolicy,
    out: str | os.PathLike | None = None,
    *,
    tries: int = 3,
    seed: int = 0,
    options: RolloutOptions | None = None,
    **settings: Any,
) -> dict[str, Any]:
    """The policy mean juggles until its first drop, ``tries`` times: durations, catches. ``options``
    (default :data:`ENDURANCE_OPTIONS`, capped at 33 min) and ``settings`` as for :func:`evaluate_policy`."""
    from jugglelib import safety, sim

    options = RolloutOptions.of(ENDURANCE_OPTIONS if options is None else options, settings)
    max_duration = options.max_duration
    safety.check(policy)
    result = sim.rollouts(
        policy,
        tries,
        seed=np.random.default_rng(episode_seed(seed, 0, ENDURANCE_STREAM)),
        options=options,
    )
    report = {
        "policy": policy.name,
        "tries": tries,
        "max_duration": max_duration,
        "durations": np.asarray(result.durations, dtype=float).tolist(),
        "catches": np.asarray(result.catches).tolist(),
        "reached_max": bool(np.any(np.asarray(result.durations) >= max_duration)),
    }
    if out is not None:
        atomic_write_json(Path(out) / "endurance.json", report)
    return report


# --------------------------------------------------------------------------------------------------
# The results table: paper vs this simulation, generated from data/results/
# --------------------------------------------------------------------------------------------------

#: The paper's figures [ploeger2020]: abstract, Sec. 5, Figures 3-4 and App. A (real robot unless said
#: otherwise); the one table both the results table (:func:`results_table`, README) and notebook 03's
#: side-by-side table (:func:`jugglelib.notebook.paper_vs_simulation`) read
PAPER = {
    "learning": "consistent 10 s juggling from episode 10; all 25 samples juggle 10 s at episode 20 (real robot)",
    "capped_in_last_episode": "25 of 25 (episode 20)",
    "experience": "56 min of experience for 20 episodes of 25 rollouts",
    "hand_tuned": "tuned by hand; 66.52 s mean over 30 rollouts capped at 120 s",
    "fresh_seeds": "not reported (no held-out seeds)",
    "evaluation": "learned 106.82 s vs hand-tuned 66.52 s (mean of 30 rollouts capped at 120 s, real robot)",
    "endurance": "33 min, about 4500 catches (second try; 15 min on the first)",
    "batch_size": "60 seeds at N = 10, 25, 50: N = 25 converged most often (simulation)",
    "ablation": "argued in words: without the bound on the M-step the KL between policies exceeds epsilon",
    "robustness": "learned 106.82 s vs hand-tuned 66.52 s on the real robot: both made in simulation or by "
    "hand and run on a robot that differs from any model (mean of 30 rollouts capped at 120 s)",
}


def _load(path: Path) -> dict | None:
    import json

    return json.loads(path.read_text()) if path.exists() else None


def _evaluation_over_seeds(evaluation: dict | None) -> tuple[str, str, str] | None:
    """The evaluation row over the learned means of several seeds (names "learned ..."), or None."""
    if evaluation is None:
        return None
    learned, others = [], []
    for name, result in evaluation["policies"].items():
        if name.startswith("learned"):
            learned.append(result)
        else:
            others.append(f"{name} {result['mean_duration']:.2f} s")
    if not learned:
        return None
    means = np.array([r["mean_duration"] for r in learned])
    capped = sum(r["full_duration_fraction"] == 1.0 for r in learned)
    cap = learned[0]["max_duration"]
    text = (
        f"learned means of {len(learned)} seeds: mean {means.mean():.2f} s, median {np.median(means):.2f} s, "
        f"range {means.min():.2f}-{means.max():.2f} s, {capped} of {len(learned)} reach {cap:.0f} s in all "
        f"{learned[0]['rollouts']} rollouts"
    )
    return ("evaluation over seeds", PAPER["evaluation"], text + (f"; {', '.join(others)}" if others else ""))


def _endurance_over_seeds(reports: list[dict]) -> str:
    """One line for several endurance reports: per policy, the tries that reached the cap, and the catches."""
    parts = []
    for report in reports:
        reached = sum(d >= report["max_duration"] for d in report["durations"])
        parts.append(
            f"{report['policy']}: {reached} of {report['tries']} tries reach {report['max_duration'] / 60:.0f} min"
            f" (longest {max(report['durations']) / 60:.1f} min, {max(report['catches'])} catches)"
        )
    return "; ".join(parts)


def _robustness_row(report: dict | None) -> tuple[str, str, str] | None:
    """The robustness study's row: per group the nominal figure and the median over the variants."""
    if report is None:
        return None
    summary, settings = report["summary"], report["settings"]
    variants = [name for name in settings["variants"] if name != "nominal"]

    def figure(group: str, variant: str) -> str:
        s = summary[group][variant]
        spread = f" [{s['min']:.2f}-{s['max']:.2f}]" if s["policies"] > 1 else ""
        return f"{group} {s['median']:.2f} s{spread}"

    nominal = "; ".join(figure(g, "nominal") for g in summary if "nominal" in summary[g])
    across = "; ".join(
        f"{g} {np.median([summary[g][v]['median'] for v in variants if v in summary[g]]):.2f} s"
        for g in summary
    )
    worst = "; ".join(
        f"{g} {min((v for v in variants if v in summary[g]), key=lambda v: summary[g][v]['median'])}"
        for g in summary
    )
    text = (
        f"nominal model: {nominal} (seed groups: median [range] over {len(settings['seeds'])} seeds); "
        f"median over the {len(variants)} perturbed twins: {across}; worst twin: {worst} "
        f"({settings['rollouts']} rollouts per single policy, {settings['seed_rollouts']} per seed, capped at "
        f"{settings['max_duration']:.0f} s; `data/results/robustness/`)"
    )
    return ("robustness (model mismatch)", PAPER["robustness"], text)


def results_table(results: str | os.PathLike) -> str:
    """Markdown table of the paper's claims next to the figures in ``results`` (missing studies are marked)."""
    results = Path(results)
    rows = []
    run = _load(RunFolder(results / "learn").summary_file)
    if run is not None:
        means = run["mean_return"]
        first_full = next(
            (k + 1 for k, m in enumerate(run["best_return"]) if m >= run["config"]["max_duration"]), None
        )
        rows.append(
            (
                f"learning curve (Figure 4; seed {run['config']['seed']})",
                PAPER["learning"],
                f"episode mean return {means[0]:.2f} s -> {means[-1]:.2f} s over {len(means)} episodes of "
                f"{run['config']['rollouts']}; first 10 s rollout in episode {first_full}",
            )
        )
    batch = _load(results / "batch_size" / "batch_size.json")
    if batch is not None:
        full = batch["full_duration_fraction"]
        means = {n: float(np.mean(v)) for n, v in batch["final_mean_duration"].items()}
        seeds = len(batch["seeds"])
        if "25" in full:
            rows.append(
                (
                    "learning (N = 25, 20 episodes)",
                    PAPER["learning"],
                    f"final mean juggles the full {batch['config']['max_duration']:.0f} s in {100 * full['25']:.0f}% of {seeds} seeds (goal: 90%)",
                )
            )
        rows.append(
            (
                "batch-size study",
                PAPER["batch_size"],
                "; ".join(f"N = {n}: mean {m:.2f} s, {100 * full[n]:.0f}% full" for n, m in means.items())
                + f" ({seeds} seeds each)",
            )
        )
    else:
        rows.append(
            ("learning / batch-size study", PAPER["learning"], "not run yet: `python -m jugglelib sweep`")
        )
    evaluation = _load(results / "evaluation" / "evaluation.json")
    if evaluation is not None:
        parts = [f"{name} {r['mean_duration']:.2f} s" for name, r in evaluation["policies"].items()]
        any_result = next(iter(evaluation["policies"].values()))
        rows.append(
            (
                "evaluation",
                PAPER["evaluation"],
                " vs ".join(parts)
                + f" (mean of {any_result['rollouts']} rollouts capped at {any_result['max_duration']:.0f} s)",
            )
        )
    else:
        rows.append(("evaluation", PAPER["evaluation"], "not run yet: `python -m jugglelib evaluate`"))
    seeds_row = _evaluation_over_seeds(_load(results / "evaluation_seeds" / "evaluation.json"))
    if seeds_row is not None:
        rows.append(seeds_row)
    endurance_report = _load(results / "endurance" / "endurance.json")
    if endurance_report is not None:
        tries = ", ".join(
            f"{d / 60:.1f} min / {c} catches"
            for d, c in zip(endurance_report["durations"], endurance_report["catches"], strict=True)
        )
        rows.append(("endurance", PAPER["endurance"], f"{endurance_report['tries']} tries: {tries}"))
    else:
        rows.append(("endurance", PAPER["endurance"], "not run yet: `python -m jugglelib endurance`"))
    reports = [_load(path) for path in sorted((results / "endurance_seeds").glob("*/endurance.json"))]
    if reports:
        rows.append(("endurance over seeds", PAPER["endurance"], _endurance_over_seeds(reports)))
    ablation = _load(results / "ablation" / "ablation.json")
    if ablation is not None:
        parts = [
            f"{a}: final mean {np.mean(ablation['final_mean_duration'][a]):.2f} s, median KL up to {np.nanmax(ablation['median_kl'][a]):.3g} nats"
            for a in ablation["algorithms"]
        ]
        rows.append(
            (
                "ablation",
                PAPER["ablation"],
                "; ".join(parts)
                + f" ({len(ablation['seeds'])} seeds, epsilon {ablation['config']['epsilon']})",
            )
        )
    else:
        rows.append(("ablation", PAPER["ablation"], "not run yet: `python -m jugglelib ablation`"))
    robust = _robustness_row(_load(results / "robustness" / "robustness.json"))
    if robust is not None:
        rows.append(robust)
    lines = ["| claim | paper | this simulation |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines) + "\n"
