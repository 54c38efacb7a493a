"""Figures of merit against plain reference computations."""

from __future__ import annotations

import numpy as np
import pytest

from mascot_mj import metrics
from mascot_mj.scenario import Shape


@pytest.mark.parametrize("dimension", [2, 3])
def test_split_fractions_are_the_brute_force_nearest_points(dimension):
    """The KD-tree query gives each agent the reference point an all-pairs argmin gives."""
    rng = np.random.default_rng(dimension)
    points = rng.normal(size=(37, dimension))
    shape = Shape(points=points, weights=np.full(37, 1 / 37))
    final = rng.normal(scale=1.5, size=(400, dimension))
    nearest = np.argmin(((final[:, None] - points[None]) ** 2).sum(axis=-1), axis=1)
    expected = np.bincount(nearest, minlength=37) / 400
    assert metrics.split_fractions(final, shape) == expected.tolist()
