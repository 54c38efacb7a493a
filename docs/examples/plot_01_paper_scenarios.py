"""
The paper's six scenarios
=========================

The MASCOT paper shows six formation problems, each with 25 agents that leave a 5 x 5 grid.
mascot-mj ships each as a scenario file of the same name. This example loads each one,
optimises it with :func:`~mascot_mj.plan.optimise.solve` and draws the plan with
:func:`~mascot_mj.media.figures.trajectories_figure`, in the paper's style: agents at the start
in opaque blue, at the end in opaque orange, and at intermediate instants translucent, shading
from one colour to the other. Black crosses are the terminal reference points; grey discs are
obstacles the plan knows.

Each solve runs to its convergence test (``optimiser.gtol`` on the relative gradient), not to a
fixed number of iterations, and the example checks that the test passed.
"""

# %%
# One function for all six
# ------------------------
# :func:`mascot_mj.pipeline.load` reads a shipped scenario by name.
# :class:`~mascot_mj.plan.costs.Problem` is the objective (the weighted sum of the scenario's
# cost terms) and :func:`~mascot_mj.plan.optimise.solve` minimises it. The figure functions
# draw on their own canvas, without pyplot; ``plt.figure(figure)`` hands a figure to pyplot so
# that the gallery (or a notebook) shows it. That needs matplotlib 3.11 or later; with an older
# release, write the figure to a file with :func:`~mascot_mj.media.figures.save_png`.

import matplotlib.pyplot as plt

from mascot_mj import metrics, pipeline
from mascot_mj.media import figures
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve


def plan_and_draw(name):
    """Optimise the shipped scenario ``name``, print its solution report, draw the plan."""
    scenario = pipeline.load(name)
    problem = Problem(scenario)
    solution = solve(problem, progress=False)
    emd = metrics.terminal_shape_emd(scenario, solution.positions[-1])
    print(f"{name}: {solution.iterations} iterations, converged {solution.converged} "
          f"(relative gradient {solution.relative_gradient:.1e}), terminal EMD {emd:.2e} m^2")
    assert solution.converged
    plt.figure(figures.trajectories_figure(scenario, solution.positions))
    return problem, solution


def role_switches(problem, solution):
    """How often an agent's reference point changes over the plan (exact transport at every
    state, :func:`~mascot_mj.metrics.role_switches`)."""
    return metrics.role_switches(problem.assignment(problem.tensor(solution.positions)))


# %%
# Circle in a circle
# ------------------
# The terminal shape is two concentric rings of 8 and 17 points. Uniform weights make the
# terminal cost an assignment problem: each agent ends on its own point.

plan_and_draw("circle-in-circle")

# %%
# Proportional split
# ------------------
# Two reference points with weights 2/5 and 3/5: the exact transport plan sends 10 agents up
# and 15 down. There is no congestion term, so each group ends stacked on its point, which
# agents of finite size cannot do (the replay example shows what MuJoCo makes of it).

plan_and_draw("split")

# %%
# Flying V
# --------
# The running cost matches the mean-centred agents to a 25-point V at every step, and the same
# V is the terminal shape, also mean-centred: the formation may end wherever its mean reaches
# (2, 0). The agents keep their places in the V from start to end.

problem, solution = plan_and_draw("flying-v")
print(f"role switches: {role_switches(problem, solution)}")
assert role_switches(problem, solution) == 0

# %%
# Pincer
# ------
# The running cost matches the mean-centred agents to two weighted points 2.4 m apart across
# the path, b = (2/5, 3/5), so the group opens into wings of 10 and 15 agents; both close on a
# ring at the end. Nothing keeps the agents of a wing apart.

plan_and_draw("pincer")

# %%
# Pincer with congestion
# ----------------------
# The same manoeuvre with a Gaussian congestion penalty (sigma 0.15 m) that keeps the agents
# apart.

plan_and_draw("pincer-congestion")

# %%
# Flying V past an obstacle
# -------------------------
# The V with the congestion penalty and a disc of radius 0.3 m on the direct route. The V
# parts around it, and because the running cost matches the agents to the V afresh at every
# step, the agents swap places in the V on the way, which they never do without the obstacle.

problem, solution = plan_and_draw("flying-v-obstacle")
print(f"role switches: {role_switches(problem, solution)}")
assert role_switches(problem, solution) > 0
