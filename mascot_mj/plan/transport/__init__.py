"""Optimal-transport plans for the shape costs: exact (reusing work across evaluations) or
entropic (for thousands of agents).

A solver has ``plan(positions, references, *, key) -> TransportPlan``; ``key`` names the cache
entry an exact engine carries plans and duals in. :func:`make_transport` builds the solver a
scenario's ``[transport]`` table asks for.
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
)
from mascot_mj.plan.transport.sinkhorn import SinkhornTransport
from mascot_mj.plan.transport.warm import ExactTransport


def make_transport(options) -> ExactTransport | SinkhornTransport:
    """The solver for a scenario's ``transport`` options (``solver``, ``blur``, ``scaling``).

    The one place solver names (``scenario.schema``'s choices) map to classes.
    """
    if options.solver == "sinkhorn":
        return SinkhornTransport(blur=options.blur, scaling=options.scaling)
    if options.solver == "exact":
        return ExactTransport()
    raise ValueError(f"options.solver must be exact or sinkhorn, got {options.solver!r}")


__all__ = ["ExactTransport", "References", "SinkhornTransport", "TransportPlan",
           "chunks", "exact_plans", "is_assignment", "make_transport", "solve_assignments",
           "squared_distances", "two_point_plans"]
