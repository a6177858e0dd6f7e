"""``python -m jugglelib conformance ENDPOINT --keys DIR``: check a running robot server against the protocol.

The suite is :mod:`jugglelib.robot.conformance`; this module reads the arguments, prints its table and
turns the outcome into the exit code (0: every rule passed or was skipped, 1: a rule failed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jugglelib.cli.types import positive_float
from jugglelib.robot import conformance
from jugglelib.robot.client import Credentials
from jugglelib.robot.keys import DEFAULT_CLIENT
from jugglelib.validate import InputError


def add_parser(subparsers) -> None:
    """Register conformance."""
    parser = subparsers.add_parser(
        "conformance",
        help="check a running robot server against docs/robot-protocol.md",
        description=(
            "Check a running robot server against the protocol (docs/robot-protocol.md, section 13) and "
            "print a pass/fail table. Nothing moves unless --motion is given."
        ),
    )
    parser.add_argument("endpoint", help="the server's main endpoint, e.g. tcp://127.0.0.1:5555")
    auth = parser.add_mutually_exclusive_group(required=True)
    auth.add_argument(
        "--keys",
        type=Path,
        metavar="DIR",
        help="key folder of `keys init`: DIR/server.key and the client key",
    )
    auth.add_argument("--insecure", action="store_true", help="the server runs without CURVE")
    parser.add_argument(
        "--key-name", default=DEFAULT_CLIENT, help="the client key in DIR (default %(default)s)"
    )
    parser.add_argument(
        "--motion",
        action="store_true",
        help="also the rules that move the arm (slow moves to the reference pattern's start, short rollouts)",
    )
    parser.add_argument("--fail-fast", action="store_true", help="skip the rules after the first failure")
    parser.add_argument(
        "--timeout", type=positive_float, default=5.0, help="s to wait for each reply (default %(default)s)"
    )
    parser.set_defaults(handler=_conformance)


def _conformance(args: argparse.Namespace) -> int:
    if not args.endpoint.startswith(("tcp://", "ipc://")):
        raise InputError(
            f"endpoint must be a ZeroMQ endpoint like tcp://127.0.0.1:5555, got {args.endpoint!r}"
        )
    credentials = None if args.insecure else Credentials.from_folder(args.keys, args.key_name)
    results = conformance.run(
        args.endpoint, credentials, motion=args.motion, timeout=args.timeout, fail_fast=args.fail_fast
    )
    print(conformance.table(results))
    return 0 if conformance.passed(results) else 1
