"""Entropic plans for thousands of agents: GeomLoss's annealed Sinkhorn, polished by POT.

GeomLoss (``SamplesLoss("sinkhorn", potentials=True)``) computes the dual potentials with
epsilon-scaling, batched over steps; its potentials are accurate for the loss but leave the
plan's marginals several per cent off (it ends on a symmetrised, extrapolated update), so
log-domain Sinkhorn updates started from them polish the plan until its row marginals agree to
:data:`MARGINAL_TOLERANCE` (POT's batched ``bregman_log_projection_batch`` does the same, far
more slowly).

GeomLoss's cost is ``|x - y|^2 / 2`` with ``eps = blur^2``; on this package's cost
``C = |x - z|^2`` the plan is ``pi_ij = a_i b_j exp((f_i + g_j - C_ij) / reg)`` with
``reg = 2 blur^2`` and f, g twice GeomLoss's potentials. The cost term is the entropic value
OT_reg = <pi, C> + reg KL(pi | a b^T) (= <a, f> + <b, g> at convergence), whose gradient is
<pi, dC/dx> by the envelope theorem, so value and gradient agree for line searches.

:meth:`SinkhornTransport.bounds` brackets the exact EMD without solving it: the plan rounded onto
the exact marginals (Altschuler, Weed and Rigollet, 2017) is feasible, so its cost is an upper
bound, and the c-transform of g gives feasible duals, so their value is a lower bound.
"""

from __future__ import annotations

import numpy as np
import torch
from geomloss import SamplesLoss

from mascot_mj.errors import ScenarioError
from mascot_mj.plan.transport.plans import (
    CHUNK_BYTES,
    References,
    TransportPlan,
    chunks,
    dense_plan,
    squared_distances,
)
from mascot_mj.plan.transport.warm import ExactTransport
from mascot_mj.scenario.fields import Field

#: Largest L1 error of a plan's row marginals (masses sum to one) after the polish.
MARGINAL_TOLERANCE = 1e-6
POLISH_ITERATIONS = 500
#: GeomLoss and the polish hold several (B, N, M) temporaries: smaller chunks than the exact solver.
SINKHORN_CHUNK_BYTES = CHUNK_BYTES // 4
#: Largest N x M for which a Sinkhorn run's report re-solves every running plan exactly.
EXACT_REPORT_PAIRS = 1000 * 1000


