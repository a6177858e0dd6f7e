"""Writing videos: MP4 (H.264, yuv420p) or GIF (one palette for the whole clip, ``palettegen`` /
``paletteuse``), encoded by the ffmpeg executable that the ``imageio-ffmpeg`` wheel ships (no system ffmpeg
needed), and written atomically (:mod:`jugglelib.io`); and the video of a list of clips.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from jugglelib.io import atomic_write_bytes
from jugglelib.render.clips import Clip
from jugglelib.render.errors import RenderError, RenderInputError
from jugglelib.render.scene import Camera, Renderer, _clips, render_frames
from jugglelib.validate import one_of, positive

VIDEO_FORMATS = (".mp4", ".gif")


@dataclasses.dataclass(frozen=True)
class Video:
    """A written video: its file, frame count, frame rate, size, and the clips it shows."""

    path: Path
    frames: int
    fps: float
    width: int
    height: int
    clips: tuple[Clip, ...] = ()

    @property
    def seconds(self) -> float:
        """Length of the video (s)."""
        return self.frames / self.fps


def _encoder_options(suffix: str) -> dict:
    if suffix == ".mp4":
        return {
            "codec": "libx264",
            "pix_fmt_out": "yuv420p",
            "quality": 7,
            "output_params": ["-movflags", "+faststart"],
        }
    # one palette for the whole clip (palettegen), frames stored as changed rectangles (diff_mode)
    graph = "split[a][b];[a]palettegen=stats_mode=diff[p];[b][p]paletteuse=dither=bayer:bayer_scale=4:diff_mode=rectangle"
    return {
        "codec": "gif",
        "pix_fmt_out": "pal8",
        "quality": None,
        "output_params": ["-filter_complex", graph, "-loop", "0"],
    }


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike, *, fps: float) -> Video:
    """Encode ``frames`` ((H, W, 3) uint8, all one size) at ``fps`` into ``path`` (.mp4 or .gif), atomically.

    The encoder is the ffmpeg executable of the imageio-ffmpeg wheel; it writes into a temporary folder,
    and the finished file replaces ``path`` in one rename.
    """
    path = Path(path)
    suffix = one_of(path.suffix.lower(), f"the suffix of {path}", VIDEO_FORMATS, error=RenderInputError)
    fps = positive(fps, "fps", unit="frames per second", error=RenderInputError)
    try:
        import imageio_ffmpeg
    except ImportError as exc:
        raise RenderError(
            "writing videos needs imageio-ffmpeg (`python -m pip install imageio-ffmpeg`; its wheel ships ffmpeg)"
        ) from exc
    iterator = iter(frames)
    first = next(iterator, None)
    if first is None:
        raise RenderInputError("no frames to write")
    shape = np.shape(first)
    if len(shape) != 3 or shape[2] != 3:
        raise RenderInputError(f"frames must be (height, width, 3) uint8 arrays, got shape {shape}")
    count = 0
    with tempfile.TemporaryDirectory(prefix="jugglelib-video-") as folder:
        target = Path(folder) / f"video{suffix}"
        writer = imageio_ffmpeg.write_frames(
            str(target),
            (shape[1], shape[0]),
            fps=fps,
            macro_block_size=1,
            ffmpeg_log_level="error",
            **_encoder_options(suffix),
        )
        writer.send(None)
        try:
            for frame in _chain(first, iterator):
                if np.shape(frame) != shape or np.asarray(frame).dtype != np.uint8:
                    raise RenderInputError(
                        f"frame {count} has shape {np.shape(frame)} and dtype {np.asarray(frame).dtype}, "
                        f"expected {shape} uint8 like frame 0"
                    )
                writer.send(np.ascontiguousarray(frame))
                count += 1
        finally:
            try:
                writer.close()
            except (OSError, RuntimeError) as exc:
                raise RenderError(f"ffmpeg failed to write {path.name}: {exc}") from exc
        data = target.read_bytes()
    atomic_write_bytes(path, data)
    return Video(path, count, fps, int(shape[1]), int(shape[0]))


def _chain(first, rest):
    yield first
    yield from rest


def render_clips(
    clips: Sequence[Clip],
    out: str | os.PathLike,
    *,
    camera: Camera | str = "arm",
    width: int = 640,
    height: int = 480,
    layout: str = "grid",
    on_frame: Callable[[int, int], None] | None = None,
) -> Video:
    """Render ``clips`` (see :func:`render_frames`) into the video file ``out`` (.mp4 or .gif)."""
    clips = _clips(clips)
    with Renderer(width, height, tiles=len(clips) if layout == "grid" else 1) as renderer:
        frames = render_frames(renderer, clips, camera=camera, layout=layout, on_frame=on_frame)
        video = write_video(frames, out, fps=clips[0].fps)
    return dataclasses.replace(video, clips=tuple(clips))
