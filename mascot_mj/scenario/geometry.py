"""Signed distances between agent surfaces and obstacle surfaces (torch, differentiable)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from mascot_mj.scenario.obstacles import OBSTACLES, Obstacle


def signed_distance(points: torch.Tensor, obstacle: Obstacle) -> torch.Tensor:
    """Signed distance (...) from ``points`` (..., d) to the obstacle surface (negative inside),
    as its kind (:data:`~mascot_mj.scenario.obstacles.OBSTACLES`) defines it."""
    return OBSTACLES[obstacle.kind].signed_distance(points, obstacle)


def surface_distances(points: torch.Tensor, obstacles: Sequence[Obstacle],
                      radius: float) -> torch.Tensor:
    """Agent-surface to obstacle-surface distances, (..., K) for K obstacles."""
    return torch.stack([signed_distance(points, o) for o in obstacles], dim=-1) - radius


def surface_distances_np(points: np.ndarray, obstacles: Sequence[Obstacle],
                         radius: float) -> np.ndarray:
    """NumPy front end of :func:`surface_distances`."""
    return surface_distances(torch.from_numpy(np.asarray(points, dtype=float)), obstacles,
                             radius).numpy()
