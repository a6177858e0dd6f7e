"""Subcommands of the simulation experiments: learn (the main job), evaluate, sweep, endurance, ablation.

Registered in :mod:`jugglelib.cli`; each handler is a thin wrapper over :mod:`jugglelib.learning` and
:mod:`jugglelib.experiments` and writes its machine-readable results to ``--json PATH`` when given.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import inspect
import sys
from pathlib import Path

from jugglelib.cli.settings import (
    add_learner_options,
    add_noise_options,
    add_objective_option,
    add_randomization_option,
    add_variant_option,
    noise_of,
    objective_of,
    variant_of,
)
from jugglelib.cli.types import integer, policy_file, positive_float
from jugglelib.experiments import (
    ENDURANCE_OPTIONS,
    EVALUATION_OPTIONS,
    ablation_study,
    batch_size_study,
    endurance,
    evaluate_policies,
    evaluate_policy,
)
from jugglelib.io import atomic_write_json
from jugglelib.learners import LEARNERS
from jugglelib.learning import LearnConfig
from jugglelib.sim.rollout import RolloutOptions
from jugglelib.validate import InputError

REPOSITORY = Path(__file__).resolve().parents[2]
INSTALLED_DATA = Path(__file__).resolve().parents[1] / "data"  # data/policies in a built package (setup.py)


def _data(relative: str) -> Path:
    """``data/<relative>`` of the working folder when it has one, else of the jugglelib checkout, else
    (an installed jugglelib run outside a checkout) the copy the package ships, where it has one."""
    local = Path("data") / relative
    if not local.exists() and (INSTALLED_DATA / relative).exists():
        return INSTALLED_DATA / relative
    return local if local.exists() or not (REPOSITORY / "data").is_dir() else REPOSITORY / "data" / relative


#: the settings every default below is read from (the paper's protocol, :class:`LearnConfig`)
DEFAULTS = LearnConfig()
DEFAULT_POLICY = str(_data(str(Path(DEFAULTS.policy).relative_to("data"))))
RESULTS = _data("results")


_positive_int = integer(1)
_non_negative_int = integer(0)
_positive_float = positive_float


def _add_protocol_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policy",
        type=policy_file,
        default=DEFAULT_POLICY,
        help="start policy with a Gaussian (default: %(default)s)",
    )
    parser.add_argument(
        "--episodes",
        type=_positive_int,
        default=DEFAULTS.episodes,
        help="eREPS updates (default: %(default)s)",
    )
    parser.add_argument(
        "--rollouts",
        type=_positive_int,
        default=DEFAULTS.rollouts,
        help="rollouts per episode N (default: %(default)s)",
    )
    parser.add_argument(
        "--epsilon",
        type=_positive_float,
        default=DEFAULTS.epsilon,
        help="KL bound in nats (default: %(default)s)",
    )
    parser.add_argument(
        "--max-duration",
        type=_positive_float,
        default=DEFAULTS.max_duration,
        help="s, a rollout stops after this much juggling (default: %(default)s)",
    )
    parser.add_argument(
        "--algorithm",
        choices=sorted(LEARNERS),
        default=DEFAULTS.algorithm,
        help="learner (default: %(default)s)",
    )
    add_learner_options(parser)
    add_noise_options(parser)
    add_objective_option(parser)
    add_variant_option(parser)
    add_randomization_option(parser)


def _add_executor_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "where the seeds run (default: a process pool with one worker per core)"
    )
    group.add_argument("--workers", type=_positive_int, default=None, help="number of worker processes")
    group.add_argument("--dask", action="store_true", help="run on a local Dask cluster of --workers workers")
    group.add_argument(
        "--scheduler", default=None, metavar="tcp://HOST:8786", help="run on an existing Dask cluster"
    )
    group.add_argument("--serial", action="store_true", help="run every seed in this process")


def _add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json", type=Path, default=None, metavar="PATH", help="also write the machine-readable results here"
    )


def _config(args: argparse.Namespace, seed: int | None = None) -> LearnConfig:
    return LearnConfig(
        policy=args.policy,
        episodes=args.episodes,
        rollouts=args.rollouts,
        epsilon=args.epsilon,
        max_duration=args.max_duration,
        seed=args.seed if seed is None else seed,
        algorithm=args.algorithm,
        noise=noise_of(args),
        nthread=getattr(args, "threads", None),
        objective=objective_of(args),
        variant=variant_of(args),
        learner_options=args.learner_options or {},
        randomization=args.randomize,
    )


def _rollout_options(args: argparse.Namespace) -> RolloutOptions:
    """How the rollouts of evaluate and endurance run: --noise/--no-noise, --variant, --max-duration, --threads."""
    return RolloutOptions(
        noise=noise_of(args), variant=variant_of(args), max_duration=args.max_duration, nthread=args.threads
    )


def _default(function, name: str):
    """The default of ``function``'s parameter ``name`` (the library's, read rather than copied)."""
    return inspect.signature(function).parameters[name].default


def _write_json(args: argparse.Namespace, report: dict) -> None:
    if args.json is not None:
        atomic_write_json(args.json, report)


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(
        total=total, desc=desc, unit="ep" if desc == "learn" else "run", disable=not enabled, file=sys.stderr
    )


# --------------------------------------------------------------------------------------------------
# learn
# --------------------------------------------------------------------------------------------------


def _learn(args: argparse.Namespace) -> int:
    from jugglelib.learning import RunFolder, learn

    if args.resume:
        if args.out is None:
            raise InputError("--resume needs --out DIR, the run folder to continue")
        stored = RunFolder(args.out).read_config()
        config = (
            stored
            if args.threads is None
            else LearnConfig.from_dict(stored.to_dict() | {"nthread": args.threads})
        )
    else:
        config = _config(args)
    out = args.out or _data("runs") / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    done = RunFolder(out).completed_episodes() if args.resume else 0
    with _progress(config.episodes, "learn", not args.no_progress) as bar:
        bar.update(done)

        def on_episode(k: int, evaluation) -> None:
            returns = evaluation.returns
            bar.set_postfix(episode=k + 1, mean=f"{returns.mean():.2f}s", best=f"{returns.max():.2f}s")
            bar.update(1)

        result = learn(config, out, resume=args.resume, on_episode=on_episode)
    report = {
        "out": str(result.out),
        "config": config.to_dict(),
        "episode_mean_return": result.returns.mean(axis=1).tolist(),
        "episode_best_return": result.returns.max(axis=1).tolist(),
        "final_policy": str(RunFolder(result.out).final_policy_file),
    }
    _write_json(args, report)
    print(f"run folder: {result.out}")
    print(
        f"final episode: mean return {result.returns[-1].mean():.2f} s, best {result.returns[-1].max():.2f} s"
    )
    return 0


def _add_learn(subparsers) -> None:
    parser = subparsers.add_parser(
        "learn",
        help="learn juggling in simulation with the paper's protocol (the main job)",
        description=(
            "Run the paper's protocol in simulation: from the start policy's Gaussian, EPISODES episodes of "
            "ROLLOUTS noisy rollouts each, an eREPS update after each episode. Writes a run folder with the "
            "config, every rollout's parameters and return, the learner state after every episode (resume "
            "with --resume), the final policy and the learning-curve figure."
        ),
    )
    _add_protocol_options(parser)
    parser.add_argument(
        "--seed",
        type=_non_negative_int,
        default=DEFAULTS.seed,
        help="seed of the learner and of the noise (default: %(default)s)",
    )
    parser.add_argument(
        "--threads", type=_positive_int, default=None, help="simulation threads (default: one per core)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default: a new timestamped folder under data/runs/)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the interrupted run in --out with its stored settings"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_json(parser)
    parser.set_defaults(handler=_learn)


# --------------------------------------------------------------------------------------------------
# evaluate, endurance
# --------------------------------------------------------------------------------------------------


def _evaluate(args: argparse.Namespace) -> int:
    report = evaluate_policies(
        args.policies, out=args.out, rollouts=args.rollouts, seed=args.seed, options=_rollout_options(args)
    )
    _write_json(args, report)
    for name, result in report["policies"].items():
        print(
            f"{name}: mean {result['mean_duration']:.2f} s over {result['rollouts']} rollouts "
            f"(capped at {result['max_duration']:.0f} s; {100 * result['full_duration_fraction']:.0f}% reached the cap), "
            f"mean catches {sum(result['catches']) / len(result['catches']):.1f}"
        )
    return 0


def _add_evaluate(subparsers) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="roll out policy means repeatedly (the paper's Figure 3(b))",
        description="Roll out each policy's pattern (its mean) ROLLOUTS times under noise, with the same seeds for every policy.",
    )
    parser.add_argument("policies", nargs="+", type=policy_file, metavar="POLICY", help="policy JSON files")
    parser.add_argument(
        "--rollouts",
        type=_positive_int,
        default=_default(evaluate_policy, "rollouts"),
        help="rollouts per policy (default: %(default)s)",
    )
    parser.add_argument(
        "--max-duration",
        type=_positive_float,
        default=EVALUATION_OPTIONS.max_duration,
        help="s, cap of each rollout (default: %(default)s)",
    )
    parser.add_argument(
        "--seed",
        type=_non_negative_int,
        default=_default(evaluate_policy, "seed"),
        help="noise seed (default: %(default)s)",
    )
    parser.add_argument(
        "--threads", type=_positive_int, default=None, help="simulation threads (default: one per core)"
    )
    add_noise_options(parser)
    add_variant_option(parser)
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for evaluation.json and evaluation.png"
    )
    _add_json(parser)
    parser.set_defaults(handler=_evaluate)


def _endurance(args: argparse.Namespace) -> int:
    from jugglelib.policy import JugglingPolicy

    report = endurance(
        JugglingPolicy.load(args.policy),
        args.out,
        tries=args.tries,
        seed=args.seed,
        options=_rollout_options(args),
    )
    _write_json(args, report)
    for i, (duration, catches) in enumerate(zip(report["durations"], report["catches"], strict=True)):
        print(f"try {i + 1}: {duration / 60:.1f} min, {catches} catches")
    return 0


def _add_endurance(subparsers) -> None:
    parser = subparsers.add_parser(
        "endurance", help="juggle the policy mean until the first drop (up to 33 simulated minutes)"
    )
    parser.add_argument("policy", type=policy_file, metavar="POLICY")
    parser.add_argument(
        "--tries",
        type=_positive_int,
        default=_default(endurance, "tries"),
        help="independent tries (default: %(default)s)",
    )
    parser.add_argument(
        "--max-duration",
        type=_positive_float,
        default=ENDURANCE_OPTIONS.max_duration,
        help=f"s (default: %(default)s = {ENDURANCE_OPTIONS.max_duration / 60:g} min)",
    )
    parser.add_argument(
        "--seed",
        type=_non_negative_int,
        default=_default(endurance, "seed"),
        help="noise seed (default: %(default)s)",
    )
    parser.add_argument(
        "--threads", type=_positive_int, default=None, help="simulation threads (default: one per core)"
    )
    add_noise_options(parser)
    add_variant_option(parser)
    parser.add_argument("--out", type=Path, default=None, help="folder for endurance.json")
    _add_json(parser)
    parser.set_defaults(handler=_endurance)


# --------------------------------------------------------------------------------------------------
# seed studies: sweep (batch size), ablation
# --------------------------------------------------------------------------------------------------


def _study(args: argparse.Namespace, study, **options) -> dict:
    from jugglelib.executors import open_executor

    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    base = _config(args, seed=0)
    count = args.seeds * len(next(iter(options.values())))
    with _progress(count, args.command, not args.no_progress) as bar:

        def on_result(i: int, result: dict) -> None:
            bar.set_postfix(last=f"{result['final_mean_duration']:.2f}s")
            bar.update(1)

        if args.serial:
            return study(base, args.out, seeds=seeds, on_result=on_result, **options)
        with open_executor(workers=args.workers, scheduler=args.scheduler, dask=args.dask) as executor:
            return study(base, args.out, seeds=seeds, executor=executor, on_result=on_result, **options)


def _sweep(args: argparse.Namespace) -> int:
    report = _study(args, batch_size_study, sizes=args.sizes)
    _write_json(args, report)
    for n in args.sizes:
        values = report["final_mean_duration"][str(n)]
        print(
            f"N = {n}: final policy mean {sum(values) / len(values):.2f} s; {100 * report['full_duration_fraction'][str(n)]:.0f}% of seeds juggle the full {args.max_duration:.0f} s"
        )
    return 0


def _add_sweep(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="batch-size study: final-policy juggling time over seeds at N = 10, 25, 50 (the paper's Figure 3(a))",
    )
    _add_protocol_options(parser)
    parser.add_argument(
        "--sizes",
        type=_positive_int,
        nargs="+",
        default=list(_default(batch_size_study, "sizes")),
        help="rollouts per episode to compare (default: %(default)s)",
    )
    parser.add_argument(
        "--seeds",
        type=_positive_int,
        default=len(_default(batch_size_study, "seeds")),
        help="seeds per batch size (default: %(default)s)",
    )
    parser.add_argument(
        "--first-seed", type=_non_negative_int, default=0, help="first seed (default: %(default)s)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=RESULTS / "batch_size",
        help="results folder (default: %(default)s); finished seeds are reused",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_executor_options(parser)
    _add_json(parser)
    parser.set_defaults(handler=_sweep)


def _ablation(args: argparse.Namespace) -> int:
    report = _study(args, ablation_study, algorithms=args.algorithms)
    _write_json(args, report)
    for name in args.algorithms:
        values = report["final_mean_duration"][name]
        kl = report["median_kl"][name]
        print(
            f"{name}: final policy mean {sum(values) / len(values):.2f} s; median KL per episode up to {max(kl):.3g} nats"
        )
    return 0


def _add_ablation(subparsers) -> None:
    parser = subparsers.add_parser(
        "ablation",
        help="eREPS vs plain eREPS vs CMA-ES on the same seeds and budget, with the per-episode KL",
    )
    _add_protocol_options(parser)
    parser.add_argument(
        "--algorithms",
        nargs="+",
        choices=sorted(LEARNERS),
        default=list(_default(ablation_study, "algorithms")),
        help="learners to compare",
    )
    parser.add_argument(
        "--seeds",
        type=_positive_int,
        default=len(_default(ablation_study, "seeds")),
        help="seeds per learner (default: %(default)s)",
    )
    parser.add_argument(
        "--first-seed", type=_non_negative_int, default=0, help="first seed (default: %(default)s)"
    )
    parser.add_argument(
        "--out", type=Path, default=RESULTS / "ablation", help="results folder (default: %(default)s)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_executor_options(parser)
    _add_json(parser)
    parser.set_defaults(handler=_ablation)


README_START = "<!-- results:start -->"
README_END = "<!-- results:end -->"


def _report(args: argparse.Namespace) -> int:
    from jugglelib.experiments import results_table
    from jugglelib.io import atomic_write_text

    table = results_table(args.results)
    print(table, end="")
    if args.readme is not None:
        text = args.readme.read_text()
        if README_START not in text or README_END not in text:
            raise InputError(f"{args.readme} has no {README_START} ... {README_END} section to fill")
        head, rest = text.split(README_START, 1)
        _, tail = rest.split(README_END, 1)
        atomic_write_text(args.readme, f"{head}{README_START}\n{table}{README_END}{tail}")
    return 0


def _add_report(subparsers) -> None:
    parser = subparsers.add_parser(
        "report", help="the results table (paper vs this simulation) from data/results/"
    )
    parser.add_argument("--results", type=Path, default=RESULTS, help="results folder (default: %(default)s)")
    parser.add_argument(
        "--readme", type=Path, default=None, help="replace the results section of this README"
    )
    parser.set_defaults(handler=_report)


def add_parser(subparsers) -> None:
    """Register learn, evaluate, sweep, endurance, ablation and report."""
    _add_learn(subparsers)
    _add_evaluate(subparsers)
    _add_sweep(subparsers)
    _add_endurance(subparsers)
    _add_ablation(subparsers)
    _add_report(subparsers)
