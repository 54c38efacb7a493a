"""Figures of merit of a trajectory, shared by the plan, replay and tracking reports.

Every function takes positions in the plan's layout, (T, N, d), and returns plain Python values
so reports serialise to JSON as they are.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.distance import pdist

from mascot_mj.plan.costs import Problem
from mascot_mj.scenario import Obstacle, Scenario, Shape
from mascot_mj.scenario.geometry import surface_distances_np


def terminal_shape_emd(scenario: Scenario, final_positions: np.ndarray) -> float:
    """Unweighted EMD of final positions (N, d) to the terminal shape, as the plan measures it
    (mean-centred with ``placement = "mean"``), m^2."""
    problem = Problem(scenario, device="cpu", dtype=torch.float64)
    with torch.no_grad():
        return problem.terminal_match(problem.tensor(final_positions)).cost.item()


def terminal_mean_error(final_positions: np.ndarray, target: np.ndarray) -> float:
    """Distance of the agents' mean (N, d) -> (d,) from its target, m."""
    return float(np.linalg.norm(final_positions.mean(axis=0) - target))


def split_fractions(final_positions: np.ndarray, shape: Shape) -> list[float]:
    """Fraction of agents whose final position (N, d) is nearest to each reference point.

    Independent of any transport plan: it says what the agents physically did.
    """
    distances = ((final_positions[:, None] - shape.points[None]) ** 2).sum(axis=-1)
    nearest = np.argmin(distances, axis=1)
    return (np.bincount(nearest, minlength=len(shape.points)) / len(final_positions)).tolist()


def min_separation(positions: np.ndarray, radius: float) -> float | None:
    """Smallest centre distance minus twice the radius over time and pairs, (T, N, d) -> m.

    None for a single agent.
    """
    if positions.shape[1] < 2:
        return None
    # One instant at a time: all pairs at all instants at once is O(T N^2) memory.
    return float(min(pdist(instant).min() for instant in positions) - 2.0 * radius)


def obstacle_clearance(positions: np.ndarray, obstacles: tuple[Obstacle, ...],
                       radius: float) -> float | None:
    """Smallest surface-to-surface gap to any obstacle, (T, N, d) -> m; None without obstacles."""
    if not obstacles:
        return None
    return float(surface_distances_np(positions, obstacles, radius).min())


def role_switches(assignment: np.ndarray) -> int:
    """How often an agent's assigned reference point changes, (T, N) -> count."""
    return int((assignment[1:] != assignment[:-1]).sum())


def final_speed(velocities: np.ndarray) -> float:
    """Largest final speed, (T, N, d) -> m/s."""
    return float(np.linalg.norm(velocities[-1], axis=-1).max())


def outcome(scenario: Scenario, positions: np.ndarray, *,
            obstacles: tuple[Obstacle, ...] | None = None) -> dict:
    """The figures every stage reports about a trajectory (T, N, d).

    ``terminal_shape_emd`` (m^2, as the plan measures it), ``split_fractions`` (against the
    shape placed where the agents must end), ``terminal_weights``, ``min_separation`` (m),
    ``obstacle_clearance`` (m, over ``obstacles``, default all of the scenario's) and, with
    ``placement = "mean"``, ``terminal_mean_error`` (m).
    """
    final = positions[-1]
    radius = scenario.agents.radius
    figures = {
        "terminal_shape_emd": terminal_shape_emd(scenario, final),
        "split_fractions": split_fractions(final, scenario.terminal.placed_shape),
        "terminal_weights": scenario.terminal.shape.weights.tolist(),
        "min_separation": min_separation(positions, radius),
        "obstacle_clearance": obstacle_clearance(
            positions, scenario.obstacles if obstacles is None else obstacles, radius),
    }
    if scenario.terminal.placement == "mean":
        figures["terminal_mean_error"] = terminal_mean_error(final, scenario.terminal.mean_target)
    return figures
