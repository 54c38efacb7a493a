"""Figures of merit of a trajectory, shared by the plan, replay and tracking reports.

Every function takes positions in the plan's layout, (T, N, d), and returns plain Python values
so reports serialise to JSON as they are.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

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

    Independent of any transport plan: it says what the agents physically did. A KD-tree query
    (``scipy.spatial.cKDTree``): O(N log M) time and O(N + M) memory, where the (N, M, d)
    differences of a 10 000-drone show would take gigabytes.
    """
    _, nearest = cKDTree(shape.points).query(final_positions)
    return (np.bincount(nearest, minlength=len(shape.points)) / len(final_positions)).tolist()


#: Numbers per temporary array (chunks of instants are sized to it): 16 MB of float64.
CHUNK_ELEMENTS = 1 << 21
#: Instants per block of the KD-tree search, and the candidate pairs per agent above which a
#: block is split in two (its agents moved too far for the first instant's neighbours to tell).
BLOCK_INSTANTS = 16
CANDIDATES_PER_AGENT = 8


def _time_chunks(positions: np.ndarray, per_instant: int):
    """Consecutive slices of ``positions`` (T, ...) of at most CHUNK_ELEMENTS numbers."""
    step = max(1, CHUNK_ELEMENTS // max(per_instant, 1))
    return (positions[start:start + step] for start in range(0, len(positions), step))


def _largest_norm(vectors: np.ndarray) -> float:
    return float(np.sqrt(np.einsum("...d,...d->...", vectors, vectors).max()))


def _block_min_distance(block: np.ndarray) -> float:
    """Smallest centre distance over a block (B, N, d) of nearby instants.

    At every instant of the block each agent is within ``drift`` of where it was at the first,
    so a pair farther apart than ``nearest + 2 drift`` there can never come closer than
    ``nearest`` (the first instant's smallest distance, an upper bound of the block's): only the
    pairs within that cutoff are measured at every instant. With ``drift <= nearest`` the cutoff
    is at most 3 ``nearest``, and points at least ``nearest`` apart have at most 7^d - 1
    neighbours that close, so the candidates are O(N); otherwise they are counted first (no
    pair list is built) and a block with more than :data:`CANDIDATES_PER_AGENT` per agent is
    split in two.
    """
    first = block[0]
    tree = cKDTree(first)
    nearest = float(tree.query(first, k=2)[0][:, 1].min())
    if nearest == 0.0:
        return 0.0
    drift = _largest_norm(block - first)
    cutoff = (nearest + 2.0 * drift) * (1.0 + 1e-9)
    # count_neighbors counts ordered pairs and each point with itself.
    if drift > nearest and len(block) > 1 and tree.count_neighbors(tree, cutoff) > (
            2 * CANDIDATES_PER_AGENT + 1) * len(first):
        half = len(block) // 2
        return min(_block_min_distance(block[:half]), _block_min_distance(block[half:]))
    pairs = tree.query_pairs(cutoff, output_type="ndarray")
    differences = block[:, pairs[:, 0]] - block[:, pairs[:, 1]]
    return float(np.sqrt(np.einsum("tpd,tpd->tp", differences, differences).min()))


def min_centre_distance(positions: np.ndarray) -> float:
    """Smallest distance between two agents' centres over every instant, (T, N, d) -> m.

    Exact. A KD-tree per block of :data:`BLOCK_INSTANTS` instants finds the only pairs that can
    be closest, so the cost is O(N log N) per block plus O(candidate pairs) per instant, never
    the O(N^2) of all pairs: cheap enough to run at every simulator substep.

    Raises
    ------
    ValueError
        If ``positions`` is not (T, N, d) with T >= 1 and N >= 2.
    """
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 3 or len(positions) == 0 or positions.shape[1] < 2:
        raise ValueError(f"positions must have shape (T, N, d) with T >= 1 and N >= 2, got "
                         f"{positions.shape}")
    return min(_block_min_distance(positions[start:start + BLOCK_INSTANTS])
               for start in range(0, len(positions), BLOCK_INSTANTS))


def min_separation(positions: np.ndarray, radius: float) -> float | None:
    """Smallest centre distance minus twice the radius over time and pairs, (T, N, d) -> m.

    None for a single agent. See :func:`min_centre_distance`.
    """
    if positions.shape[1] < 2:
        return None
    return min_centre_distance(positions) - 2.0 * radius


def obstacle_clearance(positions: np.ndarray, obstacles: tuple[Obstacle, ...],
                       radius: float) -> float | None:
    """Smallest surface-to-surface gap to any obstacle, (T, N, d) -> m; None without obstacles.

    Computed over chunks of instants, so memory stays bounded for long (substep) trajectories.
    """
    if not obstacles:
        return None
    per_instant = positions.shape[1] * len(obstacles) * positions.shape[2]
    return min(float(surface_distances_np(chunk, obstacles, radius).min())
               for chunk in _time_chunks(positions, per_instant))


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


def tilt_angles(orientations: np.ndarray) -> np.ndarray:
    """Tilt (..., N), rad: the angle between each body's z axis and the world's, from unit
    quaternions (..., N, 4), w x y z, body to world.

    The world z component of the rotated body z is ``1 - 2 (x^2 + y^2)``."""
    q = np.asarray(orientations, dtype=float)
    return np.arccos(np.clip(1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2), -1.0, 1.0))


