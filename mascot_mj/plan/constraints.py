"""Safety limits and obstacle clearance as inequality constraints: the augmented Lagrangian.

With ``optimiser.constraints = "augmented-lagrangian"`` every costed
:class:`~mascot_mj.plan.terms.ConstraintTerm` (separation, speed, acceleration, altitude,
obstacles) states its limit as constraints ``c(u) <= 0`` in the limit's units, and contributes
the Powell-Hestenes-Rockafellar term

    ``psi(c; lambda, rho) = sum (max(0, lambda + rho c)^2 - lambda^2) / (2 rho)``

instead of its penalty. At ``lambda = 0`` this is ``rho / 2 sum max(0, c)^2``, so with the
initial penalty parameter ``rho = 2 w dt`` (``w`` the term's weight) the first inner solve is the
penalty problem. Between inner solves the multipliers take the first-order update
``lambda <- max(0, lambda + rho c)`` and a family whose violation fell by less than
:data:`VIOLATION_DECREASE` has its ``rho`` multiplied by :data:`PENALTY_GROWTH` (the classic
method of multipliers; Nocedal and Wright, *Numerical Optimization*, 17.4). The gradient of
``psi`` at the old multipliers is ``sum lambda_new dc/du``, so an inner solve whose relative
gradient passes ``gtol`` is stationary for the Lagrangian at the updated multipliers, which are
the ones reported.

Multipliers of a fixed set of constraints (per instant and agent) are dense tensors; those of
pairs of agents, a set that changes as the agents move, are kept by pair (``Constraint.keys``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

#: A family whose relative violation fell by less than this factor over an inner solve has its
#: penalty parameter multiplied by ``PENALTY_GROWTH``.
VIOLATION_DECREASE = 0.25
#: The factor a penalty parameter grows by.
PENALTY_GROWTH = 10.0


@dataclass
class Constraint:
    """One family of constraints ``values <= 0`` (any shape, the limit's units, differentiable).

    ``scale`` is the limit a violation is measured against (relative violation
    ``max(values, 0) / scale``). ``keys`` (values.numel(),) int64 names each constraint when the
    set changes between evaluations (pairs of agents); None for a fixed set, whose multipliers
    have ``values``' shape.
    """

    values: torch.Tensor
    scale: float
    keys: np.ndarray | None = None


@dataclass
class FamilyReport:
    """How one family stands at a point: relative ``violation``, the updated multipliers'
    largest value, sum and count of positive ones (``active``), and the penalty parameter."""

    violation: float
    multiplier_max: float
    multiplier_sum: float
    active: int
    penalty: float


class Multipliers:
    """Multiplier estimates and penalty parameters of every constrained family of a problem.

    Parameters
    ----------
    penalties : dict
        Initial penalty parameter ``rho`` per term name (``2 w dt``).
    """

    def __init__(self, penalties: dict[str, float]):
        self.penalties = dict(penalties)
        self._dense: dict[str, torch.Tensor] = {}
        self._sparse: dict[str, tuple[np.ndarray, torch.Tensor]] = {}
        self._violations: dict[str, float] = {}

    def of(self, family: str, constraint: Constraint) -> torch.Tensor:
        """The multipliers of ``constraint`` (its values' shape), zero where none is kept."""
        values = constraint.values
        if constraint.keys is None:
            kept = self._dense.get(family)
            return torch.zeros_like(values) if kept is None else kept
        keys, kept = self._sparse.get(family, (np.zeros(0, np.int64), values.new_zeros(0)))
        found = np.searchsorted(keys, constraint.keys)
        hit = found < len(keys)
        hit[hit] = keys[found[hit]] == constraint.keys[hit]
        multipliers = torch.zeros_like(values)
        where = torch.as_tensor(np.flatnonzero(hit), device=values.device)
        multipliers[where] = kept[torch.as_tensor(found[hit], device=values.device)]
        return multipliers

    def reach(self, family: str, term: str) -> float:
        """How far inside its limit a constraint of ``family`` still counts: ``max lambda /
        rho`` (a pair of agents farther apart than the cutoff plus this has no term)."""
        kept = self._sparse.get(family)
        if kept is None or len(kept[0]) == 0:
            return 0.0
        return float(kept[1].max()) / self.penalties[term]

    def augmented(self, term: str, constraints: dict[str, Constraint]) -> torch.Tensor:
        """``psi`` summed over the families of ``term``: a () tensor."""
        rho = self.penalties[term]
        total = None
        for family, constraint in constraints.items():
            multipliers = self.of(family, constraint)
            part = ((multipliers + rho * constraint.values).clamp(min=0.0) ** 2
                    - multipliers ** 2).sum() / (2.0 * rho)
            total = part if total is None else total + part
        return total

    def measure(self, term: str, constraints: dict[str, Constraint]
                ) -> dict[str, tuple[FamilyReport, Constraint, torch.Tensor]]:
        """Each family's report at the point ``constraints`` were evaluated, with the updated
        multipliers ``max(0, lambda + rho c)`` (not yet applied: see :meth:`update`)."""
        rho, measured = self.penalties[term], {}
        for family, constraint in constraints.items():
            values = constraint.values.detach()
            updated = (self.of(family, constraint).detach() + rho * values).clamp(min=0.0)
            violation = (float(values.clamp(min=0.0).max()) / constraint.scale
                         if values.numel() else 0.0)
            positive = updated[updated > 0]
            measured[family] = (FamilyReport(
                violation=violation,
                multiplier_max=float(positive.max()) if positive.numel() else 0.0,
                multiplier_sum=float(positive.sum()), active=int(positive.numel()),
                penalty=rho), constraint, updated)
        return measured

    def update(self, term: str, measured: dict, *, tolerance: float) -> None:
        """Apply :meth:`measure`'s updated multipliers of ``term``'s families, and grow its
        penalty parameter when a family's violation, above ``tolerance``, fell by less than
        :data:`VIOLATION_DECREASE` since the previous update."""
        grow = False
        for family, (report, constraint, updated) in measured.items():
            if constraint.keys is None:
                self._dense[family] = updated
            else:
                keep = (updated > 0).cpu().numpy()
                order = np.argsort(constraint.keys[keep], kind="stable")
                self._sparse[family] = (constraint.keys[keep][order],
                                        updated[torch.as_tensor(np.flatnonzero(keep)[order],
                                                                device=updated.device)])
            previous = self._violations.get(family, math.inf)
            grow |= report.violation > max(tolerance, VIOLATION_DECREASE * previous)
            self._violations[family] = report.violation
        if grow:
            self.penalties[term] *= PENALTY_GROWTH
