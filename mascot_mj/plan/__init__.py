"""Stage 2: the optimal control problem and its solution (dynamics, transport, costs, solver).

>>> from mascot_mj.plan import Problem, solve
"""

from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import Solution, solve
from mascot_mj.plan.terms import COST_TERMS

__all__ = ["COST_TERMS", "Problem", "Solution", "solve"]
