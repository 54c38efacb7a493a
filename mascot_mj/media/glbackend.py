"""MuJoCo's OpenGL backend, chosen and probed before mujoco is first imported.

MuJoCo reads ``MUJOCO_GL`` once, at its first import; it defaults to GLFW (which needs a display),
refuses to import at all for a value it does not know, and crashes at import (an AttributeError
from PyOpenGL, not the ImportError it catches) when the backend's shared library is missing, as
``MUJOCO_GL=osmesa`` does without libOSMesa. The package therefore defaults an unset or empty
variable to headless EGL, keeps a backend the user chose, and first checks that the backend's
library loads (:mod:`ctypes`, the way PyOpenGL finds it). An unknown value, a library that does
not load or a conflicting ``PYOPENGL_PLATFORM`` becomes ``MUJOCO_GL=disable``: physics runs, and
rendering reports :data:`unavailable` (the cause and its fix) instead of a crash.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

VARIABLE = "MUJOCO_GL"
DEFAULT = "egl"
#: Values that turn mujoco's rendering off.
DISABLED = ("disable", "disabled", "off", "false", "0")
#: Values that select GLFW (mujoco's default backend on Linux), on every platform.
GLFW = ("enable", "enabled", "on", "true", "1", "glfw")
PLATFORM_BACKENDS = {"linux": ("glx", "egl", "osmesa"), "win32": ("wgl",), "darwin": ("cgl",)}
#: Shared library (ctypes name) that PyOpenGL loads for a backend, and the Debian/Ubuntu package
#: that provides it.
LIBRARIES = {"egl": ("EGL", "libegl1"), "osmesa": ("OSMesa", "libosmesa6")}
#: The PyOpenGL platform mujoco's module for a backend requires (it refuses another one).
PYOPENGL_PLATFORMS = {"egl": "egl", "osmesa": "osmesa"}

#: The user's ``MUJOCO_GL`` as it was before :func:`choose` (None: unset).
requested: str | None = None
#: Why rendering was disabled before mujoco's import, with the fix; None when it was not.
unavailable: str | None = None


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
    """Why mujoco could not import the (lower-case) ``backend``, with the fix; None if it can.

    Checks only what makes ``import mujoco`` fail or crash: an unknown value, a conflicting
    ``PYOPENGL_PLATFORM``, and the backend's shared library. Whether a context can then be
    created (a display for GLFW, a device for EGL) only creating one tells.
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


def choose() -> str:
    """Default an unset or empty ``MUJOCO_GL`` to EGL; disable a backend mujoco cannot import.

    Returns the value mujoco will see. Sets :data:`requested` and :data:`unavailable`.
    """
    global requested, unavailable
    requested = os.environ.get(VARIABLE)
    backend = (requested or "").lower().strip() or DEFAULT
    os.environ[VARIABLE] = backend if requested is None or not requested.strip() else requested
    unavailable = backend_problem(backend)
    if unavailable is not None:
        os.environ[VARIABLE] = "disable"
    return os.environ[VARIABLE]
