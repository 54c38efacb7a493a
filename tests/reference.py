"""Independent references for optimiser tests, written from the equations, not from the package."""

from __future__ import annotations

import numpy as np
import ot


def terminal_only_optimum(*, start: np.ndarray, targets: np.ndarray, weights: np.ndarray,
                          duration: float, steps: int, substeps: int, shape_weight: float,
                          velocity_weight: float, effort_weight: float) -> float:
    """Exact optimum of terminal shape + terminal velocity + effort, from rest.

    For agent i assigned to target z, each axis is the least-squares problem
    ``A (g.u - r)^2 + B (dt 1.u)^2 + E |u|^2`` with ``r = z - x0``, whose optimum is ``q r^2``
    with ``q = A (1 - A g^T M^-1 g)`` and ``M = A g g^T + B dt^2 1 1^T + E I``. The total is then
    ``N q EMD(start, targets)`` under squared Euclidean cost, valid when the optimal plan sends
    each agent to a single target (N b_j integral).
    """
    count = len(start)
    dt = duration / steps
    h = dt / substeps
    gain = h * h * substeps * (substeps + 1) / 2
    g = gain + dt * dt * (steps - 1 - np.arange(steps))
    a = shape_weight / count
    b = velocity_weight / (2 * count)
    e = effort_weight * dt / 2
    ones = np.ones(steps)
    m = a * np.outer(g, g) + b * dt * dt * np.outer(ones, ones) + e * np.eye(steps)
    q = a * (1 - a * g @ np.linalg.solve(m, g))
    emd = ot.emd2(np.full(count, 1 / count), weights, ot.dist(start, targets))
    return count * q * emd


def semi_implicit_loop(x0: np.ndarray, v0: np.ndarray, controls: np.ndarray, *, dt: float,
                       substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's Euler step written out: v += h u, then x += h v, k substeps per control."""
    h = dt / substeps
    x, v = x0.copy(), v0.copy()
    xs, vs = [x.copy()], [v.copy()]
    for u in controls:
        for _ in range(substeps):
            v = v + h * u
            x = x + h * v
        xs.append(x.copy())
        vs.append(v.copy())
    return np.array(xs), np.array(vs)
