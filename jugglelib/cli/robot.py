"""Subcommands of the robot side: ``serve`` (the robot server, the MuJoCo twin with ``--sim``) and ``keys``.

The server itself is :class:`jugglelib.robot.server.RobotServer`, configured by a
:class:`~jugglelib.robot.server.ServerConfig`; this module turns arguments into those objects.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from jugglelib.cli import natnet
from jugglelib.cli.settings import add_noise_options, add_variant_option, noise_of, variant_of
from jugglelib.cli.types import integer, positive_float
from jugglelib.io import atomic_write_json
from jugglelib.robot import keys
from jugglelib.robot.backend import RobotBackend
from jugglelib.robot.config import DEFAULT_BIND, ServerConfig
from jugglelib.robot.keys import ALLOWED_DIR, DEFAULT_CLIENT, _check_name, allow, generate, init
from jugglelib.robot.server import RobotServer
from jugglelib.sim.feasibility import CLEARANCE_MARGIN, FeasibilityLimits
from jugglelib.validate import InputError

log = logging.getLogger("jugglelib.robot.server")


def add_parser(subparsers) -> None:
    """Register serve and keys."""
    _add_serve(subparsers)
    _add_keys(subparsers)


def _add_serve(subparsers) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run the robot server (the MuJoCo twin with --sim)",
        description="Serve the robot protocol (docs/robot-protocol.md). Binds loopback and requires CURVE keys by default.",
    )
    backend = parser.add_mutually_exclusive_group(required=True)
    backend.add_argument("--sim", action="store_true", help="the MuJoCo twin (jugglelib.sim)")
    backend.add_argument(
        "--backend", metavar="MODULE:FACTORY", help="a lab's backend: a callable returning a RobotBackend"
    )
    net = parser.add_argument_group("network")
    net.add_argument(
        "--bind", default=DEFAULT_BIND, help="main endpoint (default %(default)s; port 0 picks a free port)"
    )
    net.add_argument("--state-bind", help="state stream endpoint (default: port + 1)")
    net.add_argument("--stop-bind", help="stop endpoint (default: port + 2)")
    net.add_argument(
        "--ready-file", type=Path, help="write the bound endpoints and the server public key here (JSON)"
    )
    auth = parser.add_argument_group("authentication (CURVE)")
    auth.add_argument(
        "--keys",
        type=Path,
        metavar="DIR",
        help=f"key folder of `keys init`: DIR/server.key_secret and DIR/{keys.ALLOWED_DIR}/",
    )
    auth.add_argument("--server-key", type=Path, metavar="FILE", help="the server's secret key file")
    auth.add_argument(
        "--allow", type=Path, metavar="DIR", help="folder of the allowed clients' public key files"
    )
    auth.add_argument("--insecure", action="store_true", help="no authentication (loopback only)")
    sim = parser.add_argument_group("twin (--sim)")
    pace = sim.add_mutually_exclusive_group()
    pace.add_argument(
        "--fast", action="store_true", help="unpaced: run as fast as possible, time frozen between jobs"
    )
    pace.add_argument(
        "--speed",
        type=positive_float,
        default=1.0,
        help="simulated seconds per wall second (default 1: real time)",
    )
    sim.add_argument("--seed", type=integer(0), default=0, help="root seed of the rollout noise (default 0)")
    add_noise_options(sim)  # --noise FILE or --no-noise (no launcher, seating or torque noise)
    add_variant_option(sim)
    sim.add_argument(
        "--initial-q", type=float, nargs=4, metavar="RAD", help="pose the arm holds at start (default: home)"
    )
    sim.add_argument(
        "--ball-every", type=int, default=1, metavar="N", help="ball observations every N control steps"
    )
    sim.add_argument(
        "--natnet", action="store_true", help="also serve the balls as a NatNet server (Motive's stand-in)"
    )
    natnet.add_server_options(parser)
    safety_group = parser.add_argument_group("safety and lease")
    defaults = ServerConfig.__dataclass_fields__
    for name, unit in (
        ("lease_ttl", "s"),
        ("tracking_limit", "rad"),
        ("start_tolerance", "rad"),
        ("move_velocity", "rad/s"),
        ("move_acceleration", "rad/s^2"),
        ("move_settle", "s"),
        ("max_duration", "s"),
        ("state_rate", "Hz"),
    ):
        safety_group.add_argument(
            f"--{name.replace('_', '-')}",
            type=positive_float,
            default=defaults[name].default,
            help=f"{unit} (default %(default)s)",
        )
    safety_group.add_argument(
        "--abort-on-client-loss",
        action="store_true",
        help="a lapsed lease aborts a running job (and latches a stop)",
    )
    safety_group.add_argument(
        "--clearance-margin",
        type=positive_float,
        default=CLEARANCE_MARGIN,
        help="m kept between the arm and the table, floor, base and launcher (default %(default)s)",
    )
    parser.add_argument("--robot-id", help="robot id reported in hello")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    parser.set_defaults(handler=_serve)


def _load_backend(spec: str) -> RobotBackend:
    import importlib

    module_name, _, attribute = spec.partition(":")
    if not module_name or not attribute:
        raise InputError(f"--backend must be MODULE:FACTORY, got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as exc:
        raise InputError(f"--backend {spec}: {exc}") from exc
    try:
        backend = factory()
    except TypeError as exc:  # the factory needs arguments: not a MODULE:FACTORY of a backend
        raise InputError(f"--backend {spec}: {exc}") from exc
    if not isinstance(backend, RobotBackend):
        raise InputError(f"--backend {spec} returned {type(backend).__name__}, not a RobotBackend")
    return backend


def config_from_args(args: argparse.Namespace) -> ServerConfig:
    server_secret, allowed = args.server_key, args.allow
    if args.keys is not None:
        if server_secret is not None or allowed is not None:
            raise InputError("give either --keys DIR or --server-key/--allow, not both")
        server_secret = args.keys / f"{keys.SERVER_NAME}{keys.SECRET_SUFFIX}"
        allowed = args.keys / keys.ALLOWED_DIR
    if args.insecure and (server_secret is not None or allowed is not None):
        raise InputError("--insecure cannot be combined with keys")
    return ServerConfig(
        bind=args.bind,
        state_bind=args.state_bind,
        stop_bind=args.stop_bind,
        server_secret=server_secret,
        allowed_keys=allowed,
        insecure=args.insecure,
        lease_ttl=args.lease_ttl,
        start_tolerance=args.start_tolerance,
        tracking_limit=args.tracking_limit,
        move_velocity=args.move_velocity,
        move_acceleration=args.move_acceleration,
        move_settle=args.move_settle,
        max_duration=args.max_duration,
        state_rate=args.state_rate,
        abort_on_client_loss=args.abort_on_client_loss,
        feasibility=FeasibilityLimits(clearance_margin=args.clearance_margin),
    )


def _serve(args: argparse.Namespace) -> int:
    # settings, keys and the backend are checked before anything global (logging, signals) is touched
    config = config_from_args(args)
    config.check_keys()
    natnet_server = None
    if args.sim:
        from jugglelib.robot.sim_backend import SimBackend

        natnet_server, ball_sink = natnet.live_twin(args) if args.natnet else (None, None)
        backend = SimBackend(
            ball_sink=ball_sink,
            speed=math.inf if args.fast else args.speed,
            seed=args.seed,
            noise=noise_of(args),
            variant=variant_of(args),
            initial_q=args.initial_q,
            ball_every=args.ball_every,
            **({"robot_id": args.robot_id} if args.robot_id else {}),
        )
    else:
        backend = _load_backend(args.backend)
    logging.basicConfig(
        level=args.log_level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s: %(message)s"
    )
    server = RobotServer(backend, config)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        endpoints = server.start()
        ready: dict[str, Any] = {
            "event": "ready",
            "pid": os.getpid(),
            **endpoints,
            "server_public_key": server.public_key,
        }
        if natnet_server is not None:
            ready["natnet"] = natnet.describe(natnet_server)
        if args.ready_file is not None:
            atomic_write_json(args.ready_file, ready)
        print(json.dumps(ready), flush=True)
        server.serve(stop)
    finally:
        server.close()
        if natnet_server is not None:
            natnet_server.close()
        log.info("robot server stopped")
    return 0


def _add_keys(subparsers) -> None:
    parser = subparsers.add_parser(
        "keys",
        help="make CURVE keys for the robot server and its clients",
        description=keys.__doc__.split("\n\n")[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    actions = parser.add_subparsers(dest="keys_action", required=True, metavar="ACTION")
    p_init = actions.add_parser("init", help="server keypair + one client keypair + allow-list")
    p_init.add_argument("folder", type=Path)
    p_init.add_argument(
        "--client", default=DEFAULT_CLIENT, help="name of the client key (default: %(default)s)"
    )
    p_init.add_argument("--overwrite", action="store_true", help="replace existing keys")
    p_new = actions.add_parser("new", help="one more keypair")
    p_new.add_argument("folder", type=Path)
    p_new.add_argument("name")
    p_new.add_argument(
        "--allow", action="store_true", help=f"also put the public key into FOLDER/{ALLOWED_DIR}/"
    )
    p_new.add_argument("--overwrite", action="store_true", help="replace an existing key of that name")
    parser.set_defaults(handler=_keys)


def _keys(args: argparse.Namespace) -> int:
    if args.keys_action == "init":
        made = init(args.folder, client=_check_name(args.client), overwrite=args.overwrite)
        for name, files in made.items():
            print(f"{name}: {files.public} (public), {files.secret} (secret)")
        print(f"allow-list: {Path(args.folder) / ALLOWED_DIR}")
        print(f"serve with: python -m jugglelib serve --sim --keys {args.folder}")
        return 0
    files = generate(args.folder, args.name, overwrite=args.overwrite)
    print(f"{args.name}: {files.public} (public), {files.secret} (secret)")
    if args.allow:
        print(f"allowed: {allow(files.public, Path(args.folder) / ALLOWED_DIR)}")
    return 0
