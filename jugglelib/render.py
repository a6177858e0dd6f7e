"""Videos of the juggling scene: any rollout, a policy's, the progress of learning, a session's log.

Frames come from MuJoCo's own offscreen renderer (``mjv_updateScene``, ``mjr_render``, ``mjr_overlay``,
``mjr_readPixels``; [mujoco-docs, Visualization and Rendering]) on the scene the simulation runs
(:func:`jugglelib.sim.load_model`), posed at each frame from what was recorded at the control step nearest
the frame's time t_f = f / fps: the arm angles and both ball centres of a :class:`jugglelib.sim.Recording`
(balls upright: only their centres are recorded, and they are uniform spheres), or a session's joint log
and ball observations. So every ball is drawn where the simulation (or the tracker) put it; a ball that was
not observed is not drawn. Rendering changes only what is visual in the scene: it adds a sky gradient,
sizes the offscreen buffer to the frame and the shadow map to :data:`SHADOW_SIZE`.

A :class:`Clip` is what one video tile shows, already sampled at the frames: time, arm angles, ball
centres, and the overlay's figures, the catches so far (the catch rule of :mod:`jugglelib.reward` applied
to every control step up to the frame) and the juggling duration so far, min(t_f, T) for a rollout that
juggled T seconds.

OpenGL, offscreen and without a display. The backend is chosen when the first :class:`Renderer` is made:
``MUJOCO_GL`` (or ``PYOPENGL_PLATFORM``) when the user set it, else EGL when libEGL offers a device (a GPU,
or Mesa's software device), else OSMesa (Mesa's software rasteriser); with neither,
:class:`GLUnavailableError` names the Debian packages to install. The context is made here (with
``mujoco.egl`` or ``mujoco.osmesa``), not by ``mujoco.Renderer``, so the choice does not depend on whether
``mujoco`` was imported before ``MUJOCO_GL`` was set.

Videos are MP4 (H.264, yuv420p) or GIF (one palette for the whole clip, ``palettegen``/``paletteuse``),
encoded by the ffmpeg executable that the ``imageio-ffmpeg`` wheel ships (no system ffmpeg needed), and
written atomically (:mod:`jugglelib.io`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import functools
import math
import os
import tempfile
import weakref
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from jugglelib import reward, sim
from jugglelib.io import atomic_write_bytes
from jugglelib.policy import JugglingPolicy
from jugglelib.sim.model import BALL_NAMES, SCENE_PATH, ball_seat_frame, layout, load_model, scene_qpos
from jugglelib.validate import (
    InputError,
    JugglelibError,
    float_array,
    integer,
    number,
    one_of,
    positive,
)
from jugglelib.wam import wam4

__all__ = [
    "CAMERAS",
    "Camera",
    "Clip",
    "GLUnavailableError",
    "RenderError",
    "RenderInputError",
    "Renderer",
    "Video",
    "clip_from_log",
    "clip_from_result",
    "export_rollout",
    "gl_backend",
    "learning_clips",
    "render_frames",
    "render_learning",
    "render_log",
    "render_policy",
    "rollout_clip",
    "write_video",
]

GL_INSTALL_HINT = (
    "offscreen rendering needs EGL or OSMesa: on Debian or Ubuntu `apt-get install libegl1 libgl1-mesa-dri` "
    "(EGL) or `apt-get install libosmesa6` (OSMesa); to pick a backend yourself set MUJOCO_GL=egl, osmesa "
    "or glfw"
)
VIDEO_FORMATS = (".mp4", ".gif")
LAYOUTS = ("grid", "sequence")
MAX_SIZE = 3840  # px, the largest frame side accepted (a 4K frame)
DEFAULT_AFTER_DROP = 1.0  # s, a clip goes on this long after the juggling ended (the ball reaches the floor)
#: px, the shadow map's side: with MuJoCo's default 4096 a 640 x 480 frame took 1.09-1.45x as long in
#: software GL (five runs of `python benchmarks/bench_render.py`), and 1024 px shadows look the same (a
#: wide-camera frame at 640 x 480: mean difference 0.006 of 255 levels)
SHADOW_SIZE = 1024
_SKY = ((0.62, 0.74, 0.86), (0.16, 0.20, 0.26))  # sky gradient, top and bottom colours


class RenderError(JugglelibError, RuntimeError):
    """Rendering or encoding failed (no OpenGL, no encoder, ffmpeg refused)."""


class GLUnavailableError(RenderError):
    """No offscreen OpenGL context could be made; the message names what to install."""


class RenderInputError(InputError):
    """Bad input to a rendering entry point; the message names the field, the value and the limit."""


# --------------------------------------------------------------------------------------------------
# Cameras
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Camera:
    """A free camera of MuJoCo (``mjvCamera``, type free): it looks at ``lookat`` (m, world frame) from
    ``distance`` (m) along the direction (cos e cos a, cos e sin a, sin e), azimuth a and elevation e in
    degrees (e < 0: from above), with the model's vertical field of view (``visual/global/fovy``)."""

    name: str
    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float
    description: str

    def mjv(self) -> mujoco.MjvCamera:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = self.lookat
        camera.distance = self.distance
        camera.azimuth = self.azimuth
        camera.elevation = self.elevation
        return camera


