"""Scenario coordinates in MuJoCo's world: a planar scenario's plane sits just above the floor."""

from __future__ import annotations

import numpy as np

from mascot_mj.scenario import Scenario

AXES = "xyz"


def plane_height(scenario: Scenario) -> float:
    """World z of a planar scene's agents (the floor is at z = 0)."""
    return scenario.agents.radius


def to_world(scenario: Scenario, points: np.ndarray) -> np.ndarray:
    """Embed scenario coordinates (..., d) in world coordinates (..., 3)."""
    points = np.asarray(points, dtype=float)
    if scenario.dimension == 3:
        return points
    height = np.full((*points.shape[:-1], 1), plane_height(scenario))
    return np.concatenate([points, height], axis=-1)
