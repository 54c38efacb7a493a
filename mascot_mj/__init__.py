"""MASCOT: Multi-Agent Shape Control with Optimal Transport, validated in MuJoCo."""

import os

# MuJoCo reads MUJOCO_GL once, at its first import, and defaults to GLFW (which needs a display).
# Headless EGL is the right default for offscreen video; a backend the user chose is kept.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