#: The three views of the scene. The balls fly almost vertically at x = 0.9 m, y = +-0.09 m (the throw
#: plane is the plane x = 0.9 m), from the funnel at 1.1 m up to 2.2 m (ball 1) and from the launcher's
#: 2.7 m release (ball 2); the launcher hangs up to 3.38 m, the floor is z = 0 (scene.xml).
CAMERAS: dict[str, Camera] = {
    camera.name: camera
    for camera in (
        Camera(
            "arm", (0.6, 0.0, 1.45), 2.1, 140.0, -6.0, "the arm and the funnel, up to ball 1's highest point"
        ),
        Camera(
            "wide", (0.5, 0.0, 1.7), 4.7, 140.0, -6.0, "the whole scene: floor, stand, arm and the launcher"
        ),
        Camera(
            "side",
            (0.9, 0.0, 1.8),
            2.6,
            180.0,
            0.0,
            "the throw plane face on: both balls' paths side by side",
        ),
    )
}


def _camera(camera: Camera | str) -> Camera:
    if isinstance(camera, Camera):
        return camera
    return CAMERAS[one_of(camera, "camera", CAMERAS, error=RenderInputError)]


# --------------------------------------------------------------------------------------------------
# OpenGL
# --------------------------------------------------------------------------------------------------


@functools.cache
def _egl_devices() -> int:
    """Number of EGL devices libEGL reports (eglQueryDevicesEXT), 0 without libEGL or the extension."""
    name = ctypes.util.find_library("EGL")
    if name is None:
        return 0
    try:
        lib = ctypes.CDLL(name)
    except OSError:
        return 0
    lib.eglGetProcAddress.restype = ctypes.c_void_p
    lib.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    address = lib.eglGetProcAddress(b"eglQueryDevicesEXT")
    if not address:
        return 0
    prototype = ctypes.CFUNCTYPE(
        ctypes.c_uint, ctypes.c_int32, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_int32)
    )
    count = ctypes.c_int32(0)
    if not prototype(address)(0, None, ctypes.byref(count)):
        return 0
    return int(count.value)


@functools.cache
def _has_osmesa() -> bool:
    return ctypes.util.find_library("OSMesa") is not None


