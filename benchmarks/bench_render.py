"""Benchmark: offscreen rendering and encoding speed of a 2 s trajectory.

Renders the plan of ``flying-v-obstacle`` (25 agents, obstacle, trails, caption) with the
top-down camera at 640 x 480 and 1280 x 720, 30 fps (61 frames), and prints milliseconds per
frame for rendering alone and seconds for the whole video written with mediapy.

    python benchmarks/bench_render.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from mascot_mj import pipeline
from mascot_mj.media.render import render_frames, render_trajectory
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve


def main() -> None:
    scenario = pipeline.load("flying-v-obstacle", overrides={"optimiser.iterations": 30})
    plan = solve(Problem(scenario), progress=False)
    times = scenario.horizon.times
    with tempfile.TemporaryDirectory() as folder:
        for width, height in ((640, 480), (1280, 720)):
            options = dict(stage="plan", width=width, height=height, fps=30)
            started = time.perf_counter()
            frames = sum(1 for _ in render_frames(scenario, plan.positions, times, **options))
            per_frame = (time.perf_counter() - started) / frames
            started = time.perf_counter()
            render_trajectory(scenario, plan.positions, times, path=Path(folder) / "v.mp4",
                              **options)
            video = time.perf_counter() - started
            print(f"{width} x {height}: {frames} frames, {per_frame * 1e3:.1f} ms/frame "
                  f"rendered, {video:.2f} s for the video (render + encode)")


if __name__ == "__main__":
    main()
