"""Exact plans that reuse the previous evaluation's work.

Between two evaluations of an optimiser only a few of the S + 1 plans change, so the engine
keeps, per cache key (``"terminal"``, ``"running"``, a keyframe ...), the previous plans and
their LP duals, and per problem in the batch:

- **Assignments** (N = M, uniform weights), with ``certify_assignments`` (off by default:
  slower than solving afresh, see :class:`ExactTransport`): the previous permutation sigma is
  *certified* optimal for the new costs by duals. With u_i = C_i,sigma(i) - v_sigma(i) (tight on
  the plan) the column duals are repaired by Bellman-Ford passes v_j <- min_i (C_ij - u_i) on the
  residual graph, warm-started from the previous duals; when a pass moves no v_j by more than the
  tolerance tol, every reduced cost C_ij - u_i - v_j is >= -tol and the plan is optimal to within
  tol (for any plan pi', <pi', C> >= sum_i a_i u_i + sum_j b_j v_j - tol = <pi, C> - tol).
  Problems not certified within ``repair_passes`` (a plan that really changed, a negative cycle)
  are re-solved by the network simplex warm-started from the repaired duals
  (``ot.emd(..., potentials_init=...)``), which returns fresh duals. Without it, assignments
  below :data:`WARM_ASSIGNMENT_AGENTS` agents are solved afresh, all steps in one native batch
  by lapx (:func:`~mascot_mj.plan.transport.exact.solve_assignments`), and larger ones as the
  other weights are.
- **Two references** (M = 2): the closed form by sorting
  (:func:`~mascot_mj.plan.transport.exact.two_point_plans`).
- **Any other weights** (and large assignments): the network simplex, warm-started from the
  previous duals.

Costs are built and certified on the positions' device, in chunks of steps of bounded memory;
only the problems being re-solved go to the CPU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mascot_mj.plan.transport.exact import (
    EMD_MAX_ITERATIONS,
    EMD_UNCHECKED,
    SIMPLEX_ASSIGNMENT_AGENTS,
    exact_plans,
    is_assignment,
    solve_assignments,
    two_point_plans,
)
from mascot_mj.plan.transport.plans import (
    CHUNK_BYTES,
    References,
    TransportPlan,
    assignment_plan,
    chunks,
    dense_plan,
    squared_distances,
)

#: From this many agents an assignment is re-solved by the network simplex warm-started from the
#: previous evaluation's duals instead of lapx's batch from scratch, where a fresh solve moves
#: to the simplex too (:data:`~mascot_mj.plan.transport.exact.SIMPLEX_ASSIGNMENT_AGENTS`;
#: ``benchmarks/bench_scale.py`` times both, interleaved, along the same controls).
WARM_ASSIGNMENT_AGENTS = SIMPLEX_ASSIGNMENT_AGENTS
#: Certificate tolerance relative to the largest cost of a problem: the certified plan's cost is
#: within this of the optimum (far below the 1e-12 the solvers themselves agree to).
RELATIVE_TOLERANCE = 1e-13


@dataclass
class _Duals:
    """What a cache key carries between calls: per-problem plans and duals."""

    columns: torch.Tensor | None = None       # (B, N) assignment
    row_duals: np.ndarray | None = None       # (B, N) general weights
    column_duals: torch.Tensor | np.ndarray | None = None  # (B, M)


@dataclass
class EngineStatistics:
    """Counts of how the plans of an engine were obtained (for benchmarks and tests)."""

    certified: int = 0
    resolved: int = 0
    closed_form: int = 0


class ExactTransport:
    """Exact EMD plans for batches of positions, reusing work across calls.

    Parameters
    ----------
    reuse : bool
        False solves every problem from scratch on every call (lapx's batch or ``ot.emd``).
    certify_assignments : bool
        Carry assignments (N = M, uniform weights) and certify them instead of solving each
        afresh. Off by default: assignment duals are degenerate (a tight spanning tree), so the
        repair needs about as many passes as the tree is deep and is slower than solving
        afresh, and the warm-started network simplex that re-solves what is not certified is
        no faster than a fresh assignment.
    repair_passes : int
        Bellman-Ford passes tried before an assignment is re-solved.
    warm_assignment_agents : int
        Assignments of at least this many agents go to the warm-started network simplex, smaller
        ones to lapx's batch from scratch (default
        :data:`~mascot_mj.plan.transport.warm.WARM_ASSIGNMENT_AGENTS`).
    chunk_bytes : int
        Largest block of cost matrices built at once, bytes (default
        :data:`~mascot_mj.plan.transport.plans.CHUNK_BYTES`); a block is one problem or more.
    """

    name = "exact"
    #: ``[transport]`` fields of this solver besides ``solver``: none.
    options: dict = {}

    @classmethod
    def check(cls, table: dict) -> None:
        """Nothing to check across fields of a resolved ``[transport]`` table."""

    @classmethod
    def from_options(cls, options: dict) -> ExactTransport:
        """The solver of a scenario's ``[transport]`` options (none)."""
        return cls()

    def report(self, problem, positions: torch.Tensor) -> dict:
        """The plan report's ``transport`` section: how the engine obtained its plans."""
        statistics = self.statistics
        return {"solver": self.name, "certified": statistics.certified,
                "resolved": statistics.resolved, "closed_form": statistics.closed_form}

    def __init__(self, *, reuse: bool = True, certify_assignments: bool = False,
                 repair_passes: int = 8, warm_assignment_agents: int = WARM_ASSIGNMENT_AGENTS,
                 chunk_bytes: int = CHUNK_BYTES):
        if repair_passes < 1:
            raise ValueError(f"repair_passes must be >= 1, got {repair_passes}")
        if warm_assignment_agents < 1:
            raise ValueError(f"warm_assignment_agents must be >= 1, got {warm_assignment_agents}")
        self.reuse = reuse
        self.chunk_bytes = chunk_bytes
        self.certify_assignments = certify_assignments
        self.repair_passes = repair_passes
        self.warm_assignment_agents = warm_assignment_agents
        self.statistics = EngineStatistics()
        self._cache: dict[str, _Duals] = {}

    def plan(self, positions: torch.Tensor, references: References, *, key: str
             ) -> TransportPlan:
        """Exact plans from positions (..., N, d) to ``references``; statistics of shape (...).

        ``references`` is one shape for every problem or, stacked (K, M, d), one shape per
        problem of positions (K, N, d); a stack solves as each of its problems alone would
        (assignments in one native batch when every shape is one), in one call.
        ``key`` names the cache entry the plans are carried in; calls with the same key must
        match the same references with the same batch shape (a different shape starts afresh).
        """
        positions = positions.detach()
        batch, count = positions.shape[:-2], positions.shape[-2]
        flat = positions.reshape(-1, count, positions.shape[-1])
        references.check_batch(len(flat))
        a = np.full(count, 1.0 / count)
        b = references.weights
        blocks = chunks(len(flat), count, references.count, budget=self.chunk_bytes)
        assignment = is_assignment(a, b)
        if references.count == 2:
            self.statistics.closed_form += len(flat)
            parts = [self._two_point(flat[part], references.part(part), a) for part in blocks]
        elif not self.reuse or (assignment and not self.certify_assignments
                                and count < self.warm_assignment_agents):
            parts = [self._fresh(flat[part], references.part(part), a, assignment=assignment)
                     for part in blocks]
        else:
            certify = assignment and self.certify_assignments
            state = self._cache.setdefault(key, _Duals())
            previous = state.columns if certify else state.row_duals
            if previous is not None and len(previous) != len(flat):
                state = self._cache[key] = _Duals()
            solve = self._assignment if certify else self._network_simplex
            parts = [solve(flat[part], references.part(part), a, state, part) for part in blocks]
            self._store(state, parts)
        return TransportPlan.concatenate([plan for plan, _ in parts], batch)

    # -- solvers, each on a chunk (B, N, d) of the flattened batch ----------------------------
    def _two_point(self, positions, references, a):
        costs = squared_distances(positions, references.points)
        plans = two_point_plans(costs, torch.as_tensor(a, dtype=costs.dtype,
                                                       device=costs.device), references.weights)
        value = (plans * costs).sum(dim=(-2, -1)).cpu().numpy()
        return dense_plan(plans, references, value=value), None

    def _fresh(self, positions, references, a, *, assignment: bool):
        costs = squared_distances(positions, references.points)
        self.statistics.resolved += len(costs)
        if assignment:
            # Kept as column indices: a gather instead of (B, N, M) plan products.
            columns, totals = solve_assignments(costs.cpu().numpy())
            return assignment_plan(torch.as_tensor(columns, device=costs.device), references,
                                   value=totals / len(a)), None
        costs = costs.cpu().numpy()
        plans = exact_plans(costs, a, references.weights)
        return dense_plan(plans, references, value=(plans * costs).sum(axis=(-2, -1))), None

    def _assignment(self, positions, references, a, state: _Duals, part: slice):
        import ot  # lazily: POT's import (scipy.stats, its backends) is slow
        costs = squared_distances(positions, references.points)
        tolerance = RELATIVE_TOLERANCE * costs.amax(dim=(-2, -1))
        if state.columns is None:
            columns = torch.empty(costs.shape[:-1], dtype=torch.long, device=costs.device)
            duals = torch.zeros(costs.shape[:-1], dtype=costs.dtype, device=costs.device)
            pending = torch.ones(len(costs), dtype=torch.bool, device=costs.device)
            rows = None
        else:
            columns = state.columns[part].clone()
            duals = state.column_duals[part].clone()
            pending, rows = self._certify(costs, columns, duals, tolerance)
        self.statistics.certified += int((~pending).sum())
        for index in torch.nonzero(pending).flatten().tolist():
            initial = None if rows is None else (rows[index].cpu().numpy(),
                                                 duals[index].cpu().numpy())
            plan, log = ot.emd(a, _target_weights(references, index), costs[index].cpu().numpy(),
                               numItermax=EMD_MAX_ITERATIONS, log=True,
                               potentials_init=initial, **EMD_UNCHECKED)
            columns[index] = torch.as_tensor(plan.argmax(axis=1), device=costs.device)
            duals[index] = torch.as_tensor(log["v"], dtype=costs.dtype, device=costs.device)
            self.statistics.resolved += 1
        value = costs.gather(-1, columns[..., None]).squeeze(-1).mean(dim=-1)
        return assignment_plan(columns, references, value=value.cpu().numpy()), (columns, duals)

    def _certify(self, costs, columns, duals, tolerance):
        """Repair column duals in place; returns (not certified (B,), row duals (B, N))."""
        pending = torch.ones(len(costs), dtype=torch.bool, device=costs.device)
        rows = torch.empty_like(duals)
        matched = costs.gather(-1, columns[..., None]).squeeze(-1)
        for _ in range(self.repair_passes):
            index = torch.nonzero(pending).flatten()
            if len(index) == 0:
                break
            rows[index] = matched[index] - duals[index].gather(-1, columns[index])
            repaired = (costs[index] - rows[index][..., None]).amin(dim=-2)
            settled = (duals[index] - repaired).amax(dim=-1) <= tolerance[index]
            pending[index[settled]] = False
            moving = index[~settled]
            duals[moving] = repaired[~settled]
        rows[pending] = matched[pending] - duals[pending].gather(-1, columns[pending])
        return pending, rows

    def _network_simplex(self, positions, references, a, state: _Duals, part: slice):
        import ot  # lazily: POT's import (scipy.stats, its backends) is slow
        costs = squared_distances(positions, references.points).cpu().numpy()
        plans = np.empty_like(costs)
        rows = np.empty(costs.shape[:-1])
        columns = np.empty((len(costs), costs.shape[-1]))
        for index, cost in enumerate(costs):
            initial = None if state.row_duals is None else (
                state.row_duals[part][index], state.column_duals[part][index])
            plans[index], log = ot.emd(a, _target_weights(references, index), cost, log=True,
                                       numItermax=EMD_MAX_ITERATIONS, potentials_init=initial,
                                       **EMD_UNCHECKED)
            rows[index], columns[index] = log["u"], log["v"]
        self.statistics.resolved += len(costs)
        value = (plans * costs).sum(axis=(-2, -1))
        return dense_plan(plans, references, value=value), (rows, columns)

    @staticmethod
    def _store(state: _Duals, parts) -> None:
        first, second = zip(*(carried for _, carried in parts), strict=True)
        join = torch.cat if isinstance(first[0], torch.Tensor) else np.concatenate
        if isinstance(first[0], torch.Tensor):
            state.columns, state.column_duals = join(first), join(second)
        else:
            state.row_duals, state.column_duals = join(first), join(second)


def _target_weights(references: References, index: int) -> np.ndarray:
    """Target weights (M,) of problem ``index`` of a chunk."""
    return references.weights[index] if references.batched else references.weights
