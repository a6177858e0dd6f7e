"""Helpers the notebooks share.

The notebooks run in two modes: interactively (full-length cells) and headless in the test suite, where
long cells are shortened. The single switch is the environment variable ``JUGGLELIB_TEST_MODE``; every
notebook reads it through :func:`running_as_test`, never directly.

* :func:`running_as_test`, :func:`choose`: the two modes;
* :func:`repository_root`: the checkout a notebook runs in (its data, policies and results), wherever the
  kernel was started;
* :class:`Checks`: the numerical checks of a notebook, recorded as they run and asserted at its end;
* :func:`wilson_interval`: a confidence interval for a success rate (notebook 03's seed studies);
* :func:`compare_runs`: two learning-run folders compared episode by episode, byte for byte;
* :func:`paper_vs_simulation`: notebook 03's side-by-side table of the paper's figures and the committed
  results (``data/results/``), with what makes each pair comparable or not.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

TEST_MODE_VARIABLE = "JUGGLELIB_TEST_MODE"


def running_as_test() -> bool:
    """True when the notebook runs headless in the test suite (``JUGGLELIB_TEST_MODE`` set to 1/true/yes)."""
    value = os.environ.get(TEST_MODE_VARIABLE, "").strip().lower()
    return value in {"1", "true", "yes", "on"}


def choose(full, quick):
    """Return ``quick`` in test mode and ``full`` otherwise (e.g. ``n_episodes = choose(20, 2)``)."""
    return quick if running_as_test() else full


def repository_root(start: str | os.PathLike | None = None) -> Path:
    """The jugglelib checkout at or above ``start`` (default: the working folder): the nearest folder
    holding both ``jugglelib/`` and ``notebooks/``. A notebook runs in ``notebooks/`` (JupyterLab, the test
    suite) or at the root (``jupytext --execute`` from there); this finds the root from either.
    """
    here = Path.cwd() if start is None else Path(start)
    for folder in (here.resolve(), *here.resolve().parents):
        if (folder / "jugglelib").is_dir() and (folder / "notebooks").is_dir():
            return folder
    raise FileNotFoundError(
        f"{here} is not inside a jugglelib checkout (no folder above holds jugglelib/ and notebooks/)"
    )


@dataclass
class Checks:
    """The numerical checks of a notebook: each is recorded (and printed) where it is made, and
    :meth:`assert_all` at the end fails the notebook if any did not pass."""

    results: dict[str, bool] = field(default_factory=dict)

    def __call__(self, name: str, passed, detail: str = "") -> bool:
        """Record check ``name`` and print ``[ok]`` or ``[FAIL]`` with the detail (measured values)."""
        if name in self.results:
            raise ValueError(f"check {name!r} is recorded twice; every check needs its own name")
        self.results[name] = bool(passed)
        print(f"[{'ok' if passed else 'FAIL'}] {name}" + (f": {detail}" if detail else ""))
        return bool(passed)

    def assert_all(self) -> None:
        """Print every check and raise AssertionError naming those that failed."""
        for name, passed in self.results.items():
            print(f"{'ok  ' if passed else 'FAIL'} {name}")
        failed = [name for name, passed in self.results.items() if not passed]
        assert not failed, f"{len(failed)} of {len(self.results)} checks failed: {failed}"
        print(f"\nall {len(self.results)} checks pass")


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a success probability from ``successes`` of ``trials`` [wilson1927]
    (scipy's ``binomtest(...).proportion_ci(method="wilson")``)."""
    interval = stats.binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return float(interval.low), float(interval.high)


@dataclass(frozen=True)
class RunComparison:
    """Two learning runs compared episode by episode (``episodes/episode_NNN.npz``).

    ``episodes``: how many episodes both have; ``identical``: per episode, whether thetas and returns are
    byte-identical; ``max_return_difference``: per episode, max |return_a - return_b| (s);
    ``mean_returns``: ((episodes,), (episodes,)) the episode means of each run.
    """

    episodes: int
    identical: tuple[bool, ...]
    max_return_difference: tuple[float, ...]
    mean_returns: tuple[np.ndarray, np.ndarray]

    @property
    def first_difference(self) -> int | None:
        """Index of the first episode that differs (0-based), None when all compared episodes agree."""
        return next((k for k, same in enumerate(self.identical) if not same), None)

    def describe(self) -> str:
        """The comparison in words."""
        if self.first_difference is None:
            return (
                "the compared episode is byte-identical (parameters and returns)"
                if self.episodes == 1
                else f"all {self.episodes} compared episodes are byte-identical (parameters and returns)"
            )
        k = self.first_difference
        same = "episode 1 is" if k == 1 else f"episodes 1-{k} are"
        return (
            f"{same} byte-identical; from episode {k + 1} on they differ "
            f"(largest return difference {max(self.max_return_difference):.3f} s; last episode mean "
            f"{self.mean_returns[0][-1]:.2f} s vs {self.mean_returns[1][-1]:.2f} s)"
            if k
            else f"they differ from episode 1 on (largest return difference {max(self.max_return_difference):.3f} s)"
        )


