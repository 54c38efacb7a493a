"""
Weighted references: a proportional split
=========================================

A terminal shape is a set of reference points with weights that sum to one. With N agents of
mass 1/N each, the exact optimal-transport plan between the agents and the points moves the
weight ``b_j`` of point j onto it, so ``b_j * N`` agents end there when that is a whole number.
The shipped ``split`` scenario has two points with weights 2/5 and 3/5: 10 of its 25 agents go
up and 15 go down. This example counts them, then changes the shape to three points.
"""

# %%
# The paper's split
# -----------------
# :func:`~mascot_mj.metrics.split_fractions` gives the fraction of agents whose final position
# is nearest to each reference point. It looks at positions only, not at the transport plan,
# so it says where the agents went.

import matplotlib.pyplot as plt
import numpy as np

from mascot_mj import metrics, pipeline
from mascot_mj.media import figures
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve


def agents_per_point(scenario):
    """Optimise ``scenario``; return its solution and the number of agents that end nearest
    to each terminal reference point."""
    solution = solve(Problem(scenario), progress=False)
    fractions = metrics.split_fractions(solution.positions[-1], scenario.terminal.shape)
    return solution, np.rint(np.array(fractions) * scenario.agents.count).astype(int)


split = pipeline.load("split")
solution, counts = agents_per_point(split)
print("reference points:", split.terminal.shape.points.tolist())
print("weights:", split.terminal.shape.weights.tolist(), "-> agents:", counts.tolist())
assert solution.converged
assert counts.tolist() == [10, 15]

# %%
# The figure writes each point's weight beside it when the weights differ.

plt.figure(figures.trajectories_figure(split, solution.positions, title="split: 2/5 and 3/5"))

# %%
# Three destinations
# ------------------
# ``overrides`` replaces fields of a shipped scenario by their dotted names before the scenario
# is checked, so the result is validated like a file. Here the shape becomes three points with
# weights 1/5, 8/25 and 12/25 of 25 agents: 5, 8 and 12 agents.

three = pipeline.load("split", overrides={
    "terminal.shape.points": [[2.0, 1.5], [2.5, 0.0], [2.0, -1.5]],
    "terminal.shape.weights": [0.2, 0.32, 0.48],
})
solution, counts = agents_per_point(three)
print("weights:", three.terminal.shape.weights.tolist(), "-> agents:", counts.tolist())
assert solution.converged
assert counts.tolist() == [5, 8, 12]
plt.figure(figures.trajectories_figure(three, solution.positions, title="split: 5, 8 and 12"))

# %%
# Weights that do not divide the agents
# -------------------------------------
# With weights of 1/3 each, 25 agents cannot split evenly: each point is owed 8 1/3 agents. The
# exact plan then divides the mass of some agents between two points, and the terminal cost
# (the transport cost, a weighted sum of squared distances) pulls such an agent to a place
# between them. Weights that are multiples of 1/N avoid this.

thirds = pipeline.load("split", overrides={
    "terminal.shape.points": [[2.0, 1.5], [2.5, 0.0], [2.0, -1.5]],
    "terminal.shape.weights": [1 / 3, 1 / 3, 1 / 3],
})
solution = solve(Problem(thirds), progress=False)
final = solution.positions[-1]
nearest = np.linalg.norm(final[:, None] - thirds.terminal.shape.points[None], axis=-1).min(axis=1)
between = nearest > 2 * thirds.agents.radius
print(f"{np.count_nonzero(~between)} agents end within two radii of a point; "
      f"{np.count_nonzero(between)} end {nearest[between].min():.2f} m or more from every point")
assert solution.converged
assert between.any()
plt.figure(figures.trajectories_figure(thirds, solution.positions, title="split: thirds"))
