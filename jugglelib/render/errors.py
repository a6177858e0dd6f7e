"""The errors of :mod:`jugglelib.render`."""

from __future__ import annotations

from jugglelib.validate import InputError, JugglelibError


class RenderError(JugglelibError, RuntimeError):
    """Rendering or encoding failed (no OpenGL, no encoder, ffmpeg refused)."""


class GLUnavailableError(RenderError):
    """No offscreen OpenGL context could be made; the message names what to install."""


class RenderInputError(InputError):
    """Bad input to a rendering entry point; the message names the field, the value and the limit."""