def compare_runs(run_a: str | os.PathLike, run_b: str | os.PathLike) -> RunComparison:
    """Compare the episodes two run folders have in common (thetas and returns, byte for byte)."""
    from jugglelib.learning import RunFolder  # the run folder's files (a function-level import: the
    # notebooks that need no simulation import this module without MuJoCo)

    folders = (RunFolder(run_a), RunFolder(run_b))
    done = [folder.completed_episodes() for folder in folders]
    count = min(done)
    if count == 0:
        raise ValueError(f"no episodes to compare: {run_a} has {done[0]}, {run_b} has {done[1]}")
    identical, difference, means = [], [], ([], [])
    for k in range(count):
        path_a, path_b = (folder.episode_file(k) for folder in folders)
        with np.load(path_a) as a, np.load(path_b) as b:
            if a["returns"].shape != b["returns"].shape:
                raise ValueError(
                    f"{path_a.name} has {a['returns'].shape[0]} rollouts in {run_a} and "
                    f"{b['returns'].shape[0]} in {run_b}; only runs with the same batch size compare"
                )
            same = all(a[key].tobytes() == b[key].tobytes() for key in ("thetas", "returns"))
            identical.append(same)
            difference.append(float(np.max(np.abs(a["returns"] - b["returns"]))))
            means[0].append(float(a["returns"].mean()))
            means[1].append(float(b["returns"].mean()))
    return RunComparison(count, tuple(identical), tuple(difference), (np.array(means[0]), np.array(means[1])))


# --------------------------------------------------------------------------------------------------
# Notebook 03: the paper's figures next to the committed results
# --------------------------------------------------------------------------------------------------


def _json(path: Path) -> dict:
    if not path.exists():
        raise FileNotFoundError(
            f"{path} is missing; the README's results section gives the command that makes it"
        )
    return json.loads(path.read_text())


def _rate(fraction: float, seeds: int) -> str:
    successes = round(fraction * seeds)
    low, high = wilson_interval(successes, seeds)
    return f"{successes} of {seeds} ({100 * fraction:.0f}%, 95% interval {100 * low:.0f}-{100 * high:.0f}%)"


def _search_budget(description: str) -> int:
    """Rollouts of the pattern search named in a policy's description (iterations x popsize x rollouts)."""
    values = []
    for flag in ("iterations", "popsize", "rollouts"):
        match = re.search(rf"--{flag} (\d+)", description)
        if match is None:
            raise ValueError(f"the hand-tuned policy's description names no --{flag}: {description[:200]!r}")
        values.append(int(match.group(1)))
    return math.prod(values)


def _batch_rows(batch: dict) -> tuple[str, str]:
    seeds = len(batch["seeds"])
    rates = {int(n): f for n, f in batch["full_duration_fraction"].items()}
    text = "; ".join(f"N = {n}: {_rate(f, seeds)}" for n, f in sorted(rates.items()))
    intervals = {n: wilson_interval(round(f * seeds), seeds) for n, f in rates.items()}
    best = max(rates, key=rates.get)
    tied = [n for n in rates if n != best and intervals[n][1] >= intervals[best][0]]
    verdict = (
        f"N = {best} has the highest rate, but its 95% interval overlaps N = {', '.join(map(str, sorted(tied)))}: "
        "these seeds do not order them"
        if tied
        else f"N = {best} converges most often, its 95% interval clear of the others"
    )
    return text, verdict


