"""
A tiny drone show
=================

A show is a scenario with ``[[keyframes]]``: formations reached at given times, optionally
held still, in metres and seconds. Its ``[safety]`` table sets the limits a show must keep
(centre distance, speeds, acceleration, altitude); the optimiser keeps them softly, by penalty
terms, and :func:`~mascot_mj.pipeline.check_safety` measures them on the plan and on every
MuJoCo run. Here 9 drones take off from a 3 x 3 grid on the ground, hold a ring at 6 m and
land again on the grid, in 20 s.
"""

# %%
# The scenario, from a TOML string
# --------------------------------
# :func:`~mascot_mj.scenario.load.resolve` checks a parsed TOML document and builds the scenario,
# as the loader does with a file. ``arena.ground`` makes the floor collide in MuJoCo and adds
# the altitude term; ``optimiser.initial = "straight-lines"`` starts from the straight-line
# baseline between keyframes.

import tempfile
import tomllib

import matplotlib.pyplot as plt

from mascot_mj import pipeline
from mascot_mj.media import figures
from mascot_mj.scenario import resolve
from mascot_mj.show import safety

SHOW = """
dimension = 3

[agents]
count = 9
radius = 0.25
max_accel = 6.0
start = { layout = "grid", rows = 3, cols = 3, spacing = 2.0, centre = [0.0, 0.0, 0.25] }

[arena]
ground = true

[horizon]
duration = 20.0
steps = 100
substeps = 10

[safety]
min_distance = 1.5

[costs]
terminal_shape = 1000.0
terminal_velocity = 10.0
effort = 0.01
keyframe_hold = 100.0
separation = 100.0
speed_limit = 100.0
accel_limit = 100.0
altitude = 1000.0

[optimiser]
method = "lbfgs"
iterations = 100
initial = "straight-lines"

[[keyframes]]
time = 8.0
hold = 2.0
shape = { kind = "ring", centre = [0.0, 0.0, 6.0], radius = 4.0, count = 9 }

[[keyframes]]
time = 20.0
shape = { kind = "grid", rows = 3, cols = 3, spacing = 2.0, centre = [0.0, 0.0, 0.25] }
"""
scenario = resolve(tomllib.loads(SHOW), name="tiny-show")
print(f"{scenario.agents.count} drones, keyframes at",
      [keyframe.time for keyframe in scenario.keyframes], "s")

# %%
# Plan, replay, track and check
# -----------------------------
# The stages of ``mascot-mj run``, into a temporary run directory. The plan stops at its
# iteration cap before the gradient test passes (the separation, speed and altitude penalties
# pull against the formations); what a show needs is that every limit holds, and that is what
# the check measures, on the plan, on its MuJoCo replay and on the tracked run.

workspace = tempfile.TemporaryDirectory()
solution = pipeline.optimise(scenario, workspace.name, progress=False)
print(f"plan: {solution.iterations} iterations, converged {solution.converged} "
      f"(relative gradient {solution.relative_gradient:.2g}), stop reason {solution.stop_reason}")
pipeline.replay_plan(workspace.name)
pipeline.track_plan(workspace.name, progress=False)
report = pipeline.check_safety(workspace.name)
rows = safety.table(report)
widths = [max(len(row[column]) for row in rows) for column in range(len(rows[0]))]
for row in rows:
    print("  ".join(cell.rjust(width) for cell, width in zip(row, widths, strict=True)))
assert report["pass"], report["failures"]

# %%
# Against the straight-line baseline
# ----------------------------------
# The check also measures the straight-line baseline on the same keyframes (synchronised
# straight lines with a smooth profile, the assignment minimising the summed squared distance),
# so the plan can be compared with what a show editor would fly.

for run in ("plan", "baseline"):
    figures_of_run = report["comparison"][run]
    print(f"{run:9} smallest centre distance {figures_of_run['min_distance']:.2f} m, "
          f"largest acceleration {figures_of_run['max_accel']:.2f} m/s^2")

# %%
# The flight
# ----------
# The plan in 3D, drawn like the planar plans, intermediate instants translucent: the drones
# climb to the ring and land where they took off, so the orange landing covers the blue start.

plt.figure(figures.trajectories_figure(scenario, solution.positions, title="tiny-show: plan"))

# %%
# The keyframes
# -------------
# :func:`~mascot_mj.media.figures.keyframe_strip_figure` draws the formation at each keyframe
# with the keyframe's reference points (crosses), captioned with the worst miss: the largest
# distance from a drone to its place in the formation.

plt.figure(figures.keyframe_strip_figure(scenario, solution.positions, title="tiny-show (plan)"))
workspace.cleanup()
