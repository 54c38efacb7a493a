"""What the cost needs from a batch of transport plans, and the cost matrices they are solved on.

A plan pi (N, M) enters the transport cost only through its row masses ``r = pi 1``, the row
targets ``t = pi z`` and, by the column masses ``c = pi^T 1``, the constant ``sum_j c_j |z_j|^2``::

    <pi, C> = sum_i r_i |x_i|^2 + sum_j c_j |z_j|^2 - 2 sum_i x_i . t_i,   C_ij = |x_i - z_j|^2,

so a :class:`TransportPlan` stores those (..., N) and (..., N, d) arrays, never the (..., N, M)
plan, and autograd sees only (..., N, d) tensors (the envelope gradient with the plan held fixed).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

#: Largest cost-matrix chunk a solver builds at once (bytes); batches are split over steps.
CHUNK_BYTES = 32 * 2 ** 20


@dataclass(frozen=True)
class References:
    """A shape as the matching sees it: ``points`` (M, d) tensor, possibly centred and
    normalised; ``weights`` (M,); ``spread``, ``sum_j b_j |z_j|^2``.

    A batch of K shapes of M points each has ``points`` (K, M, d), ``weights`` (K, M) and
    ``spread`` (K,): problem k of a batch of positions (K, N, d) is matched to shape k.
    """

    points: torch.Tensor
    weights: np.ndarray
    centre: bool
    normalise: bool
    spread: float | np.ndarray

    @property
    def batched(self) -> bool:
        """Whether this is a batch of shapes, one per problem."""
        return self.points.ndim == 3

    @property
    def count(self) -> int:
        """Points per shape, M."""
        return self.weights.shape[-1]

    def part(self, problems: slice) -> References:
        """The shapes of a slice of the batch's problems (a single shape serves every one)."""
        if not self.batched:
            return self
        return References(self.points[problems], self.weights[problems], self.centre,
                          self.normalise, self.spread[problems])

    def check_batch(self, problems: int) -> None:
        """Refuse a batch of shapes that does not give each of ``problems`` problems one."""
        if self.batched and len(self.points) != problems:
            raise ValueError(f"{len(self.points)} stacked shapes for {problems} problems: "
                             "give one shape per problem")


@dataclass(frozen=True)
class TransportPlan:
    """Sufficient statistics of a batch of plans (leading shape ``...``).

    ``targets`` (..., N, d), ``pi z``; ``row_mass`` (..., N), ``pi 1``; ``spread`` (...),
    ``sum_j (pi^T 1)_j |z_j|^2``; ``offset`` (...) is added to the cost (the entropy part of an
    entropic value, zero for exact plans); ``assigned`` (..., N) is the reference carrying the
    largest share of each agent; ``value`` (...) the solver's transport value at the positions it
    was solved for; ``bound`` (...) an upper bound on ``|value - EMD|`` (zero for exact plans).
    """

    targets: torch.Tensor
    row_mass: torch.Tensor
    spread: torch.Tensor
    offset: torch.Tensor
    assigned: np.ndarray
    value: np.ndarray
    bound: np.ndarray

    def cost(self, positions: torch.Tensor) -> torch.Tensor:
        """Differentiable transport cost of positions (..., N, d) under the fixed plans: (...).

        ``sum_i r_i |x_i - c_i|^2 + (spread - sum_i r_i |c_i|^2) + offset`` with the barycentres
        ``c_i = t_i / r_i``: positions are subtracted before they are squared, so a cost near
        zero far from the origin keeps its digits. The expanded ``sum_i r_i |x_i|^2 - 2 x.t +
        spread`` loses them to cancellation (1e-8 of J on a show 100 m wide), which is noise the
        line search of a nearly converged solve cannot see through. The bracket is the plan's
        spread about the barycentres: it does not depend on the positions (zero for an
        assignment)."""
        mass = self.row_mass
        centres = self.targets / mass.unsqueeze(-1)
        within = self.spread - (squared_norms(self.targets) / mass).sum(dim=-1)
        return (mass * squared_norms(positions - centres)).sum(dim=-1) + within + self.offset

    @staticmethod
    def concatenate(parts: list[TransportPlan], batch: tuple[int, ...]) -> TransportPlan:
        """Join plans solved on consecutive chunks of a flattened batch; reshape to ``batch``."""
        def join(name):
            values = [getattr(part, name) for part in parts]
            joined = values[0] if len(values) == 1 else (
                torch.cat(values) if isinstance(values[0], torch.Tensor)
                else np.concatenate(values))
            return joined.reshape((*batch, *joined.shape[1:]))
        return TransportPlan(**{name: join(name) for name in (
            "targets", "row_mass", "spread", "offset", "assigned", "value", "bound")})