def tracking_errors(positions: np.ndarray, plan_positions: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per agent, the RMS and the largest distance from the plan over the T instants of
    positions and plan positions (T, N, d): two (N,) arrays, m."""
    distances = np.linalg.norm(np.asarray(positions) - np.asarray(plan_positions), axis=-1)
    return np.sqrt(np.mean(distances ** 2, axis=0)), distances.max(axis=0)


def _worst(values: np.ndarray) -> tuple[float, int]:
    """The largest of per-agent ``values`` (N,) and the first agent that has it."""
    agent = int(np.argmax(values))
    return float(values[agent]), agent


def vehicle_figures(positions: np.ndarray, plan_positions: np.ndarray, *, max_tilt: np.ndarray,
                    saturated_fraction: np.ndarray, impact_speeds: np.ndarray,
                    crash_times: dict[int, float], crash_speed: float) -> dict:
    """The per-agent vehicle figures of a physics run, each summarised by its largest value
    over the agents and the agent that has it.

    Parameters
    ----------
    positions, plan_positions : np.ndarray
        The run and the plan it followed, (T, N, d), at the control instants.
    max_tilt : np.ndarray
        (N,) largest tilt of each agent, rad.
    saturated_fraction : np.ndarray
        (N,) share of simulator steps each agent had an actuator at its bound.
    impact_speeds : np.ndarray
        (N,) largest downward speed of each agent at a floor contact, m/s (0: none).
    crash_times : dict
        agent -> time of its first floor contact faster than ``crash_speed``, s.
    crash_speed : float
        m/s.

    Returns
    -------
    dict
        ``tracking_error_rms`` and ``tracking_error_max`` (m), ``max_tilt_deg``,
        ``saturated_fraction`` and ``impact_speed`` (m/s), each with an ``..._agent`` key
        (the worst agent); ``crash_speed``, ``crashes``,
        ``crashed_agents``, ``first_crash_time`` (s, None without crashes); and ``per_agent``,
        the five figures as lists over the agents.
    """
    rms, largest = tracking_errors(positions, plan_positions)
    per_agent = {"tracking_error_rms": rms, "tracking_error_max": largest,
                 "max_tilt_deg": np.degrees(max_tilt), "saturated_fraction": saturated_fraction,
                 "impact_speed": np.asarray(impact_speeds, dtype=float)}
    figures = {}
    for name, values in per_agent.items():
        figures[name], figures[f"{name}_agent"] = _worst(values)
    return {
        **figures,
        "crash_speed": crash_speed,
        "crashes": len(crash_times),
        "crashed_agents": sorted(crash_times),
        "first_crash_time": min(crash_times.values()) if crash_times else None,
        "per_agent": {name: values.tolist()
                      for name, values in per_agent.items()},
    }
