"""Obstacles as the scenario states them (the optimiser, MuJoCo and the reports share them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Obstacle:
    """An axis-aligned obstacle. ``radius`` for cylinder/sphere, ``half_size`` (d,) for box."""

    kind: str
    centre: np.ndarray
    radius: float | None = None
    half_size: np.ndarray | None = None
    modelled: bool = True