def gl_backend() -> str:
    """The OpenGL backend offscreen rendering uses: ``MUJOCO_GL`` (or ``PYOPENGL_PLATFORM``) when set,
    else ``"egl"`` when libEGL offers a device, else ``"osmesa"`` when libOSMesa is installed.

    Raises :class:`GLUnavailableError` (naming the packages to install) when there is neither.
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform in ("egl", "osmesa"):
        return platform
    if _egl_devices() > 0:
        return "egl"
    if _has_osmesa():
        return "osmesa"
    raise GLUnavailableError(
        f"no OpenGL for offscreen rendering (no EGL device, no libOSMesa); {GL_INSTALL_HINT}"
    )


def _gl_context(width: int, height: int):
    """A current offscreen OpenGL context of the chosen backend (see :func:`gl_backend`)."""
    backend = gl_backend()
    if backend in ("disable", "disabled", "off", "false", "0"):
        raise GLUnavailableError(f"MUJOCO_GL={backend} disables OpenGL; {GL_INSTALL_HINT}")
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:  # glfw, glx, ...: what mujoco chose from MUJOCO_GL when it was imported
            GLContext = mujoco.GLContext
        context = GLContext(width, height)
        context.make_current()
    except Exception as exc:  # ImportError, RuntimeError, PyOpenGL's errors: all mean "no context"
        raise GLUnavailableError(
            f"cannot make an offscreen OpenGL context with {backend} ({type(exc).__name__}: {exc}); "
            f"{GL_INSTALL_HINT}"
        ) from exc
    return context


def _free(context, mjr) -> None:
    context.make_current()
    mjr.free()
    context.free()


# --------------------------------------------------------------------------------------------------
# What a tile shows
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Clip:
    """One tile of a video, sampled at its frames t_f = f / fps (f = 0 .. F-1); arrays are read-only.

    ``balls`` NaN where a ball is not shown (not observed); ``catches`` and ``juggling`` (s) are the
    overlay's figures so far; ``duration`` (s) the whole juggling duration of the rollout (None: unknown).
    """

    fps: float
    time: np.ndarray  # (F,) s
    arm_q: np.ndarray  # (F, 4) rad
    balls: np.ndarray  # (F, 2, 3) m, world frame
    catches: np.ndarray  # (F,) int
    juggling: np.ndarray  # (F,) s, NaN when unknown
    duration: float | None
    label: str = ""

    def __len__(self) -> int:
        return len(self.time)

    def overlay(self, f: int) -> tuple[str, str]:
        """The overlay of frame ``f``: left column (names) and right column (values), one line each."""
        juggled = self.juggling[f]
        if np.isnan(juggled):
            juggling = "unknown"
        else:
            dropped = self.duration is not None and self.time[f] > self.duration + 1e-9
            juggling = f"{juggled:.2f} s" + (" (dropped)" if dropped else "")
        return "time\ncatches\njuggling", f"{self.time[f]:.2f} s\n{int(self.catches[f])}\n{juggling}"


def _frame_times(start: float, end: float, fps: float) -> np.ndarray:
    """Frame times t_f = start + f / fps for f = 0 .. floor((end - start) fps): every frame up to ``end`` (s)."""
    count = int(math.floor((end - start) * fps + 1e-9)) + 1
    return start + np.arange(count) / fps


def _catches_at(distances: np.ndarray, valid: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Catches (:func:`jugglelib.reward.count_catches`) over the steps 0 .. rows[f], for each frame f.

    ``distances`` (T, 2) m of each ball from the ball seat (NaN: unknown, keeps the ball's class),
    ``valid`` (T,) the steps that count; ball 1 starts caught, ball 2 away (a rollout's start).
    ``rows`` are non-decreasing step indices.
    """
    state = np.array([reward.CAUGHT, reward.AWAY], dtype=np.int8)
    total, start = 0, 0
    out = np.zeros(len(rows), dtype=np.int64)
    for f, row in enumerate(rows):
        stop = int(row) + 1
        if stop > start:
            for b in range(2):
                count, state[b] = reward.count_catches(distances[start:stop, b], state[b], valid[start:stop])
                total += int(count)
            start = stop
        out[f] = total
    return out


