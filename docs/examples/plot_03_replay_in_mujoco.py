"""
Replaying a plan in MuJoCo
==========================

The optimiser plans with point masses that never touch: its dynamics are a double integrator,
and agents interact only through the cost terms. MuJoCo replays the plan's accelerations,
open loop, on agents that are spheres of the scenario's radius and collide with each other and
with obstacles. Where the plan has no contacts, the replay follows it to rounding error; where
agents would overlap, contacts push them apart and the physics departs from the plan.

This example runs the pipeline's stages on run directories, as ``mascot-mj optimise`` and
``mascot-mj simulate`` do, for a contact-free plan (``circle-in-circle``) and one whose agents
overlap (``split``), and plots how far each replay departs from its plan.
"""

# %%
# Optimise and replay into run directories
# ----------------------------------------
# :func:`~mascot_mj.pipeline.optimise` writes ``plan.npz``, the resolved ``scenario.toml`` and
# the ``plan`` section of ``report.json``; :func:`~mascot_mj.pipeline.replay_plan` reads them
# back, replays the controls in MuJoCo and writes ``sim.npz`` and the ``simulation`` section.
# Everything goes into a temporary folder.

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

from mascot_mj import io, pipeline
from mascot_mj.media import figures

workspace = tempfile.TemporaryDirectory()
runs = {}
for name in ("circle-in-circle", "split"):
    directory = Path(workspace.name) / name
    pipeline.optimise(pipeline.load(name), directory, progress=False)
    report = pipeline.replay_plan(directory)
    runs[name] = directory
    print(f"{name}: largest deviation {report['max_deviation']:.1e} m, "
          f"agent pairs in contact {report['agent_contacts']}, terminal EMD "
          f"{report['terminal_shape_emd']:.2e} m^2 (plan {report['plan_terminal_shape_emd']:.2e})")

# %%
# What the reports say
# --------------------
# The circle-in-circle plan keeps every pair of agents apart, so MuJoCo reproduces it: the
# largest distance between a replayed agent and its planned position is at rounding level. The
# split plan stacks 10 and 15 agents on two points; in MuJoCo they collide, and the formation
# ends farther from its shape.

circle = io.read_report(runs["circle-in-circle"])["simulation"]
split = io.read_report(runs["split"])["simulation"]
assert circle["agent_contacts"] == 0 and circle["max_deviation"] < 1e-9
assert split["agent_contacts"] > 0 and split["max_deviation"] > 0.1
assert split["terminal_shape_emd"] > 10 * split["plan_terminal_shape_emd"]

# %%
# Distance from the plan over time
# --------------------------------
# ``sim.npz`` holds the distance of every agent from its planned position at every control
# instant, ``deviation`` (S + 1, N). The largest over the agents, against time: the split
# follows its plan exactly until the first contact (``first_contact_time`` in the report), then
# departs from it.

print(f"split: first contact at {split['first_contact_time']:.2f} s")

arrays = {name: io.read_npz(directory / pipeline.SIM_FILE) for name, directory in runs.items()}
times = arrays["split"]["times"]
plt.figure(figures.deviation_figure(
    times, {name: sim["deviation"].max(axis=1) for name, sim in arrays.items()},
    title="largest distance of an agent from its plan"))

# %%
# The split in MuJoCo
# -------------------
# The replayed trajectories, drawn like the plan: the agents that were planned onto one point
# collide on the way there, and the contacts scatter them around it.

scenario, _ = pipeline.load_run(runs["split"])
replayed, _ = io.unpack_states(arrays["split"]["states"])
plt.figure(figures.trajectories_figure(scenario, replayed, title="split: MuJoCo replay"))

# %%
# ``pincer-congestion`` and ``split-push`` add a congestion penalty, which keeps the agents
# apart in the plan, so that their replays are contact-free too.

workspace.cleanup()
