"""Reference shapes and start layouts as point sets of shape (M, d).

Planar shapes (circle-in-circle, Flying V, grid, ring) lie in the plane through their centre
parallel to x-y, so the same parameters describe a 2D shape and a 3D one.

Examples
--------
>>> import numpy as np
>>> ring(centre=np.zeros(2), radius=1.0, count=4).round(6)
array([[ 1.,  0.],
       [ 0.,  1.],
       [-1.,  0.],
       [-0., -1.]])
"""

from __future__ import annotations

import numpy as np


def _planar(offsets_xy: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Embed (M, 2) offsets in the x-y plane through ``centre`` (d,)."""
    points = np.zeros((len(offsets_xy), centre.shape[0]))
    points[:, :2] = offsets_xy
    return points + centre


def ring(*, centre: np.ndarray, radius: float, count: int, phase: float = 0.0) -> np.ndarray:
    """``count`` evenly spaced points on a circle of ``radius`` around ``centre`` (d,)."""
    angles = phase + 2 * np.pi * np.arange(count) / count
    return _planar(radius * np.stack([np.cos(angles), np.sin(angles)], axis=1), centre)


def circle_in_circle(*, centre: np.ndarray, inner_radius: float, outer_radius: float,
                     inner_count: int, outer_count: int) -> np.ndarray:
    """Two concentric rings: (inner_count + outer_count, d)."""
    return np.concatenate([
        ring(centre=centre, radius=inner_radius, count=inner_count),
        ring(centre=centre, radius=outer_radius, count=outer_count, phase=np.pi / outer_count),
    ])


def flying_v(*, tip: np.ndarray, count: int, spacing: float, half_angle: float,
             heading: np.ndarray | None) -> np.ndarray:
    """A V of ``count`` points led by ``tip``, arms trailing at ``half_angle`` degrees.

    Points alternate between the two arms: tip, left 1, right 1, left 2, ...
    """
    d = tip.shape[0]
    forward = np.eye(d)[0] if heading is None else np.asarray(heading, dtype=float)
    forward = forward / np.linalg.norm(forward)
    side = np.zeros(d)
    side[:2] = [-forward[1], forward[0]]
    side /= np.linalg.norm(side)
    angle = np.deg2rad(half_angle)
    points = [tip]
    for index in range(1, count):
        rank = (index + 1) // 2
        sign = 1.0 if index % 2 else -1.0
        arm = np.cos(angle) * forward - sign * np.sin(angle) * side
        points.append(tip - rank * spacing * arm)
    return np.array(points)


def line(*, start: np.ndarray, end: np.ndarray, count: int) -> np.ndarray:
    """``count`` evenly spaced points from ``start`` to ``end`` inclusive."""
    return start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)


def grid(*, centre: np.ndarray, rows: int, cols: int, spacing: float) -> np.ndarray:
    """A rows x cols lattice (rows along y, cols along x), row-major from the lower left."""
    ys, xs = np.meshgrid((np.arange(rows) - (rows - 1) / 2) * spacing,
                         (np.arange(cols) - (cols - 1) / 2) * spacing, indexing="ij")
    return _planar(np.stack([xs.ravel(), ys.ravel()], axis=1), centre)


def random_box(*, low: np.ndarray, high: np.ndarray, count: int, min_distance: float,
               rng: np.random.Generator, attempts: int = 200_000) -> np.ndarray | None:
    """Uniform points in the box [low, high] at least ``min_distance`` apart (rejection sampling).

    Returns None when ``attempts`` draws could not place ``count`` points.
    """
    points = np.empty((count, len(low)))
    placed = 0
    for _ in range(attempts):
        candidate = rng.uniform(low, high)
        if not placed or np.linalg.norm(points[:placed] - candidate, axis=1).min() >= min_distance:
            points[placed] = candidate
            placed += 1
            if placed == count:
                return points
    return None
