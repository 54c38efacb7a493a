"""Stage 2: the optimal control problem and its solution (dynamics, transport, costs, solver).

>>> from mascot_mj.plan import Problem, solve
"""

from mascot_mj.plan.costs import TERMS, Problem
from mascot_mj.plan.optimise import Solution, solve

__all__ = ["TERMS", "Problem", "Solution", "solve"]
