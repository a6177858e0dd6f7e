"""The ``launcher`` subcommand: the calibrated release point of ball 2 (:mod:`jugglelib.sim.launcher`)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jugglelib.cli.types import policy_file


def _launcher(args: argparse.Namespace) -> int:
    from jugglelib.policy import JugglingPolicy
    from jugglelib.sim.launcher import EXPERT, catch_point

    point = catch_point(JugglingPolicy.load(args.policy or EXPERT))
    x, y, z = point.release
    print(f"t* = {point.time:.4f} s, seat at t* = {np.round(point.seat, 4).tolist()} m")
    print(f'<body name="ball_2" pos="{x:.4f} {y:.4f} {z:g}">')
    return 0


def _flights(args: argparse.Namespace) -> int:
    from jugglelib.learning import RunFolder
    from jugglelib.sim.flight import ROOM_AIR, FlightModel, agreement_table

    paths = args.policies or [
        *sorted(Path("data/policies").glob("*.json")),
        RunFolder("data/results/learn").final_policy_file,
    ]
    model = FlightModel(ride=not args.no_ride)
    print(
        agreement_table([p for p in paths if Path(p).is_file()], model, drag=ROOM_AIR if args.drag else None)
    )
    return 0


def add_parser(subparsers) -> None:
    """Register launcher and flights."""
    _add_launcher(subparsers)
    _add_flights(subparsers)


def _add_flights(subparsers) -> None:
    parser = subparsers.add_parser(
        "flights",
        help="predicted ball flights against the simulation (noise off): the tuning panel's model checked",
        description=(
            "For every throw of each POLICY, compare the predicted release, apex and landing "
            "(jugglelib/sim/flight.py) with the simulated balls, noise off, and print the markdown table "
            "(goal: apex within 5 cm, landing within 3 cm). Default: data/policies/*.json and "
            "data/results/learn/final_policy.json."
        ),
    )
    parser.add_argument("policies", nargs="*", type=policy_file, help="policy JSON files")
    parser.add_argument("--no-ride", action="store_true", help="release at the seat (no ride on the faces)")
    parser.add_argument("--drag", action="store_true", help="ballistic flight with room-air drag")
    parser.set_defaults(handler=_flights)


def _add_launcher(subparsers) -> None:
    parser = subparsers.add_parser(
        "launcher",
        help="where the launcher drops ball 2: the release straight above the expert's ball seat",
        description=(
            "Solve z_r - g t*^2 / 2 = z_seat(t*) on a noise-free rollout of POLICY in which ball 2 is a ghost, "
            "and print t*, the seat at t* and the MJCF line of ball 2 in scene.xml (jugglelib/sim/launcher.py)."
        ),
    )
    parser.add_argument(
        "policy",
        nargs="?",
        type=policy_file,
        default=None,
        help="policy JSON (default: data/policies/expert.json)",
    )
    parser.set_defaults(handler=_launcher)