def _sampled_clip(fps, time, rows, step_time, arm_q, balls, seat, duration, label) -> Clip:
    """The Clip of frames at ``time`` showing steps ``rows`` of per-step arrays (T, ...) at ``step_time``."""
    distances = np.linalg.norm(balls - seat[:, None, :], axis=-1)
    valid = np.ones(len(step_time), dtype=bool) if duration is None else step_time < duration - 1e-9
    catches = _catches_at(distances, valid, rows)
    juggling = np.full(len(time), np.nan) if duration is None else np.minimum(time, duration)
    arrays = (np.array(time, dtype=float), arm_q[rows], balls[rows], catches, juggling)
    for array in arrays:
        array.setflags(write=False)
    return Clip(float(fps), *arrays, duration=duration, label=str(label))


def clip_from_result(
    result,
    rollout: int = 0,
    *,
    fps: float = 30.0,
    end: float | None = None,
    after_drop: float = DEFAULT_AFTER_DROP,
    label: str = "",
) -> Clip:
    """The clip of rollout ``rollout`` of a :class:`jugglelib.sim.RolloutResult` simulated with ``record=True``.

    Frame f shows the control step nearest t_f = f / fps. The clip ends at ``end`` (s) or ``after_drop`` s
    after the juggling ended, whichever comes first, and never after the last recorded step (a rollout is
    recorded to the end of the chunk in which it dropped a ball: simulate with ``chunk_duration`` equal to
    ``max_duration`` to see the ball reach the floor).
    """
    recording = result.recording
    if recording is None:
        raise RenderInputError("the result has no recording: simulate with record=True")
    rollout = integer(
        rollout, "rollout", minimum=0, maximum=len(result.durations) - 1, error=RenderInputError
    )
    fps = positive(fps, "fps", unit="frames per second", error=RenderInputError)
    after_drop = number(after_drop, "after_drop", minimum=0.0, unit="s", error=RenderInputError)
    arm_q, balls = recording.arm_q[rollout], recording.balls[rollout]
    recorded = np.all(np.isfinite(arm_q), axis=1) & np.all(np.isfinite(balls), axis=(1, 2))
    last = len(recorded) if recorded.all() else int(np.argmin(recorded))
    if last < 1:
        raise RenderInputError(f"rollout {rollout} has no recorded step")
    duration = float(result.durations[rollout])
    stop = min(float(recording.time[last - 1]), duration + after_drop)
    if end is not None:
        stop = min(stop, positive(end, "end", unit="s", error=RenderInputError))
    time = _frame_times(0.0, stop, fps)
    rows = np.minimum(np.rint(time / result.dt).astype(np.intp), last - 1)
    return _sampled_clip(
        fps, time, rows, recording.time, arm_q, balls, recording.seat[rollout], duration, label
    )


