"""The ``robustness`` subcommand: learned vs search-tuned policies on perturbed twins (jugglelib.robustness)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from jugglelib.cli.experiments import DEFAULT_POLICY, RESULTS, _add_executor_options, _data, _progress
from jugglelib.cli.settings import add_noise_options, noise_of
from jugglelib.cli.types import integer, policy_file, positive_float
from jugglelib.learning import LearnConfig
from jugglelib.robustness import Study

#: the study's settings every default below is read from
DEFAULTS = Study(out="")


def _run(args: argparse.Namespace) -> int:
    from jugglelib.executors import open_executor
    from jugglelib.robustness import run_study

    defaults = [str(_data("policies/hand_tuned.json")), DEFAULT_POLICY]
    reuse = args.reuse if args.reuse is not None and Path(args.reuse).is_dir() else None
    study = Study(
        out=str(args.out),
        seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
        rollouts=args.rollouts,
        seed_rollouts=args.seed_rollouts if args.seed_rollouts is not None else args.rollouts,
        max_duration=args.max_duration,
        eval_seed=args.seed,
        noise=noise_of(args),
        learn=LearnConfig(policy=DEFAULT_POLICY),
        start=DEFAULT_POLICY,
        policies=tuple(dict.fromkeys(defaults + [str(p) for p in args.policies])),
        reuse=None if reuse is None else str(reuse),
    )
    command = " ".join(shlex.quote(word) for word in ["python", "-m", "jugglelib", *sys.argv[1:]])
    with _progress(study.size(), "robustness", not args.no_progress) as bar:

        def on_result(i: int, result: dict) -> None:
            if "mean_duration" in result:
                bar.set_postfix(
                    last=f"{result['label']} / {result['variant']}: {result['mean_duration']:.1f}s"
                )
            bar.update(1)

        if args.serial:
            report = run_study(study, on_result=on_result, command=command)
        else:
            with open_executor(workers=args.workers, scheduler=args.scheduler, dask=args.dask) as executor:
                report = run_study(study, executor=executor, on_result=on_result, command=command)
    print((Path(args.out) / "robustness.md").read_text(), end="")
    print(f"{report['seconds']['total']:.0f} s; results in {args.out}")
    return 0


def add_parser(subparsers) -> None:
    """Register the ``robustness`` subcommand."""
    positive_int, non_negative_int = integer(1), integer(0)
    parser = subparsers.add_parser(
        "robustness",
        help="learned vs search-tuned policies on the nominal model and perturbed twins (heat map)",
        description=(
            "Learn eREPS's final means (seeds, the batch-size study's settings at N = 25; finished run "
            "folders are reused), learn with domain randomisation, run the pattern search with eREPS's "
            "budget, and evaluate them, hand_tuned.json, expert.json and any POLICY on the nominal model "
            "and every variant of jugglelib.sim.catalogue. Writes robustness.json, robustness.md and "
            "robustness.png into --out; a rerun reuses finished policies and cells."
        ),
    )
    parser.add_argument("policies", nargs="*", type=policy_file, metavar="POLICY", help="more policy files")
    parser.add_argument(
        "--seeds",
        type=positive_int,
        default=len(DEFAULTS.seeds),
        help="seeds per group (default: %(default)s)",
    )
    parser.add_argument(
        "--first-seed",
        type=non_negative_int,
        default=DEFAULTS.seeds[0],
        help="first seed (default: %(default)s)",
    )
    parser.add_argument(
        "--rollouts",
        type=positive_int,
        default=DEFAULTS.rollouts,
        help="rollouts per cell (default: %(default)s, the paper's)",
    )
    parser.add_argument(
        "--seed-rollouts",
        type=positive_int,
        default=None,
        help="rollouts per cell of each seed's policy (default: --rollouts)",
    )
    parser.add_argument(
        "--max-duration",
        type=positive_float,
        default=DEFAULTS.max_duration,
        help="s, cap of each rollout (default: %(default)s)",
    )
    parser.add_argument(
        "--seed",
        type=non_negative_int,
        default=DEFAULTS.eval_seed,
        help="evaluation noise seed (default: %(default)s)",
    )
    add_noise_options(parser)
    parser.add_argument(
        "--reuse",
        type=Path,
        default=RESULTS / "batch_size" / "runs" / "rollouts_25",
        help="folder of learned run folders seed_XXX to reuse when their settings match (default: %(default)s)",
    )
    parser.add_argument(
        "--out", type=Path, default=RESULTS / "robustness", help="results folder (default: %(default)s)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_executor_options(parser)
    parser.set_defaults(handler=_run)
