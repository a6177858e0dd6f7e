"""Rendering speed: frames per second for each frame size, and render time against the simulation's time.

Run: python benchmarks/bench_render.py [--policy data/results/learn/final_policy.json] [--frames 30]
                                        [--sizes 320x240 640x480 1280x720]

1. The simulation: ``render.rollout_clip`` of a 10 s rollout at 30 fps (what ``python -m jugglelib render``
   simulates before it draws: one rollout, recorded, to its end), median of 3 runs. This is the baseline.
2. Each size: a :class:`jugglelib.render.Renderer` draws ``--frames`` frames of that clip (one tile with its
   overlay, the pixels read back), median time per frame after a warm-up frame; the sizes take turns in
   ``--rounds`` rounds. Printed: frames per second, the time to render the 10 s clip (300 frames), its ratio
   to the simulation's time, and to real time.
3. The shadow map: 640x480 frames with MuJoCo's default 4096 px shadow map against the renderer's
   ``SHADOW_SIZE``, in the same rounds.
4. Encoding at 640x480: those frames written as MP4 and as GIF (frames per second of the encoder alone).

The OpenGL backend is chosen as for the command (``jugglelib.render.gl_backend``: EGL or OSMesa, software
rendering on a machine without a GPU).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from jugglelib import render
from jugglelib.learning import RunFolder
from jugglelib.policy import JugglingPolicy

ROOT = Path(__file__).resolve().parents[1]
CLIP_SECONDS, FPS = 10.0, 30.0


def interleaved(renderers: dict, clip: render.Clip, frames: int, rounds: int) -> dict:
    """Median seconds per frame of each renderer over ``frames`` frames spread over the clip, timed in
    ``rounds`` rounds that take turns (each round draws frames / rounds frames with every renderer), so
    that a change of load on the shared machine hits every configuration alike."""
    step = max(1, len(clip) // frames)
    indices = [min(f, len(clip) - 1) for f in range(0, step * frames, step)]
    samples = {key: [] for key in renderers}
    for renderer in renderers.values():
        renderer.render([(clip, 0)])  # warm-up
    for r in range(rounds):
        for key, renderer in renderers.items():
            for f in indices[r::rounds]:
                start = time.perf_counter()
                renderer.render([(clip, f)])
                samples[key].append(time.perf_counter() - start)
    return {key: statistics.median(values) for key, values in samples.items()}


def size(text: str) -> tuple[int, int]:
    width, _, height = text.partition("x")
    return int(width), int(height)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--policy", type=Path, default=RunFolder(ROOT / "data" / "results" / "learn").final_policy_file
    )
    parser.add_argument("--frames", type=int, default=30, help="frames timed per size")
    parser.add_argument("--rounds", type=int, default=5, help="rounds the sizes take turns in")
    parser.add_argument("--sizes", type=size, nargs="+", default=[(320, 240), (640, 480), (1280, 720)])
    args = parser.parse_args()

    policy = JugglingPolicy.load(args.policy)
    print(
        f"OpenGL backend: {render.gl_backend()}; {len(os.sched_getaffinity(0))} cores; policy {policy.name}"
    )
    simulate = []
    for _ in range(3):
        start = time.perf_counter()
        clip = render.rollout_clip(policy, seed=0, duration=CLIP_SECONDS, fps=FPS)
        simulate.append(time.perf_counter() - start)
    sim_s = statistics.median(simulate)
    frames_total = len(clip)
    print(
        f"simulation of the {CLIP_SECONDS:g} s clip (juggled {clip.duration:.2f} s, {frames_total} frames at "
        f"{FPS:g} fps): {sim_s * 1e3:.1f} ms"
    )
    print(
        f"{'size':>10} {'ms/frame':>9} {'frames/s':>9} {'10 s clip':>10} {'/ simulation':>13} {'/ real time':>12}"
    )
    default = render.SHADOW_SIZE
    renderers = {}
    for width, height in args.sizes:
        renderers[(width, height, default)] = render.Renderer(width, height)
    render.SHADOW_SIZE = 4096  # MuJoCo's default shadow map, the baseline of the renderer's choice
    renderers[(640, 480, 4096)] = render.Renderer(640, 480)
    render.SHADOW_SIZE = default
    timed = interleaved(renderers, clip, args.frames, args.rounds)
    for width, height in args.sizes:
        seconds = timed[(width, height, default)]
        total = seconds * frames_total
        print(
            f"{f'{width}x{height}':>10} {seconds * 1e3:9.1f} {1 / seconds:9.2f} {total:9.1f}s "
            f"{total / sim_s:12.0f}x {total / CLIP_SECONDS:11.2f}x"
        )
    print(
        f"shadow map 4096 px: {timed[(640, 480, 4096)] * 1e3:.1f} ms/frame vs {default} px: "
        f"{timed[(640, 480, default)] * 1e3:.1f} ms/frame at 640x480 "
        f"({timed[(640, 480, 4096)] / timed[(640, 480, default)]:.2f}x)"
    )
    renderer = renderers[(640, 480, default)]
    images = [
        renderer.render([(clip, f)]) for f in range(0, frames_total, max(1, frames_total // args.frames))
    ]
    for each in renderers.values():
        each.close()
    with tempfile.TemporaryDirectory() as folder:
        for suffix in (".mp4", ".gif"):
            start = time.perf_counter()
            video = render.write_video(images, Path(folder) / f"clip{suffix}", fps=FPS)
            seconds = time.perf_counter() - start
            print(
                f"encode 640x480 {suffix[1:]}: {video.frames / seconds:.0f} frames/s "
                f"({video.path.stat().st_size / video.frames / 1e3:.1f} kB per frame)"
            )


if __name__ == "__main__":
    main()
