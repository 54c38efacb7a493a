"""
Frames of an offscreen video
============================

:mod:`mascot_mj.media.render` draws trajectories with MuJoCo's own renderer, offscreen: the
positions of each frame are written into the scene (agents, obstacles, small dark markers at
the terminal targets) and the frame is rendered in an OpenGL context of the backend that
``MUJOCO_GL`` names. Headless machines use EGL (``MUJOCO_GL=egl``, which this documentation's
build sets). Agents are coloured by the reference point they are matched to, and leave fading
trails; a caption gives the time and the stage.

This example renders a handful of frames of the ``pincer`` plan and shows them with
matplotlib, then encodes a short video. It fails, rather than skipping, when no OpenGL
context can be made.
"""

# %%
# An OpenGL context first
# -----------------------
# :func:`~mascot_mj.media.render.check_gl` creates one tiny context and raises
# :class:`~mascot_mj.media.render.RenderUnavailable`, with the reason and the fix, when it
# cannot.

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from mascot_mj import pipeline
from mascot_mj.media import render
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve

print("OpenGL backend:", render.check_gl())

# %%
# The plan to render
# ------------------
# In ``pincer`` the running cost splits the agents into wings of 10 and 15.
# :meth:`~mascot_mj.plan.costs.Problem.assignment` gives each agent's reference point at each
# state (matched against the running shape, which is costed here), so the two wings take two
# colours.

scenario = pipeline.load("pincer")
problem = Problem(scenario)
solution = solve(problem, progress=False)
assignment = problem.assignment(problem.tensor(solution.positions))
times = scenario.horizon.times
print("agents per wing at the middle of the horizon:",
      np.bincount(assignment[len(times) // 2]).tolist())

# %%
# Five frames from above
# ----------------------
# :func:`~mascot_mj.media.render.render_frames` yields (height, width, 3) RGB frames at
# ``fps`` frames per second of simulated time: at 2 frames per second the 2 s plan gives
# 5 frames, the first and last at the plan's first and last instants.

frames = list(render.render_frames(scenario, solution.positions, times, stage="plan",
                                   assignment=assignment, fps=2, width=320, height=240,
                                   camera="top"))
assert len(frames) == 5
assert all(frame.shape == (240, 320, 3) and frame.dtype == np.uint8 for frame in frames)
assert not np.array_equal(frames[0], frames[-1])  # the agents moved

figure, axes = plt.subplots(1, len(frames), figsize=(12.5, 2.4), layout="constrained")
for ax, frame, instant in zip(axes, frames, render.frame_times(times, fps=2), strict=True):
    ax.imshow(frame)
    ax.set_title(f"t = {instant:.1f} s", fontsize="small")
    ax.axis("off")

# %%
# The perspective camera
# ----------------------
# The scene also has a perspective camera. At half a frame per second the 2 s plan gives two
# frames, the first and the last; this is the last, at 640 x 480:

*_, last = render.render_frames(scenario, solution.positions, times, stage="plan",
                                assignment=assignment, fps=0.5, width=640, height=480,
                                camera="perspective")
figure, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
ax.imshow(last)
ax.axis("off")

# %%
# A video file
# ------------
# :func:`~mascot_mj.media.render.render_trajectory` renders the frames and streams them to
# ffmpeg as H.264 (width and height even). Here 21 frames at 10 frames per second, into a
# temporary folder.

with tempfile.TemporaryDirectory() as folder:
    video = render.render_trajectory(scenario, solution.positions, times,
                                     path=Path(folder) / "pincer.mp4", stage="plan",
                                     assignment=assignment, fps=10, width=320, height=240)
    size = video.stat().st_size
print(f"pincer.mp4: {size} bytes")
assert size > 0
