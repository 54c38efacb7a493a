"""
Closing the loop around a hidden obstacle
=========================================

A plan is only as good as the world it was made for. In ``pincer-hidden-obstacle`` a disc of
radius 0.15 m stands on the upper wing's route, but the scenario marks it ``modelled = false``:
it exists in MuJoCo only, and neither the plan nor any re-solve is told about it. Run open
loop, the agents that hit it are deflected and miss the ring.

:func:`mascot_mj.physics.track.track` closes the loop: at every control step it adds PD
feedback on the error to the plan's control, and it re-solves the whole MASCOT problem from
the simulated state when an agent strays farther than ``tracking.threshold`` from the plan or
when its sensing (MuJoCo ray casts from each agent) finds an obstacle the plan does not know.
This example runs the same plan three ways: open loop, tracked without sensing, and tracked
with sensing (the scenario's default, because it has an unmodelled obstacle).
"""

# %%
# The plan
# --------
# The plan is made for the world without the disc; the figure draws the disc dashed red.

import matplotlib.pyplot as plt

from mascot_mj import metrics, pipeline
from mascot_mj.media import figures
from mascot_mj.physics import track
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve

scenario = pipeline.load("pincer-hidden-obstacle")
solution = solve(Problem(scenario), progress=False)
plan_emd = metrics.terminal_shape_emd(scenario, solution.positions[-1])
print(f"plan: converged {solution.converged}, terminal EMD {plan_emd:.4f} m^2")
plt.figure(figures.trajectories_figure(scenario, solution.positions, title="the plan"))

# %%
# Three runs of the same plan
# ---------------------------
# ``mode="open-loop"`` applies the plan's controls as they are. The scenario's own mode,
# ``divergence``, tracks and re-solves. A copy of the scenario with
# ``tracking.sense_obstacles = false`` re-solves only on divergence, after the collision.

blind = pipeline.load("pincer-hidden-obstacle", overrides={"tracking.sense_obstacles": False})
plan = (solution.controls, solution.positions, solution.velocities)
results = {
    "open loop": track.track(scenario, *plan, mode="open-loop", progress=False),
    "tracked, no sensing": track.track(blind, *plan, progress=False),
    "tracked, sensing": track.track(scenario, *plan, progress=False),
}
open_loop_emd = metrics.terminal_shape_emd(scenario, results["open loop"].positions[-1])
reports = {label: track.tracking_report(scenario, result,
                                        open_loop_terminal_shape_emd=open_loop_emd)
           for label, result in results.items()}
for label, report in reports.items():
    print(f"{label}: terminal EMD {report['terminal_shape_emd']:.4f} m^2, "
          f"{report['resolves']} re-solves at {report['resolve_times']} s, "
          f"agent-obstacle contacts {report['obstacle_contacts']}")

# %%
# Open loop, the disc deflects the agents that meet it, and the ring does not close: the
# terminal EMD is many times the plan's. Without sensing, the tracked run meets the disc too;
# the re-solves that follow plan from where the agents were deflected, and the run ends near
# the plan's EMD. With sensing, the disc is found in the first control step (the rays reach
# 1 m), the first re-solve already plans around it, and no agent touches it.

assert reports["open loop"]["obstacle_contacts"] > 0
assert reports["open loop"]["terminal_shape_emd"] > 5 * plan_emd
for label in ("tracked, no sensing", "tracked, sensing"):
    assert reports[label]["resolves"] >= 1
    assert reports[label]["terminal_shape_emd"] < 2 * plan_emd
assert reports["tracked, sensing"]["obstacle_contacts"] == 0
discovery = reports["tracked, sensing"]["discoveries"][0]
print(f"disc discovered at {discovery['time']} s: centre "
      f"{[round(x, 4) for x in discovery['estimate']['centre']]}, radius "
      f"{discovery['estimate']['radius']:.4f} m (truth {discovery['truth']})")

# %%
# The runs, drawn like plans
# --------------------------

for label, result in results.items():
    plt.figure(figures.trajectories_figure(scenario, result.positions, title=label))

# %%
# Distance from the plan in force
# -------------------------------
# ``deviations`` is, at each control instant, the largest distance of an agent from the plan
# in force (the original plan, replaced from each re-solve on). A re-solve plans from where the
# agents are, so the tracked curves drop back after each one.

times = scenario.horizon.times
plt.figure(figures.deviation_figure(
    times, {label: result.deviations for label, result in results.items()},
    title="pincer-hidden-obstacle: distance from the plan in force"))
