"""The command line: ``python -m jugglelib COMMAND ...``.

Each feature module registers its own subcommand: it provides ``add_parser(subparsers)``, which adds a
parser and sets ``handler=`` (a function ``args -> exit code``) as its default. To add a command, append
its module to :data:`COMMAND_MODULES`. Bad arguments and expected failures (a ValueError, TypeError or
OSError from a handler, e.g. a missing key file or a taken port) end with one ``error: ...`` line on
stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from collections.abc import Sequence

#: Modules that provide ``add_parser(subparsers)``, in the order their commands are listed.
COMMAND_MODULES: list[str] = [
    "jugglelib.commands",  # learn, evaluate, sweep, endurance, ablation
    "jugglelib.robot.server",  # serve
    "jugglelib.robot.keys",  # keys
    "jugglelib.pattern_search",  # search
]

EXIT_USAGE = 2
EXIT_FAILURE = 1


def integer(minimum: int):
    """An argparse ``type`` accepting integers >= ``minimum``; the error names the value and the limit."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    parse.__name__ = f"integer>={minimum}"
    return parse


def positive_float(text: str) -> float:
    """An argparse ``type`` accepting finite numbers > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m jugglelib",
        description="jugglelib: robot toss-juggling with binary rewards (Ploeger, Lutter, Peters, CoRL 2020).",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the exit code (argparse itself exits 2 on unknown arguments)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError, LookupError) as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, (ValueError, TypeError)) else EXIT_FAILURE