def clip_from_log(data: Mapping, *, fps: float = 30.0, label: str = "") -> Clip:
    """The clip of a logged rollout: a session's rollout file as
    :meth:`jugglelib.session.Session.load_rollout` returns it.

    ``data``: ``t`` (n,) s and ``q`` (n, 4) rad, the measured joint angles of every control step;
    ``ball_t`` (m,) s and ``ball_position`` (m, 2, 3) m, the ball observations (NaN: not seen); optional
    ``meta`` with the rollout's juggling duration, ``reward`` (the label) or else ``tracked_reward`` (s).
    Frame f shows the joint sample nearest its time and each ball's nearest observation, or no ball where
    the nearest observation is more than 1.5 observation periods away or NaN. The catches are counted on
    those observations against the ball seat of the measured pose.
    """
    fps = positive(fps, "fps", unit="frames per second", error=RenderInputError)
    for key in ("t", "q", "ball_t", "ball_position"):
        if key not in data:
            raise RenderInputError(f"the rollout log has no {key!r} (expected t, q, ball_t, ball_position)")
    t = float_array(data["t"], "t", shape=(None,), error=RenderInputError)
    q = float_array(data["q"], "q", shape=(len(t), 4), error=RenderInputError)
    ball_t = float_array(data["ball_t"], "ball_t", shape=(None,), error=RenderInputError)
    observed = float_array(
        data["ball_position"],
        "ball_position",
        shape=(len(ball_t), 2, 3),
        finite=False,
        error=RenderInputError,
    )
    if len(t) < 1 or np.any(np.diff(t) < 0) or np.any(np.diff(ball_t) < 0):
        raise RenderInputError(
            f"t must hold at least one sample and t, ball_t must not decrease, got {len(t)} samples"
        )
    balls = np.full((len(t), 2, 3), np.nan)
    if len(ball_t):
        nearest = _nearest(ball_t, t)
        period = float(np.median(np.diff(ball_t))) if len(ball_t) > 1 else 0.0
        close = np.abs(ball_t[nearest] - t) <= 1.5 * period + 1e-9
        balls[close] = observed[nearest[close]]
    model = load_model()
    lay, scratch = layout(model), mujoco.MjData(model)
    seat = np.array([ball_seat_frame(model, row, scratch, lay=lay)[0] for row in q])
    meta = data.get("meta") or {}
    duration = meta.get("reward") if meta.get("reward") is not None else meta.get("tracked_reward")
    time = _frame_times(float(t[0]), float(t[-1]), fps)
    rows = _nearest(t, time)
    return _sampled_clip(
        fps, time, rows, t, q, balls, seat, None if duration is None else float(duration), label
    )