class SinkhornTransport:
    """Entropic OT plans for batches of positions.

    Parameters
    ----------
    blur : float
        GeomLoss's length scale (m, in the units of the match): reg = 2 blur^2 on squared
        distances. Smaller is closer to the EMD and slower.
    scaling : float
        Epsilon-scaling ratio in (0, 1): closer to 1 is more accurate and slower.
    """

    name = "sinkhorn"
    #: ``[transport]`` fields of this solver besides ``solver``.
    options = {
        "blur": Field("float", 0.05, "m", "sinkhorn: entropic length scale (GeomLoss blur) in "
                      "the running match's units (box-normalised units with running.normalise "
                      "= box); the bias grows like blur^2", minimum=0, strict_minimum=True),
        "scaling": Field("float", 0.8, doc="sinkhorn: epsilon-scaling ratio, in (0, 1); closer "
                         "to 1 is more accurate and slower", minimum=0, strict_minimum=True,
                         maximum=1),
    }

    @classmethod
    def check(cls, table: dict) -> None:
        """Refuse ``scaling = 1`` (no annealing: the schema's range includes its bound)."""
        if table["scaling"] >= 1:
            raise ScenarioError("transport.scaling", f"must be < 1, got {table['scaling']:g}")

    @classmethod
    def from_options(cls, options: dict) -> SinkhornTransport:
        """The solver of a scenario's ``[transport]`` options (``blur``, ``scaling``)."""
        return cls(blur=options["blur"], scaling=options["scaling"])

    def report(self, problem, positions: torch.Tensor) -> dict:
        """The plan report's ``transport`` section for a path (S + 1, N, d) of ``problem``:
        ``reg``, ``blur`` and, for the terminal positions and the running path, the
        approximate EMD (the cost of the entropic plan rounded onto the marginals), a bound on
        its error (that upper bound minus a dual lower bound), and the exact EMD where
        affordable (every terminal one; the running ones up to
        :data:`~mascot_mj.plan.transport.sinkhorn.EXACT_REPORT_PAIRS` agent-reference pairs)."""
        report = {"solver": self.name, "reg": self.reg, "blur": self.blur,
                  "scaling": self.scaling}
        terminal, running = problem.terminal_references, problem.running_references
        with torch.no_grad():
            final = problem.placed(positions[-1], terminal)
            upper, lower = self.bounds(final[None], terminal)
            exact = ExactTransport(reuse=False).plan(final[None], terminal, key="report")
            report["terminal"] = _gap(upper, lower, exact.value)
            if problem.costs.running_shape > 0:
                path = problem.placed(positions[1:], running)
                upper, lower = self.bounds(path, running)
                affordable = path.shape[-2] * len(running.weights) <= EXACT_REPORT_PAIRS
                exact = (ExactTransport(reuse=False).plan(path, running, key="report").value
                         if affordable else None)
                report["running"] = _gap(upper, lower, exact)
        return report

    def __init__(self, *, blur: float, scaling: float):
        if not blur > 0:
            raise ValueError(f"blur must be > 0, got {blur}")
        if not 0 < scaling < 1:
            raise ValueError(f"scaling must lie in (0, 1), got {scaling}")
        self.blur, self.scaling = blur, scaling
        self.reg = 2.0 * blur ** 2
        self._loss = SamplesLoss("sinkhorn", p=2, blur=blur, scaling=scaling, debias=False,
                                 potentials=True, backend="tensorized")

    def plan(self, positions: torch.Tensor, references: References, *, key: str
             ) -> TransportPlan:
        """Entropic plans from positions (..., N, d) to ``references``; ``key`` is unused (no
        state is carried: epsilon-scaling restarts from the coarse scale each call)."""
        del key
        if references.batched:
            raise ValueError("references must be one shape (M, d): the Sinkhorn solver plans the "
                             "running shape only, not a stack of keyframes")
        batch, flat = self._flatten(positions)
        parts = []
        for part in chunks(len(flat), flat.shape[1], len(references.weights),
                           budget=SINKHORN_CHUNK_BYTES):
            plans, costs, value, _ = self._solve(flat[part], references)
            primal = (plans * costs).sum(dim=(-2, -1))
            parts.append(dense_plan(plans, references, value=primal.cpu().numpy(),
                                    bound=np.full(len(plans), np.nan), offset=value - primal))
        return TransportPlan.concatenate(parts, batch)

    def bounds(self, positions: torch.Tensor, references: References
               ) -> tuple[np.ndarray, np.ndarray]:
        """Upper and lower bounds (...) on the exact EMD of positions (..., N, d).

        The upper bound is the cost of a feasible plan (the entropic plan rounded onto the exact
        marginals): it is this mode's approximate EMD, and ``upper - lower`` bounds its error.
        """
        batch, flat = self._flatten(positions)
        upper, lower = [], []
        for part in chunks(len(flat), flat.shape[1], len(references.weights),
                           budget=SINKHORN_CHUNK_BYTES):
            plans, costs, _, g = self._solve(flat[part], references)
            a, b = self._weights(plans, references)
            rounded = _round_to_marginals(plans, a, b)
            upper.append((rounded * costs).sum(dim=(-2, -1)))
            # Feasible duals: the plan's column potentials g and their c-transform, less the
            # worst rounding of their sums (when the duals are optimal the computed value would
            # otherwise land a few ulps above the EMD).
            f = (costs - g[..., None, :]).amin(dim=-1)
            magnitude = (a * f.abs()).sum(dim=-1) + (b * g.abs()).sum(dim=-1)
            rounding = torch.finfo(costs.dtype).eps * sum(costs.shape[-2:]) * magnitude
            lower.append((a * f).sum(dim=-1) + (b * g).sum(dim=-1) - rounding)
        return (torch.cat(upper).reshape(batch).cpu().numpy(),
                torch.cat(lower).reshape(batch).cpu().numpy())

    @staticmethod
    def _flatten(positions: torch.Tensor) -> tuple[tuple[int, ...], torch.Tensor]:
        positions = positions.detach()
        return positions.shape[:-2], positions.reshape(-1, *positions.shape[-2:])

    @staticmethod
    def _weights(like: torch.Tensor, references: References):
        count, batch = like.shape[-2], like.shape[0]
        a = torch.full((batch, count), 1.0 / count, dtype=like.dtype, device=like.device)
        b = torch.as_tensor(references.weights, dtype=like.dtype, device=like.device)
        return a, b.expand(batch, -1)

    def _solve(self, positions: torch.Tensor, references: References):
        """Plans (B, N, M), costs (B, N, M), entropic values (B,), column potentials (B, M)."""
        points = references.points.expand(len(positions), -1, -1).contiguous()
        a, b = self._weights(positions, references)
        half_f, half_g = self._loss(a, positions, b, points)
        costs = squared_distances(positions, points)
        f, g = _polish(2 * half_f, 2 * half_g, costs, a.log(), b.log(), self.reg)
        plans = torch.exp((f[..., :, None] + g[..., None, :] - costs) / self.reg
                          + a.log()[..., :, None] + b.log()[..., None, :])
        value = (a * f).sum(dim=-1) + (b * g).sum(dim=-1)
        return plans, costs, value, g


def _polish(f, g, costs, log_a, log_b, reg):
    """Log-domain Sinkhorn updates from GeomLoss's potentials until the row marginals agree.

    After a g update the columns are exact and row i carries a_i exp((f_i - f'_i) / reg), f' the
    next f update, so the L1 row error is read off each update for free.
    """
    for _ in range(POLISH_ITERATIONS):
        updated = -reg * torch.logsumexp(log_b[..., None, :] + (g[..., None, :] - costs) / reg,
                                         dim=-1)
        error = (log_a.exp() * torch.expm1((f - updated) / reg).abs()).sum(dim=-1).max()
        f = updated
        g = -reg * torch.logsumexp(log_a[..., :, None] + (f[..., :, None] - costs) / reg, dim=-2)
        if error <= MARGINAL_TOLERANCE:
            break
    return f, g


def _round_to_marginals(plans: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Nearby plans (B, N, M) with rows summing to ``a`` (B, N) and columns to ``b`` (B, M)."""
    plans = plans * (a / plans.sum(dim=-1)).clamp(max=1)[..., :, None]
    plans = plans * (b / plans.sum(dim=-2)).clamp(max=1)[..., None, :]
    row_error = a - plans.sum(dim=-1)
    column_error = b - plans.sum(dim=-2)
    total = row_error.sum(dim=-1).clamp(min=torch.finfo(plans.dtype).tiny)
    return plans + row_error[..., :, None] * column_error[..., None, :] / total[:, None, None]


def _gap(upper: np.ndarray, lower: np.ndarray, exact: np.ndarray | None) -> dict:
    """Approximate EMDs (upper bounds), their error bounds and, where given, the exact EMDs."""
    gap = {"approximate": float(upper.mean()), "bound": float((upper - lower).max())}
    if exact is not None:
        gap.update(exact=float(exact.mean()), error=float(np.abs(upper - exact).max()))
    return gap
