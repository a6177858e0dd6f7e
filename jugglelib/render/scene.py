"""The renderer: MuJoCo's offscreen renderer on the juggling scene, its cameras, and the frames of clips.

Frames come from MuJoCo's own renderer (``mjv_updateScene``, ``mjr_render``, ``mjr_overlay``,
``mjr_readPixels``; [mujoco-docs, Visualization and Rendering]) on the scene the simulation runs
(:func:`jugglelib.sim.load_model`). Rendering changes only what is visual in the scene: it adds a sky
gradient, sizes the offscreen buffer to the frame and the shadow map to :data:`SHADOW_SIZE`.
"""

from __future__ import annotations

import dataclasses
import math
import weakref
from collections.abc import Callable, Iterator, Sequence

import mujoco
import numpy as np

from jugglelib.render.clips import Clip
from jugglelib.render.errors import RenderError, RenderInputError
from jugglelib.render.gl import _free, _gl_context
from jugglelib.sim.model import BALL_NAMES, SCENE_PATH, layout, scene_qpos
from jugglelib.validate import integer, one_of

LAYOUTS = ("grid", "sequence")
MAX_SIZE = 3840  # px, the largest frame side accepted (a 4K frame)
#: px, the shadow map's side: with MuJoCo's default 4096 a 640 x 480 frame took 1.09-1.45x as long in
#: software GL (five runs of `python benchmarks/bench_render.py`), and 1024 px shadows look the same (a
#: wide-camera frame at 640 x 480: mean difference 0.006 of 255 levels)
SHADOW_SIZE = 1024
_SKY = ((0.62, 0.74, 0.86), (0.16, 0.20, 0.26))  # sky gradient, top and bottom colours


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
