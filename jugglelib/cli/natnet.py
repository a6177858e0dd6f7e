"""``natnet-twin``: a simulated rollout served as a NatNet server (the stand-in for Motive), and the
``--natnet`` options of ``serve --sim``.

The server is :class:`jugglelib.tracking.server.NatNetServer`; the frames come from
:class:`jugglelib.tracking.twin.NatNetTwin` (a recorded rollout, ``natnet-twin``) or
:class:`jugglelib.tracking.live.LiveTwin` (the robot twin's balls as it runs, ``serve --sim --natnet``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
from pathlib import Path

from jugglelib import validate
from jugglelib.cli.types import integer, policy_file, positive_float
from jugglelib.io import atomic_write_json
from jugglelib.tracking.server import (
    DEFAULT_COMMAND_PORT,
    DEFAULT_DATA_PORT,
    DEFAULT_MULTICAST_GROUP,
    MODE_EDIT,
    MODE_LIVE,
    NatNetServer,
    Player,
)

MIN_RATE, MAX_RATE = 120.0, 360.0  # Hz, the camera rates a juggling setup streams at (Motive: 30 to 360+)


def rate(text: str) -> float:
    """An argparse ``type``: a frame rate in [MIN_RATE, MAX_RATE] Hz."""
    try:
        return validate.number(float(text), "rate", minimum=MIN_RATE, maximum=MAX_RATE, unit="Hz")
    except (ValueError, validate.InputError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def version(text: str) -> tuple[int, int]:
    """An argparse ``type``: a NatNet version ``M.m``."""
    from jugglelib.tracking.wire import NatNetError, check_version

    try:
        return check_version(tuple(int(p) for p in text.split(".")))
    except (ValueError, NatNetError) as exc:
        raise argparse.ArgumentTypeError(f"expected a NatNet version like 4.1, got {text!r}: {exc}") from None


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "natnet-twin",
        help="serve a simulated rollout as a NatNet server (Motive's stand-in)",
        description=(
            "Simulate one rollout of a policy and serve its balls as Motive would: the NatNet command channel "
            "(connect, server info, model definitions, keep-alive, frame requests, Bitstream and FrameRate) and "
            "frames at --rate, to connected clients (unicast) or to --multicast GROUP. Prints one JSON line "
            "when ready."
        ),
    )
    parser.add_argument("--policy", type=policy_file, required=True, help="policy JSON to roll out")
    parser.add_argument("--seed", type=integer(0), default=0, help="rollout and fault noise seed (default 0)")
    parser.add_argument("--duration", type=positive_float, default=10.0, help="rollout cap in s (default 10)")
    add_server_options(parser, prefix="")
    parser.add_argument("--loop", action="store_true", help="repeat the rollout until stopped (Ctrl-C)")
    parser.add_argument(
        "--version", type=version, default=(4, 1), help="NatNet version streamed (default 4.1)"
    )
    parser.add_argument(
        "--lead-in", type=float, default=0.5, help="s of ball 2 at rest before the release (default 0.5)"
    )
    faults = parser.add_argument_group("faults")
    faults.add_argument(
        "--dropouts", type=float, default=0.0, metavar="PER_S", help="marker losses per second per ball"
    )
    faults.add_argument(
        "--packet-loss", type=float, default=0.0, metavar="P", help="probability a frame is lost"
    )
    faults.add_argument("--spurious", type=float, default=0.0, metavar="N", help="spurious markers per frame")
    faults.add_argument("--noise", type=float, default=0.0, metavar="M", help="marker noise (m, per axis)")
    faults.add_argument(
        "--no-occlusion", action="store_true", help="do not hide a ball while it is in the funnel"
    )
    parser.add_argument("--ready-file", type=Path, help="also write the ready JSON here")
    parser.set_defaults(handler=_natnet_twin)


def add_server_options(parser, *, prefix: str = "natnet-") -> None:
    """The NatNet server's network options (``--natnet-...`` on ``serve``)."""
    group = parser.add_argument_group("NatNet server")
    group.add_argument(
        f"--{prefix}interface", default="127.0.0.1", help="address to serve on (default %(default)s)"
    )
    group.add_argument(
        f"--{prefix}command-port",
        type=integer(0),
        default=DEFAULT_COMMAND_PORT,
        help="command port (default %(default)s; 0: free)",
    )
    group.add_argument(
        f"--{prefix}data-port",
        type=integer(0),
        default=DEFAULT_DATA_PORT,
        help="data port (default %(default)s; 0: free)",
    )
    group.add_argument(
        f"--{prefix}multicast",
        metavar="GROUP",
        help=f"stream to this multicast group (Motive: {DEFAULT_MULTICAST_GROUP}); default unicast",
    )
    group.add_argument(
        f"--{prefix}rate", type=rate, default=240.0, help="frame rate, 120 to 360 Hz (default %(default)s)"
    )


def make_server(
    args, model_definitions, *, prefix: str = "natnet_", version=(4, 1), mode: int = MODE_LIVE
) -> NatNetServer:
    """``mode``: what ``CurrentMode`` answers (the recorded twin plays a take: MODE_EDIT)."""
    return NatNetServer(
        mode=mode,
        interface=getattr(args, f"{prefix}interface"),
        command_port=getattr(args, f"{prefix}command_port"),
        data_port=getattr(args, f"{prefix}data_port"),
        multicast_group=getattr(args, f"{prefix}multicast"),
        rate=getattr(args, f"{prefix}rate"),
        version=version,
        model_definitions=model_definitions,
    )


def live_twin(args):
    """``serve --sim --natnet``: the NatNet server and the ball sink the sim backend streams through."""
    from jugglelib.tracking.live import LiveTwin

    server = make_server(args, LiveTwin.model_definitions())
    return server, LiveTwin(server)


def describe(server: NatNetServer) -> dict:
    """What a client needs to connect, for the ready JSON."""
    return {
        "interface": server.interface,
        "command_port": server.command_port,
        "data_port": server.data_port,
        "multicast_group": server.multicast_group,
        "version": list(server.version),
        "rate": server.rate,
    }


def _natnet_twin(args: argparse.Namespace) -> int:
    from jugglelib import sim
    from jugglelib.policy import JugglingPolicy
    from jugglelib.tracking.twin import Dropouts, NatNetTwin

    faults = Dropouts(
        rate=args.dropouts, packet_loss=args.packet_loss, spurious=args.spurious, noise=args.noise
    )
    policy = JugglingPolicy.load(args.policy)
    result = sim.rollouts(policy, 1, seed=args.seed, record=True, max_duration=args.duration)
    twin = NatNetTwin.from_recording(
        result.recording,
        0,
        rate=args.rate,
        funnel_radius=None if args.no_occlusion else 0.06,
        lead_in=args.lead_in,
        dropouts=faults,
        seed=args.seed,
        version=args.version,
    )
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    with make_server(
        args, twin.model_definitions(), prefix="", version=args.version, mode=MODE_EDIT
    ) as server:
        ready = {
            "event": "ready",
            "pid": os.getpid(),
            "natnet": describe(server),
            "frames": len(twin),
            "juggling_duration": float(result.durations[0]),
        }
        if args.ready_file is not None:
            atomic_write_json(args.ready_file, ready)
        print(json.dumps(ready), flush=True)
        player = Player(server, twin.frame_at, len(twin), loop=args.loop)
        while not stop.is_set() and not player.wait(timeout=0.5):
            pass
        player.stop()
        print(
            json.dumps({"event": "done", "frames_sent": player.sent, "clients": len(server.clients)}),
            flush=True,
        )
    return 0