def squared_norms(vectors: torch.Tensor) -> torch.Tensor:
    """``|v|^2`` over the last axis, (..., d) -> (...), as the same sum ``.sum(dim=-1)`` gives.

    A product with a vector of ones: torch's reduction over a last axis of two or three
    entries is slower than the matrix-vector product, whose dot product of the squares adds
    them in the same order (``benchmarks/bench_optimiser.py`` times both)."""
    return (vectors * vectors) @ vectors.new_ones(vectors.shape[-1])


def squared_distances(points: torch.Tensor, references: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean cost matrices: (..., N, d), (..., M, d) -> (..., N, M).

    Expanded as ``|p|^2 + |r|^2 - 2 p.r`` so that no (..., N, M, d) temporary is built; clamped
    at zero against the expansion's rounding. The steps after the first two (..., N, M) arrays
    work in place, with the rounding of ``(|p|^2 + |r|^2) - 2 p.r``: assignments of symmetric
    shapes have near-ties, and a cost matrix that differs in its last digit can send a solve
    to another local optimum.
    """
    cross = points @ references.transpose(-1, -2)
    norms = squared_norms(points).unsqueeze(-1) + squared_norms(references).unsqueeze(-2)
    return norms.sub_(cross.mul_(2)).clamp_(min=0)


def chunks(batch: int, rows: int, columns: int, *, budget: int = CHUNK_BYTES
           ) -> Iterator[slice]:
    """Slices of a batch of ``batch`` (rows, columns) float64 matrices, each within ``budget``."""
    step = max(1, budget // (8 * rows * columns))
    for start in range(0, batch, step):
        yield slice(start, min(start + step, batch))


def dense_plan(plans: np.ndarray | torch.Tensor, references: References, *,
               value: np.ndarray, bound: np.ndarray | None = None,
               offset: torch.Tensor | None = None) -> TransportPlan:
    """Statistics of dense plans (B, N, M) (numpy or torch) against ``references`` (one shape
    or B stacked)."""
    points = references.points
    plans = torch.as_tensor(plans, dtype=points.dtype, device=points.device)
    columns = plans.sum(dim=-2)
    norms = squared_norms(points)
    # One shape: a matrix-vector product, whose rounding the batched sum would not reproduce.
    spread = (columns * norms).sum(dim=-1) if references.batched else columns @ norms
    return TransportPlan(
        targets=plans @ points, row_mass=plans.sum(dim=-1), spread=spread,
        offset=torch.zeros_like(spread) if offset is None else offset,
        assigned=plans.argmax(dim=-1).cpu().numpy(), value=np.asarray(value, dtype=float),
        bound=np.zeros(len(plans)) if bound is None else np.asarray(bound, dtype=float))


def assignment_plan(columns: torch.Tensor, references: References, *, value: np.ndarray
                    ) -> TransportPlan:
    """Statistics of assignments: agent i -> reference ``columns[b, i]``, mass 1/N each, of
    problem b against ``references`` (one shape or B stacked)."""
    points = references.points.expand(len(columns), *references.points.shape[-2:])
    count = columns.shape[-1]
    row_mass = torch.full(columns.shape, 1.0 / count, dtype=points.dtype, device=points.device)
    return TransportPlan(
        targets=torch.take_along_dim(points, columns[..., None], dim=-2) / count,
        row_mass=row_mass,
        spread=torch.as_tensor(references.spread, dtype=points.dtype, device=points.device
                               ).expand(columns.shape[:-1]),
        offset=torch.zeros(columns.shape[:-1], dtype=points.dtype, device=points.device),
        assigned=columns.cpu().numpy(), value=np.asarray(value, dtype=float),
        bound=np.zeros(len(columns)))
