"""Signed distances between agent surfaces and obstacle surfaces (torch, differentiable)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from mascot_mj.scenario.obstacles import Obstacle


def signed_distance(points: torch.Tensor, obstacle: Obstacle) -> torch.Tensor:
    """Signed distance from ``points`` (..., d) to the obstacle surface (negative inside).

    A cylinder's axis is z, so in 3D its distance ignores z; in 2D cylinder and sphere agree.
    """
    centre = torch.as_tensor(obstacle.centre, dtype=points.dtype, device=points.device)
    offset = points - centre
    if obstacle.kind == "cylinder":
        return torch.linalg.vector_norm(offset[..., :2], dim=-1) - obstacle.radius
    if obstacle.kind == "sphere":
        return torch.linalg.vector_norm(offset, dim=-1) - obstacle.radius
    half = torch.as_tensor(obstacle.half_size, dtype=points.dtype, device=points.device)
    excess = offset.abs() - half
    outside = torch.linalg.vector_norm(excess.clamp(min=0), dim=-1)
    inside = excess.max(dim=-1).values.clamp(max=0)
    return outside + inside


def surface_distances(points: torch.Tensor, obstacles: Sequence[Obstacle],
                      radius: float) -> torch.Tensor:
    """Agent-surface to obstacle-surface distances, (..., K) for K obstacles."""
    return torch.stack([signed_distance(points, o) for o in obstacles], dim=-1) - radius


def surface_distances_np(points: np.ndarray, obstacles: Sequence[Obstacle],
                         radius: float) -> np.ndarray:
    """NumPy front end of :func:`surface_distances`."""
    return surface_distances(torch.from_numpy(np.asarray(points, dtype=float)), obstacles,
                             radius).numpy()
