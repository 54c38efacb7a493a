"""Soft show limits for the objective: separation, speed, acceleration and altitude penalties.

Each is a weighted rectangle-rule integral of a squared excess, ``dt sum_s sum (excess)^2``, that
starts ``safety.margin`` inside the limit, so a converged plan keeps a reserve that the checks of
:mod:`mascot_mj.show.safety` (on the plan and on the MuJoCo run) can count on. The separation term
costs only pairs closer than the cutoff, found on detached positions by a neighbour list
(:class:`~mascot_mj.plan.neighbours.NeighbourList`: one KD-tree over every instant, reused while
no agent has moved farther than its skin): O(S N log N) instead of O(S N^2).
"""

from __future__ import annotations

import numpy as np
import torch

from mascot_mj.plan.neighbours import NeighbourList
from mascot_mj.plan.transport.plans import squared_norms
from mascot_mj.scenario.schema import SCHEMA

#: Margin of the altitude term without a [safety] table: the schema's safety.margin default.
DEFAULT_MARGIN = SCHEMA["safety"]["margin"].default


def excess(values: torch.Tensor, bound: float) -> torch.Tensor:
    """``max(values - bound, 0)``, with zero gradient (never NaN) below the bound."""
    return torch.clamp(values - bound, min=0.0)


def norm_excess(vectors: torch.Tensor, bound: float) -> torch.Tensor:
    """``max(|v| - bound, 0)`` over the last axis, (..., k) -> (...), differentiable at v = 0."""
    squared = squared_norms(vectors)
    return squared.clamp(min=bound ** 2).sqrt() - bound


def norm(vectors: torch.Tensor) -> torch.Tensor:
    """``|v|`` over the last axis, (..., k) -> (...), with zero gradient (never NaN) at v = 0."""
    return squared_norms(vectors).clamp(min=torch.finfo(vectors.dtype).tiny).sqrt()


def pair_distances(positions: torch.Tensor, neighbours: NeighbourList, cutoff: float
                   ) -> tuple[np.ndarray, torch.Tensor]:
    """The pairs of positions (S, N, d) at most ``cutoff`` apart, (P, 3) rows ``(instant, i,
    j)`` from ``neighbours``, and their distances (P,), differentiable."""
    pairs = neighbours.pairs(positions.detach().cpu().numpy(), cutoff)
    index = torch.as_tensor(pairs, device=positions.device)
    gaps = positions[index[:, 0], index[:, 1]] - positions[index[:, 0], index[:, 2]]
    return pairs, torch.linalg.vector_norm(gaps, dim=-1)


def separation_penalty(positions: torch.Tensor, min_distance: float, *,
                       neighbours: NeighbourList) -> torch.Tensor:
    """``sum over close pairs (min_distance - |x_i - x_j|)^2`` for positions (S, N, d) -> ()."""
    _, distances = pair_distances(positions, neighbours, min_distance)
    return (excess(-distances, -min_distance) ** 2).sum()


def speed_penalty(velocities: torch.Tensor, safety, *, dimension: int) -> torch.Tensor:
    """Squared excess of velocities (S, N, d) over ``safety``'s horizontal (planar in 2D) and
    vertical speed bounds, each ``safety.margin`` inside, summed: a () tensor."""
    inside = 1.0 - safety.margin
    total = (norm_excess(velocities[..., :2], inside * safety.max_speed_xy) ** 2).sum()
    if dimension == 3:
        total = total + (excess(velocities[..., 2].abs(), inside * safety.max_speed_z) ** 2).sum()
    return total


def accel_penalty(controls: torch.Tensor, safety) -> torch.Tensor:
    """Squared excess of ``|u|`` for controls (S, N, d) over ``safety.max_accel`` less the
    margin."""
    return (norm_excess(controls, (1.0 - safety.margin) * safety.max_accel) ** 2).sum()


def altitude_penalty(positions: torch.Tensor, low: float | None, high: float | None, *,
                     margin: float) -> torch.Tensor:
    """Squared excursion of heights (positions (S, N, 3)) below ``low`` or above ``high``, each
    ``margin`` inside: a () tensor."""
    heights = positions[..., 2]
    total = heights.new_zeros(())
    if low is not None:
        total = total + (excess(-heights, -low * (1.0 + margin)) ** 2).sum()
    if high is not None:
        total = total + (excess(heights, high * (1.0 - margin)) ** 2).sum()
    return total
