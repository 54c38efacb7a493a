"""MuJoCo's OpenGL backend: chosen when rendering starts, probed before it is loaded.

MuJoCo reads ``MUJOCO_GL`` once, at its first import, and keeps the backend it picked then
(GLFW, which needs a display, when the variable is unset). Rendering here does not use that
choice: :func:`resolve` reads the user's ``MUJOCO_GL`` when a render starts (unset or empty:
headless EGL on Linux), :func:`backend_problem` says why that backend cannot work (an unknown
value, a conflicting ``PYOPENGL_PLATFORM``, a shared library that does not load) and
:func:`context_class` imports the backend's module itself, so the order in which mujoco and
this package were imported does not matter. Nothing here changes ``MUJOCO_GL``.

mujoco refuses to import at all for a value it does not know, and may crash at import (an
AttributeError from PyOpenGL, not the ImportError it catches) when the backend's library is
missing; :func:`import_mujoco`, which the physics package imports mujoco with, turns its
rendering off for that one import so that physics still runs.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import importlib
import os
import sys
from types import ModuleType

VARIABLE = "MUJOCO_GL"
#: Backend for an unset or empty ``MUJOCO_GL``, by platform (sys.platform); GLFW elsewhere.
DEFAULTS = {"linux": "egl", "darwin": "cgl"}
#: Values that turn mujoco's rendering off.
DISABLED = ("disable", "disabled", "off", "false", "0")
#: Values that select GLFW (mujoco's default backend on Linux), on every platform.
GLFW = ("enable", "enabled", "on", "true", "1", "glfw")
PLATFORM_BACKENDS = {"linux": ("glx", "egl", "osmesa"), "win32": ("wgl",), "darwin": ("cgl",)}
#: mujoco's module holding the GLContext of a backend; every other value uses mujoco.glfw, as
#: mujoco's own choice does (GLX and WGL contexts come from GLFW).
CONTEXT_MODULES = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "cgl": "mujoco.cgl"}
#: Shared library (ctypes name) that PyOpenGL loads for a backend, and the Debian/Ubuntu package
#: that provides it.
LIBRARIES = {"egl": ("EGL", "libegl1"), "osmesa": ("OSMesa", "libosmesa6")}
#: The PyOpenGL platform mujoco's module for a backend requires (it refuses another one).
PYOPENGL_PLATFORMS = {"egl": "egl", "osmesa": "osmesa"}


def resolve(value: str | None, *, platform: str = sys.platform) -> str:
    """The (lower-case) backend a ``MUJOCO_GL`` of ``value`` (None: unset) selects here.

    An unset or blank value selects :data:`DEFAULTS` (EGL on Linux: headless, and Mesa's
    software renderer where there is no GPU); any other value is honoured as it is.
    """
    return (value or "").lower().strip() or DEFAULTS.get(platform, "glfw")


def describe(value: str | None, *, platform: str = sys.platform) -> str:
    """``MUJOCO_GL`` as a message names it: its value, or that it is unset and what that means."""
    if value is None or not value.strip():
        shown = " unset" if value is None else f"={value!r}"
        return f"MUJOCO_GL{shown} (so {resolve(value, platform=platform)!r})"
    return f"MUJOCO_GL={value!r}"


def library_problem(name: str) -> str | None:
    """Why the shared library ``lib<name>`` cannot be loaded, or None when it loads."""
    found = ctypes.util.find_library(name)
    if found is None:
        return f"lib{name} is not installed (the dynamic linker does not find it)"
    try:
        ctypes.CDLL(found)
    except OSError as error:
        return f"lib{name} ({found}) does not load: {' '.join(str(error).split())}"
    return None


def backend_problem(backend: str, *, platform: str = sys.platform) -> str | None:
    """Why mujoco could not load the (lower-case) ``backend``, with the fix; None if it can.

    Checks only what makes importing the backend (or mujoco, for the value it reads) fail or
    crash: an unknown value, a conflicting ``PYOPENGL_PLATFORM``, and the backend's shared
    library. Whether a context can then be created (a display for GLFW, a device for EGL) only
    creating one tells.
    """
    known = ("", *DISABLED, *GLFW, *PLATFORM_BACKENDS.get(platform, ()))
    if backend not in known:
        return (f"{backend!r} is not a backend mujoco knows on {platform} (it accepts "
                f"{', '.join(PLATFORM_BACKENDS.get(platform, ()) + ('glfw', 'disable'))}); "
                "set MUJOCO_GL=egl")
    wanted = PYOPENGL_PLATFORMS.get(backend)
    platform_variable = os.environ.get("PYOPENGL_PLATFORM", "")
    if wanted and platform_variable and platform_variable.lower() != wanted:
        return (f"PYOPENGL_PLATFORM={platform_variable!r} conflicts with it (mujoco's {backend} "
                f"backend needs {wanted!r}); unset PYOPENGL_PLATFORM")
    if backend in LIBRARIES:
        name, package = LIBRARIES[backend]
        problem = library_problem(name)
        if problem:
            other = "MUJOCO_GL=osmesa (apt install libosmesa6)" if backend == "egl" else (
                "MUJOCO_GL=egl (apt install libegl1 libgl1-mesa-dri)")
            return f"{problem}; install it (apt install {package}) or set {other}"
    return None


def context_class(backend: str) -> type:
    """mujoco's GLContext class of the (lower-case, enabled) ``backend``, imported directly.

    Not ``mujoco.GLContext``: that is the backend ``MUJOCO_GL`` named when mujoco was first
    imported, whoever imported it. Importing ``mujoco.egl`` or ``mujoco.osmesa`` sets an unset
    ``PYOPENGL_PLATFORM`` to its platform, as PyOpenGL needs.

    Raises
    ------
    ImportError
        When the backend's Python package or library is missing (other errors, such as
        AttributeError, where PyOpenGL fails less cleanly).
    """
    return importlib.import_module(CONTEXT_MODULES.get(backend, "mujoco.glfw")).GLContext


def import_mujoco() -> ModuleType:
    """Import mujoco so that any ``MUJOCO_GL`` leaves physics working; return the module.

    A value that would make mujoco's import fail (:func:`backend_problem` of the value as mujoco
    reads it) is replaced by ``disable`` for the duration of that first import only, and put
    back before this returns: mujoco then loads no backend, which rendering never uses anyway
    (:func:`context_class`), and rendering reports the problem when it starts.
    """
    if "mujoco" in sys.modules:
        return sys.modules["mujoco"]
    value = os.environ.get(VARIABLE)
    if value is None or backend_problem(value.lower().strip()) is None:
        return importlib.import_module("mujoco")
    os.environ[VARIABLE] = "disable"
    try:
        return importlib.import_module("mujoco")
    finally:
        os.environ[VARIABLE] = value