def _nearest(samples: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the sample (sorted ``samples``) nearest each of ``times``."""
    if len(samples) == 1:
        return np.zeros(len(times), dtype=np.intp)
    right = np.clip(np.searchsorted(samples, times), 1, len(samples) - 1)
    left = right - 1
    pick_left = np.abs(times - samples[left]) <= np.abs(samples[right] - times)
    return np.where(pick_left, left, right).astype(np.intp)


# --------------------------------------------------------------------------------------------------
# The renderer
# --------------------------------------------------------------------------------------------------


def _size(value, name: str) -> int:
    value = integer(value, name, minimum=16, maximum=MAX_SIZE, error=RenderInputError)
    if value % 2:
        raise RenderInputError(f"{name} must be even (H.264 stores 2 x 2 blocks of colour), got {value}")
    return value


def _grid(n: int, columns: int | None = None) -> tuple[int, int]:
    """(rows, columns) of a grid of ``n`` tiles: ``columns`` (default ceil(sqrt(n))) wide."""
    columns = math.ceil(math.sqrt(n)) if columns is None else columns
    return math.ceil(n / columns), columns


def _font_scale(height: int) -> mujoco.mjtFontScale:
    """MuJoCo's overlay font for tiles ``height`` px high: 100% up to 300 px, 150% up to 720 px, else 200%."""
    if height <= 300:
        return mujoco.mjtFontScale.mjFONTSCALE_100
    return mujoco.mjtFontScale.mjFONTSCALE_150 if height <= 720 else mujoco.mjtFontScale.mjFONTSCALE_200


class Renderer:
    """An offscreen renderer of the juggling scene, ``width`` x ``height`` px (one OpenGL context).

    Use it as a context manager (or call :meth:`close`); :meth:`render` draws one frame of one or more
    clips side by side. ``tiles``: how many clips a frame will show (it sizes the overlay's font).
    """

    def __init__(self, width: int = 640, height: int = 480, *, tiles: int = 1):
        self.width, self.height = _size(width, "width"), _size(height, "height")
        spec = mujoco.MjSpec.from_file(str(SCENE_PATH))
        spec.add_texture(
            name="render_sky",
            type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
            rgb1=_SKY[0],
            rgb2=_SKY[1],
            width=256,
            height=1536,
        )
        spec.visual.global_.offwidth = self.width
        spec.visual.global_.offheight = self.height
        spec.visual.quality.shadowsize = SHADOW_SIZE
        self.model = spec.compile()
        self._layout = layout(self.model)
        self._data = mujoco.MjData(self.model)
        self._ball_geoms = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in BALL_NAMES]
        self._option = mujoco.MjvOption()
        self._scene = mujoco.MjvScene(self.model, maxgeom=2 * self.model.ngeom + 64)
        context = _gl_context(self.width, self.height)
        tiles = integer(tiles, "tiles", minimum=1, error=RenderInputError)
        mjr = mujoco.MjrContext(self.model, _font_scale(self.height // _grid(tiles)[0]))
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, mjr)
        self._context, self._mjr = context, mjr
        self._pixels = np.zeros((self.height, self.width, 3), dtype=np.uint8)
        self._close = weakref.finalize(self, _free, context, mjr)

    def close(self) -> None:
        """Free the OpenGL context (also done at garbage collection and at exit)."""
        self._close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def render(
        self, tiles: Sequence[tuple[Clip, int]], camera: Camera | str = "arm", *, columns: int | None = None
    ):
        """One frame (height, width, 3) uint8, rows top to bottom: frame ``f`` of each ``(clip, f)`` in a
        grid of ``columns`` (default ceil(sqrt(n))) tiles, each with its overlay and label."""
        if not self._close.alive:
            raise RenderError("the renderer is closed")
        camera = _camera(camera).mjv()
        rows, columns = _grid(len(tiles), columns)
        width, height = self.width // columns, self.height // rows
        self._context.make_current()
        full = mujoco.MjrRect(0, 0, self.width, self.height)
        mujoco.mjr_rectangle(full, 0.0, 0.0, 0.0, 1.0)
        for i, (clip, f) in enumerate(tiles):
            row, column = divmod(i, columns)
            rect = mujoco.MjrRect(column * width, self.height - (row + 1) * height, width, height)
            self._draw(clip, f, camera, rect)
        mujoco.mjr_readPixels(self._pixels, None, full, self._mjr)
        return self._pixels[::-1].copy()

    def _draw(self, clip: Clip, f: int, camera: mujoco.MjvCamera, rect: mujoco.MjrRect) -> None:
        balls = clip.balls[f : f + 1]
        self._data.qpos[:] = scene_qpos(
            self.model, clip.arm_q[f : f + 1], np.nan_to_num(balls), lay=self._layout
        )[0]
        mujoco.mj_kinematics(self.model, self._data)
        mujoco.mj_camlight(self.model, self._data)
        mujoco.mjv_updateScene(
            self.model, self._data, self._option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        hidden = {
            g for g, ball in zip(self._ball_geoms, balls[0], strict=True) if not np.all(np.isfinite(ball))
        }
        if hidden:
            for k in range(self._scene.ngeom):
                geom = self._scene.geoms[k]
                if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM and geom.objid in hidden:
                    geom.rgba[3] = 0.0
        mujoco.mjr_render(rect, self._scene, self._mjr)
        left, right = clip.overlay(f)
        font = mujoco.mjtFont.mjFONT_NORMAL
        mujoco.mjr_overlay(font, mujoco.mjtGridPos.mjGRID_TOPLEFT, rect, left, right, self._mjr)
        if clip.label:
            mujoco.mjr_overlay(font, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, rect, clip.label, "", self._mjr)


def render_frames(
    renderer: Renderer,
    clips: Sequence[Clip],
    *,
    camera: Camera | str = "arm",
    layout: str = "grid",
    on_frame: Callable[[int, int], None] | None = None,
) -> Iterator[np.ndarray]:
    """The frames of a video of ``clips``: side by side (``layout="grid"``, as long as the longest; a clip
    that ended holds its last frame) or one after the other (``"sequence"``). ``on_frame(done, total)``
    after each frame."""
    clips = _clips(clips)
    one_of(layout, "layout", LAYOUTS, error=RenderInputError)
    _camera(camera)
    if layout == "grid":
        total = max(len(c) for c in clips)
        plan = ([(c, min(f, len(c) - 1)) for c in clips] for f in range(total))
    else:
        total = sum(len(c) for c in clips)
        plan = ([(c, f)] for c in clips for f in range(len(c)))
    for done, tiles in enumerate(plan, start=1):
        frame = renderer.render(tiles, camera)
        if on_frame is not None:
            on_frame(done, total)
        yield frame


def _clips(clips: Sequence[Clip]) -> list[Clip]:
    clips = [clips] if isinstance(clips, Clip) else list(clips)
    if not clips or not all(isinstance(c, Clip) for c in clips):
        raise RenderInputError("clips must be one or more jugglelib.render.Clip")
    rates = {c.fps for c in clips}
    if len(rates) != 1:
        raise RenderInputError(f"the clips of one video must share one fps, got {sorted(rates)}")
    return clips


# --------------------------------------------------------------------------------------------------
# Writing videos
# --------------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------------
# Policies, learning runs, the tuning panel, sessions
# --------------------------------------------------------------------------------------------------


def _duration(value, name: str = "duration") -> float:
    """A clip length (s): a positive multiple of the 2 ms control step (the simulation's rule)."""
    value = positive(value, name, unit="s", error=RenderInputError)
    dt = wam4().control_dt
    if abs(round(value / dt) * dt - value) > 1e-9 * max(1.0, value):
        raise RenderInputError(f"{name} must be a multiple of the {dt} s control step, got {value!r} s")
    return value


def rollout_clip(
    policy: JugglingPolicy,
    *,
    seed: int | None = 0,
    duration: float = 10.0,
    fps: float = 30.0,
    after_drop: float = DEFAULT_AFTER_DROP,
    label: str | None = None,
    options: sim.RolloutOptions | None = None,
) -> Clip:
    """Simulate one rollout of ``policy`` (its pattern: the mean) and return its clip.

    ``options``: the noise model and the model variant of the rollout (:class:`jugglelib.sim.RolloutOptions`;
    default: the documented noise on the nominal model; a learning run's are its config's); ``seed``: the
    noise's seed, or None for a noise-free rollout. The rollout is capped at ``duration`` (s) and simulated
    to the end (one chunk), so a dropped ball is seen falling for ``after_drop`` s. ``label`` defaults to
    the policy's name.
    """
    if not isinstance(policy, JugglingPolicy):
        raise RenderInputError(f"policy must be a JugglingPolicy, got {type(policy).__name__}")
    if seed is not None:
        seed = integer(seed, "seed", minimum=0, error=RenderInputError)
    duration = _duration(duration)
    options = sim.RolloutOptions() if options is None else options
    if not isinstance(options, sim.RolloutOptions):
        raise RenderInputError(
            f"options must be a jugglelib.sim.RolloutOptions, got {type(options).__name__}"
        )
    options = dataclasses.replace(
        options,
        noise=None if seed is None else options.noise,
        max_duration=duration,
        record=True,
        chunk_duration=duration,
    )
    result = sim.rollouts(policy, 1, seed=seed, options=options)
    name = policy.name if label is None else label
    return clip_from_result(result, 0, fps=fps, after_drop=after_drop, label=name)


def render_policy(
    policy: JugglingPolicy,
    out: str | os.PathLike,
    *,
    seed: int | None = 0,
    duration: float = 10.0,
    fps: float = 30.0,
    **view,
) -> Video:
    """A video of one rollout of ``policy`` (see :func:`rollout_clip`) in ``out`` (.mp4 or .gif);
    ``view``: ``camera``, ``width``, ``height``, ``on_frame`` of :func:`render_clips`."""
    _camera(view.get("camera", "arm"))  # before anything is simulated
    return render_clips([rollout_clip(policy, seed=seed, duration=duration, fps=fps)], out, **view)


@dataclasses.dataclass(frozen=True)
class EpisodeMean:
    """The mean policy of one episode of a learning run (the Gaussian its rollouts were drawn from)."""

    episode: int  # 1-based, as in the learning curve
    policy: JugglingPolicy
    mean_return: float  # s, mean juggling duration of the episode's rollouts


def episode_means(folder: str | os.PathLike, episodes: Sequence[int]) -> list[EpisodeMean]:
    """The mean policy and mean return of each chosen episode (1-based) of the run folder ``folder``.

    Episode 1's rollouts were drawn around the start policy's mean; episode k's (k > 1) around the mean
    of the learner state saved after episode k - 1 (:meth:`jugglelib.learning.RunFolder.sampling_mean`,
    which counts from 0).
    """
    from jugglelib.learning import RunFolder

    run = RunFolder(folder)
    done = run.completed_episodes()
    if done == 0:
        raise RenderInputError(f"{run.out} holds no finished episode")
    episodes = [integer(k, "episode", minimum=1, maximum=done, error=RenderInputError) for k in episodes]
    if not episodes:
        raise RenderInputError("choose at least one episode")
    start = run.start_policy()
    returns, _ = run.load_episodes(done)
    means = []
    for episode in episodes:
        k = episode - 1  # the run folder's numbering
        policy = start.from_vector(run.sampling_mean(k))
        means.append(EpisodeMean(episode, policy, float(returns[k].mean())))
    return means


def learning_clips(
    folder: str | os.PathLike,
    episodes: Sequence[int] = (1, 5, 10, 20),
    *,
    seed: int | None = 0,
    duration: float | None = None,
    fps: float = 30.0,
) -> list[Clip]:
    """One clip per chosen episode of a learning run: a rollout of the episode's mean policy, labelled
    with the episode and its mean return, run as the episode's rollouts ran (the run's noise model and the
    episode's model variant, ``LearnConfig.rollout_options``). Every clip has the same noise draw
    (``seed``; None: none); ``duration`` defaults to the run's ``max_duration``."""
    from jugglelib.learning import RunFolder

    config = RunFolder(folder).read_config()
    duration = config.max_duration if duration is None else duration
    return [
        rollout_clip(
            mean.policy,
            seed=seed,
            duration=duration,
            fps=fps,
            label=f"episode {mean.episode}: mean return {mean.mean_return:.2f} s",
            options=config.rollout_options(mean.episode - 1),
        )
        for mean in episode_means(folder, episodes)
    ]


def render_learning(
    folder: str | os.PathLike,
    out: str | os.PathLike,
    *,
    episodes: Sequence[int] = (1, 5, 10, 20),
    seed: int | None = 0,
    duration: float | None = None,
    fps: float = 30.0,
    **view,
) -> Video:
    """The progress video of a learning run (the simulation's counterpart of the paper's learning video):
    the mean policy of each chosen episode (:func:`learning_clips`), side by side or in sequence;
    ``view``: ``camera``, ``width``, ``height``, ``layout``, ``on_frame`` of :func:`render_clips`."""
    _camera(view.get("camera", "arm"))  # before anything is simulated
    one_of(view.get("layout", "grid"), "layout", LAYOUTS, error=RenderInputError)
    clips = learning_clips(folder, episodes, seed=seed, duration=duration, fps=fps)
    return render_clips(clips, out, **view)


def export_rollout(
    result, rollout: int, out: str | os.PathLike, *, label: str = "", fps: float = 30.0, **view
) -> Video:
    """A video of rollout ``rollout`` of a recorded :class:`jugglelib.sim.RolloutResult` (what the tuning
    panel's Simulate shows), to the end of its recording; ``view`` as for :func:`render_clips`."""
    return render_clips([clip_from_result(result, rollout, fps=fps, label=label)], out, **view)


def render_log(data: Mapping, out: str | os.PathLike, *, label: str = "", fps: float = 30.0, **view) -> Video:
    """A video of a logged rollout (a session's rollout file, see :func:`clip_from_log`): the twin's
    scene posed by the measured joint angles and the observed balls; ``view`` as for :func:`render_clips`."""
    return render_clips([clip_from_log(data, fps=fps, label=label)], out, **view)
