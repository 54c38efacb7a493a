"""Optimal-transport plans for the shape costs: exact (reusing work across evaluations) or
entropic (for thousands of agents).

A solver is one class registered in :data:`SOLVERS` (the ``transport.solver`` choices). It has
``name``; ``options``, its ``[transport]`` fields besides ``solver``; ``check(table)`` for what
depends on several of them; ``from_options(options)``; ``plan(positions, references, *, key)
-> TransportPlan``, where ``key`` names the cache entry an engine may carry plans and duals in;
and ``report(problem, positions)``, the plan report's ``transport`` section.
:func:`make_transport` builds the solver a scenario's ``[transport]`` table asks for.
"""

from __future__ import annotations

from mascot_mj.plan.transport.exact import (
    exact_plans,
    is_assignment,
    solve_assignments,
    two_point_plans,
)
from mascot_mj.plan.transport.plans import (
    References,
    TransportPlan,
    chunks,
    squared_distances,
    squared_norms,
)
from mascot_mj.plan.transport.sinkhorn import SinkhornTransport
from mascot_mj.plan.transport.warm import ExactTransport
from mascot_mj.registry import Registry
from mascot_mj.scenario.fields import Field

#: Every transport solver, by its ``transport.solver`` name.
SOLVERS: Registry = Registry("transport solver")
SOLVERS.register(ExactTransport)
SOLVERS.register(SinkhornTransport)

#: The ``transport.solver`` field, which chooses among :data:`SOLVERS`.
SOLVER_FIELD = Field(
    "str", "exact", doc="plans of the running shape terms: exact (EMD: two reference points in "
    "closed form, assignments in one native batch by lapx's Jonker-Volgenant solver, other "
    "weights by the network simplex warm-started from the previous evaluation's duals) or "
    "sinkhorn (entropic, for thousands of agents; the term becomes <pi, C> + reg KL(pi / a "
    "b^T), reg = 2 blur^2, and report.json gives its gap to the EMD). The terminal shape is "
    "always exact", choices=SOLVERS)


def make_transport(options):
    """The solver of a scenario's ``transport`` options
    (:class:`~mascot_mj.scenario.load.TransportOptions`: ``solver`` and its ``options``)."""
    if options.solver not in SOLVERS:
        raise ValueError(f"options.solver must be one of {', '.join(SOLVERS)}, got "
                         f"{options.solver!r}")
    return SOLVERS[options.solver].from_options(options.options)


__all__ = ["SOLVERS", "SOLVER_FIELD", "ExactTransport", "References", "SinkhornTransport",
           "TransportPlan", "chunks", "exact_plans", "is_assignment", "make_transport",
           "solve_assignments", "squared_distances", "squared_norms", "two_point_plans"]
