"""MuJoCo's OpenGL backend, chosen before mujoco is first imported.

MuJoCo reads ``MUJOCO_GL`` once, at its first import; it defaults to GLFW (which needs a display)
and refuses to import at all for a value it does not know. The package therefore defaults the
variable to headless EGL, keeps a backend the user chose, and turns an unknown value into
"rendering unavailable" (physics still runs) instead of a crash at import.
"""

from __future__ import annotations

import os
import sys

VARIABLE = "MUJOCO_GL"
DEFAULT = "egl"
#: Values mujoco's gl_context accepts on every platform (its own list), and per platform.
ACCEPTED = ("", "enable", "enabled", "on", "true", "1", "glfw", "disable", "disabled", "off",
            "false", "0")
PLATFORM_BACKENDS = {"linux": ("glx", "egl", "osmesa"), "win32": ("wgl",), "darwin": ("cgl",)}

#: The user's MUJOCO_GL when mujoco would have refused it, else None.
rejected: str | None = None


def choose() -> str:
    """Default ``MUJOCO_GL`` to EGL; replace a value mujoco rejects by ``disable``."""
    global rejected
    value = os.environ.setdefault(VARIABLE, DEFAULT)
    accepted = ACCEPTED + PLATFORM_BACKENDS.get(sys.platform, ())
    if value.lower().strip() not in accepted:
        rejected = value
        os.environ[VARIABLE] = "disable"
    return os.environ[VARIABLE]
