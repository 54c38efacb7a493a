"""MASCOT: Multi-Agent Shape Control with Optimal Transport, validated in MuJoCo."""

from mascot_mj.media import glbackend

glbackend.choose()  # before anything imports mujoco

__version__ = "0.1.0"
