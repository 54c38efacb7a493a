"""MASCOT: Multi-Agent Shape Control with Optimal Transport, validated in MuJoCo."""

__version__ = "0.2.0"
