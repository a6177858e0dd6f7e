"""OpenGL for offscreen rendering, without a display: which backend, and a current context.

The backend is chosen when the first :class:`jugglelib.render.Renderer` is made: ``MUJOCO_GL`` (or
``PYOPENGL_PLATFORM``) when the user set it, else EGL when libEGL offers a device (a GPU, or Mesa's software
device), else OSMesa (Mesa's software rasteriser); with neither, :class:`GLUnavailableError` names the
Debian packages to install. The context is made here (with ``mujoco.egl`` or ``mujoco.osmesa``), not by
``mujoco.Renderer``, so the choice does not depend on whether ``mujoco`` was imported before ``MUJOCO_GL``
was set.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os

import mujoco

from jugglelib.render.errors import GLUnavailableError

GL_INSTALL_HINT = (
    "offscreen rendering needs EGL or OSMesa: on Debian or Ubuntu `apt-get install libegl1 libgl1-mesa-dri` "
    "(EGL) or `apt-get install libosmesa6` (OSMesa); to pick a backend yourself set MUJOCO_GL=egl, osmesa "
    "or glfw"
)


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