def paper_vs_simulation(results: str | os.PathLike, hand_tuned: str | os.PathLike) -> str:
    """Markdown table: each comparable figure of the paper, the committed simulation's, and what to read
    into the pair. ``results`` is ``data/results``, ``hand_tuned`` the hand-tuned policy file."""
    from jugglelib.experiments import PAPER  # the one table of the paper's figures
    from jugglelib.learning import RunFolder  # function-level, as in compare_runs

    results = Path(results)
    learn = RunFolder(results / "learn")
    config = _json(learn.config_file)
    episodes = [learn.episode_file(k) for k in range(learn.completed_episodes())]
    with np.load(episodes[-1]) as last:
        capped = int(np.sum(last["returns"] >= config["max_duration"]))
        count = int(last["returns"].shape[0])
    experience = sum(float(np.load(path)["returns"].sum()) for path in episodes) / 60.0
    batch = _json(results / "batch_size" / "batch_size.json")
    at_25 = [r for r in batch["runs"] if r["rollouts"] == 25]
    minutes = np.array([25 * np.sum(r["episode_mean_return"]) / 60.0 for r in at_25])
    batch_text, batch_verdict = _batch_rows(batch)
    budget = _search_budget(_json(Path(hand_tuned))["description"])
    learner_budget = config["episodes"] * config["rollouts"]
    evaluation = _json(results / "evaluation" / "evaluation.json")["policies"]
    fresh = _json(results / "exploration_width" / "sigma_0.007_seeds_60-119" / "batch_size.json")
    own = [_json(path) for path in sorted((results / "endurance_seeds").glob("*/endurance.json"))]
    seed0 = _json(results / "endurance" / "endurance.json")
    capped_tries = sum(d >= r["max_duration"] for r in own for d in r["durations"])
    ablation = _json(results / "ablation" / "ablation.json")
    sampled = {
        a: np.mean([r["episode_mean_return"][-1] for r in ablation["runs"] if r["algorithm"] == a])
        for a in ablation["algorithms"]
    }
    final = {a: np.mean(v) for a, v in ablation["final_mean_duration"].items()}
    rows = [
        (
            "rollouts at the 10 s cap in the last episode",
            PAPER["capped_in_last_episode"],
            f"{capped} of {count} (episode {len(episodes)}, seed {config['seed']})",
            "one run each; the paper's is on the robot",
        ),
        (
            "experience (sum of the rollouts' juggling time)",
            PAPER["experience"],
            f"{experience:.0f} min (seed {config['seed']}); {np.median(minutes):.0f} min median, "
            f"{minutes.min():.0f}-{minutes.max():.0f} min over the {len(minutes)} seeds at N = 25",
            "the paper does not say what its 56 min count; here only the time the balls are juggled",
        ),
        (
            "batch size: final means that juggle 10 s in all 10 evaluation rollouts",
            PAPER["batch_size"],
            batch_text,
            batch_verdict,
        ),
        (
            "the hand-tuned policy",
            PAPER["hand_tuned"],
            f"a scripted CMA-ES search over the pattern ({budget:,} rollouts, {budget / learner_budget:.1f} times "
            f"the learner's {learner_budget}); {evaluation['hand_tuned']['mean_duration']:.2f} s",
            "not comparable: a person against a search with a larger budget, and 120 s is the cap",
        ),
        (
            "learning success on fresh seeds",
            PAPER["fresh_seeds"],
            f"seeds {batch['seeds'][0]}-{batch['seeds'][-1]}, used to choose the exploration width: "
            f"{_rate(batch['full_duration_fraction']['25'], len(batch['seeds']))}; fresh seeds "
            f"{fresh['seeds'][0]}-{fresh['seeds'][-1]}: {_rate(fresh['full_duration_fraction']['25'], len(fresh['seeds']))}",
            "the fresh seeds are the unbiased figure",
        ),
        (
            "endurance (tries stop at the first drop or at 33 min)",
            PAPER["endurance"],
            f"seed {config['seed']}: longest {max(seed0['durations']) / 60:.1f} min, ended by a drop; seeds "
            f"{', '.join(r['policy'].split('seed ')[-1].rstrip(')') for r in own)}: {capped_tries} of "
            f"{sum(len(r['durations']) for r in own)} tries stopped by the cap "
            f"({min(max(r['catches']) for r in own):,}-{max(max(r['catches']) for r in own):,} catches)",
            "a try that reaches the cap is a lower bound (at least 33 min), not a measured endurance",
        ),
        (
            "ablation: the plot's curves against the table's figures",
            PAPER["ablation"],
            "; ".join(
                f"{a}: last-episode rollouts {sampled[a]:.2f} s, final mean {final[a]:.2f} s" for a in sampled
            ),
            "the plot averages the sampled rollouts, exploration included; the table evaluates the final "
            "mean, without exploration",
        ),
    ]
    lines = ["| figure | paper | this simulation (committed results) | reading |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return "\n".join(lines) + "\n"
