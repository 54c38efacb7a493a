"""Exact optimal-transport plans solved from scratch, and the closed form for two references.

Equal sizes with uniform weights are assignment problems, solved in one batch by lapx's native
Jonker-Volgenant solver (:func:`solve_assignments`); every other case goes to POT's network
simplex (``ot.emd``). Never POT's batched proximal solver, whose plans come out near-uniform
(PythonOT/POT#842).

Two agents matched to two points of equal weight:

>>> import numpy as np
>>> costs = np.array([[[0.0, 1.0], [1.0, 0.0]]])
>>> exact_plans(costs, np.full(2, 0.5), np.full(2, 0.5))
array([[[0.5, 0. ],
        [0. , 0.5]]])
"""

from __future__ import annotations

import lap
import numpy as np
import torch

EMD_MAX_ITERATIONS = 1_000_000
#: ``ot.emd`` options for the loader-checked weights of a plan: POT's marginal check repeats
#: the loader's, and centring the duals is only a constant shift, which neither a warm start
#: (``potentials_init``) nor the certificate depends on. Most of a small solve's time is these
#: steps (``benchmarks/bench_keyframes.py`` times shows of many small solves).
EMD_UNCHECKED = {"check_marginals": False, "center_dual": False}


def is_assignment(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether weights ``a`` (N,) and ``b`` (M,) make OT an assignment problem; for a batch of
    target weights ``b`` (..., M), whether every one does."""
    b = np.asarray(b)
    return (len(a) == b.shape[-1] and bool(np.all(a == a[0]))
            and bool(np.all(b == b[..., :1])))


#: From this many agents an assignment goes to POT's network simplex rather than lapx: the
#: Jonker-Volgenant augmenting paths degrade on the near-ties of geometric costs (a take-off
#: grid to a text), and below it lapx's native batch is the faster.
SIMPLEX_ASSIGNMENT_AGENTS = 500


def solve_assignments(costs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Optimal assignments of a batch of square cost matrices, by ``lap.lapjvr_batch``.

    The batch runs in native threads, as many as ``torch.get_num_threads()`` (the sweep's
    workers set it to one, so they do not oversubscribe the cores). lapx's results are undefined
    for NaN costs, so a problem with a non-finite cost is not solved: its total is NaN (the
    optimiser stops on a non-finite cost) and its assignment the identity.

    Parameters
    ----------
    costs : np.ndarray
        Cost matrices, shape (B, N, N).

    Returns
    -------
    columns : np.ndarray
        Shape (B, N), int64: agent i goes to reference ``columns[b, i]``.
    totals : np.ndarray
        Shape (B,): the summed matched costs, NaN where ``costs[b]`` is not finite.
    """
    costs = np.ascontiguousarray(costs, dtype=np.float64)
    if costs.ndim != 3 or costs.shape[1] != costs.shape[2]:
        raise ValueError(f"costs must have shape (B, N, N), got {costs.shape}")
    batch, count = costs.shape[:2]
    columns = np.tile(np.arange(count), (batch, 1))
    totals = np.full(batch, np.nan)
    finite = np.flatnonzero(np.isfinite(costs).all(axis=(-2, -1)))
    if len(finite):
        solvable = costs if len(finite) == batch else costs[finite]
        totals[finite], rows, solved = lap.lapjvr_batch(
            solvable, n_threads=torch.get_num_threads(), return_cost=True)
        columns[finite[:, None], np.stack(rows)] = np.stack(solved)
    return columns, totals


def exact_plans(costs: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact EMD plans for every cost matrix in the batch, each solved from scratch.

    Parameters
    ----------
    costs : np.ndarray
        Cost matrices, shape (..., N, M).
    a, b : np.ndarray
        Source weights (N,) and target weights (M,) or, one set per problem, (..., M), each
        summing to one.

    Returns
    -------
    np.ndarray
        Plans of shape (..., N, M): rows sum to ``a``, columns to ``b``; an assignment of fewer
        than :data:`SIMPLEX_ASSIGNMENT_AGENTS` agents with a non-finite cost is NaN (see
        :func:`solve_assignments`).
    """
    costs = np.asarray(costs, dtype=np.float64)
    flat = costs.reshape(-1, *costs.shape[-2:])
    plans = np.zeros_like(flat)
    if is_assignment(a, b) and len(a) < SIMPLEX_ASSIGNMENT_AGENTS:
        columns, totals = solve_assignments(flat)
        plans[np.arange(len(flat))[:, None], np.arange(len(a)), columns] = a[0]
        plans[np.isnan(totals)] = np.nan
    else:
        import ot  # lazily: POT's import (scipy.stats, its backends) is slow
        targets = np.broadcast_to(b, (*costs.shape[:-2], b.shape[-1])).reshape(len(flat), -1)
        for index, cost in enumerate(flat):
            plans[index] = ot.emd(a, targets[index], cost, numItermax=EMD_MAX_ITERATIONS,
                                  **EMD_UNCHECKED)
    return plans.reshape(costs.shape)


def two_point_plans(costs: torch.Tensor, a: torch.Tensor, b: np.ndarray) -> torch.Tensor:
    """Exact plans to two references by sorting, batched: (B, N, 2) costs -> (B, N, 2) plans;
    target weights ``b`` (2,) or, one pair per problem, (B, 2).

    With M = 2 the plan is fixed by the mass m_i <= a_i each agent sends to reference 0, and
    <pi, C> = sum_i m_i (C_i0 - C_i1) + const under sum_i m_i = b_0: a fractional knapsack, whose
    optimum fills reference 0 with the agents of smallest cost difference first. O(N log N) per
    step instead of a network simplex; ties leave the cost unchanged.
    """
    difference = costs[..., 0] - costs[..., 1]
    order = torch.argsort(difference, dim=-1, stable=True)
    mass = a.expand_as(difference).gather(-1, order)
    before = torch.cumsum(mass, dim=-1) - mass
    first_target = torch.as_tensor(b[..., :1], dtype=costs.dtype, device=costs.device)
    first_sorted = torch.minimum((first_target - before).clamp(min=0), mass)
    first = torch.empty_like(first_sorted).scatter_(-1, order, first_sorted)
    return torch.stack([first, a - first], dim=-1)
