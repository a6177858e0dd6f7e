"""Videos of the juggling scene: any rollout, a policy's, the progress of learning, a session's log.

One module per concern:

=============================  ======================================================================
:mod:`~jugglelib.render.gl`     which OpenGL backend, and an offscreen context (EGL, OSMesa or ``MUJOCO_GL``)
:mod:`~jugglelib.render.clips`  what one tile shows: a :class:`Clip` sampled from a recording or a session's log
:mod:`~jugglelib.render.scene`  the cameras and the :class:`Renderer` (MuJoCo's offscreen renderer), frames of clips
:mod:`~jugglelib.render.video`  encoding (MP4, GIF, atomically) and the video of a list of clips
:mod:`~jugglelib.render.runs`   what jugglelib makes: a policy's rollout, a learning run, Simulate, a session log
=============================  ======================================================================

The names below are the package's interface; import them from :mod:`jugglelib.render`.
"""

from jugglelib.render.clips import Clip, clip_from_log, clip_from_result
from jugglelib.render.errors import GLUnavailableError, RenderError, RenderInputError
from jugglelib.render.gl import gl_backend
from jugglelib.render.runs import (
    episode_means,
    export_rollout,
    learning_clips,
    render_learning,
    render_log,
    render_policy,
    rollout_clip,
)
from jugglelib.render.scene import CAMERAS, SHADOW_SIZE, Camera, Renderer, render_frames
from jugglelib.render.video import Video, render_clips, write_video

__all__ = [
    "CAMERAS",
    "SHADOW_SIZE",
    "Camera",
    "Clip",
    "GLUnavailableError",
    "RenderError",
    "RenderInputError",
    "Renderer",
    "Video",
    "clip_from_log",
    "clip_from_result",
    "episode_means",
    "export_rollout",
    "gl_backend",
    "learning_clips",
    "render_clips",
    "render_frames",
    "render_learning",
    "render_log",
    "render_policy",
    "rollout_clip",
    "write_video",
]
