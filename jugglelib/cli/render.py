"""The ``render`` subcommand: a video of one rollout of a policy, or the progress video of a learning run.

A thin wrapper over :mod:`jugglelib.render`: ``render POLICY.json --out FILE`` or ``render RUN_FOLDER --out
FILE`` (a folder written by ``learn``), MP4 or GIF by the suffix of FILE.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jugglelib.cli.types import integer, positive_float
from jugglelib.validate import InputError

_positive_int = integer(1)
_non_negative_int = integer(0)


def _size(text: str) -> tuple[int, int]:
    """WIDTHxHEIGHT in pixels, e.g. 640x480."""
    width, sep, height = text.lower().partition("x")
    try:
        size = (int(width), int(height))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT in pixels (e.g. 640x480), got {text!r}"
        ) from None
    if not sep or min(size) < 1:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (e.g. 640x480), got {text!r}")
    return size


def _source(text: str) -> Path:
    from jugglelib.learning import RunFolder

    path = Path(text)
    if not (path.is_file() or RunFolder(path).config_file.is_file()):
        raise argparse.ArgumentTypeError(
            f"{text} is neither a policy file nor a learning run folder (a folder with {RunFolder.CONFIG})"
        )
    return path


def _render(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from jugglelib import render
    from jugglelib.policy import JugglingPolicy

    seed = None if args.no_noise else args.seed
    width, height = args.size
    bars: list[tqdm] = []  # opened at the first frame, once the input has been checked

    def on_frame(done: int, total: int) -> None:
        if not bars:
            bars.append(
                tqdm(total=total, desc="render", unit="frame", disable=args.no_progress, file=sys.stderr)
            )
        bars[0].update(done - bars[0].n)

    options = dict(fps=args.fps, camera=args.camera, width=width, height=height, on_frame=on_frame)
    if not args.source.is_dir() and (args.episodes is not None or args.layout is not None):
        raise InputError(
            f"--episodes and --layout are for a learning run folder; {args.source} is a policy file"
        )
    try:
        if args.source.is_dir():
            video = render.render_learning(
                args.source,
                args.out,
                episodes=args.episodes or [1, 5, 10, 20],
                seed=seed,
                duration=args.duration,
                layout=args.layout or "grid",
                **options,
            )
        else:
            policy = JugglingPolicy.load(args.source)
            video = render.render_policy(
                policy, args.out, seed=seed, duration=args.duration or 10.0, **options
            )
    finally:
        for bar in bars:
            bar.close()
    print(
        f"wrote {video.path}: {video.frames} frames, {video.seconds:.2f} s at {video.fps:g} fps, "
        f"{video.width}x{video.height}, camera {args.camera}"
    )
    for clip in video.clips:
        juggled = "unknown" if clip.duration is None else f"{clip.duration:.2f} s"
        print(f"{clip.label or 'rollout'}: juggled {juggled}, {int(clip.catches[-1])} catches shown")
    return 0


def add_parser(subparsers) -> None:
    """Register render (without importing MuJoCo: :mod:`jugglelib.render` checks the camera and layout)."""
    parser = subparsers.add_parser(
        "render",
        help="render a video (MP4 or GIF) of a policy juggling, or of a learning run's progress",
        description=(
            "Render one simulated rollout of POLICY (a policy JSON file: its pattern, under the seeded "
            "environment noise or none) or, for a learning run folder, the mean policy of chosen episodes "
            "side by side (or in sequence), each labelled with its episode and mean return. The overlay shows "
            "the time, the catches so far and the juggling duration. Offscreen OpenGL: EGL or OSMesa, chosen "
            "by itself (MUJOCO_GL overrides)."
        ),
    )
    parser.add_argument(
        "source", type=_source, metavar="POLICY|RUN", help="policy JSON file, or a learning run folder"
    )
    parser.add_argument("--out", type=Path, required=True, help="video file to write: .mp4 or .gif")
    parser.add_argument(
        "--camera",
        default="arm",
        help="arm: the arm and the funnel; wide: the whole scene with the launcher; side: the throw plane "
        "face on (default: %(default)s; jugglelib.render.CAMERAS)",
    )
    parser.add_argument(
        "--duration",
        type=positive_float,
        default=None,
        help="s of simulated juggling, a multiple of 0.002 (default: 10 for a policy, the run's cap for a run); "
        "a clip ends 1 s after a drop",
    )
    parser.add_argument(
        "--size",
        type=_size,
        default=(640, 480),
        metavar="WxH",
        help="frame size in pixels (default: 640x480)",
    )
    parser.add_argument(
        "--fps", type=positive_float, default=30.0, help="frames per second (default: %(default)s)"
    )
    parser.add_argument(
        "--seed", type=_non_negative_int, default=0, help="environment-noise seed (default: %(default)s)"
    )
    parser.add_argument("--no-noise", action="store_true", help="a noise-free rollout (no seed)")
    parser.add_argument(
        "--episodes",
        type=_positive_int,
        nargs="+",
        default=None,
        help="run folder: the episodes (1-based) to show (default: 1 5 10 20)",
    )
    parser.add_argument(
        "--layout",
        default=None,
        help="run folder: the episodes side by side (grid, the default) or one after the other (sequence)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=_render)
