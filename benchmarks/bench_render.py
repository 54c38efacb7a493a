"""Benchmark: offscreen rendering and encoding speed, and how it grows with the agent count.

1. Renders the plan of ``flying-v-obstacle`` (25 agents, obstacle, trails, caption) with the
   top-down camera at 640 x 480 and 1280 x 720, 30 fps (61 frames), and prints milliseconds per
   frame for rendering alone and seconds for the whole video written with mediapy.
2. Renders straight-line playback (grid to ring, 2 s, 15 fps, trails on, agents coloured in five
   groups) at N = 25 and N = 1000 at 640 x 480 in the same run, and prints ms per frame and the
   ratio: the cost of agents, markers and trails as N grows.

    python benchmarks/bench_render.py
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np
from record import Record

from mascot_mj import pipeline
from mascot_mj.media.render import render_frames, render_trajectory
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve
from mascot_mj.scenario import resolve

COUNTS = (25, 1000)
GROUPS = 5


def grid_to_ring(count: int):
    """A planar scenario of ``count`` agents (radius 0.05 m, grid 0.3 m apart) and straight-line
    positions (S + 1, N, 2) from the grid to a ring of ``count`` points 0.3 m apart."""
    rows = max(r for r in range(1, math.isqrt(count) + 1) if count % r == 0)
    scenario = resolve({
        "agents": {"count": count, "start": {"layout": "grid", "rows": rows,
                                             "cols": count // rows, "spacing": 0.3}},
        "horizon": {"duration": 2.0, "steps": 100},
        "terminal": {"shape": {"kind": "ring", "radius": 0.3 * count / (2 * math.pi),
                               "count": count}},
    }, name=f"grid-to-ring-{count}")
    fraction = np.linspace(0.0, 1.0, scenario.horizon.steps + 1)[:, None, None]
    end = scenario.terminal.placed_shape.points
    return scenario, (1 - fraction) * scenario.agents.start + fraction * end


def per_frame(scenario, positions, **options) -> float:
    """Seconds per frame of rendering ``positions`` (no encoding)."""
    started = time.perf_counter()
    frames = sum(1 for _ in render_frames(scenario, positions, scenario.horizon.times,
                                          **options))
    return (time.perf_counter() - started) / frames


def main() -> None:
    record = Record(__file__, __doc__)
    scenario = pipeline.load("flying-v-obstacle", overrides={"optimiser.iterations": 30})
    plan = solve(Problem(scenario), progress=False)
    times = scenario.horizon.times
    table = record.table("Plan video of flying-v-obstacle", [
        ("size", "", 11), ("ms per frame rendered", ".1f"), ("video: render + encode (s)", ".2f")],
        note="25 agents, obstacle, trails and caption, top-down camera, 30 fps: 61 frames")
    with tempfile.TemporaryDirectory() as folder:
        for width, height in ((640, 480), (1280, 720)):
            options = dict(stage="plan", width=width, height=height, fps=30)
            frame = per_frame(scenario, plan.positions, **options)
            started = time.perf_counter()
            render_trajectory(scenario, plan.positions, times, path=Path(folder) / "v.mp4",
                              **options)
            table.add(f"{width} x {height}", frame * 1e3, time.perf_counter() - started)
    table = record.table("Rendering cost against the agent count", [
        ("N", "d"), ("ms per frame", ".1f"), (f"this / N = {COUNTS[0]}", ".1f")],
        note=f"straight lines from a grid to a ring, 640 x 480, 15 fps, trails on, agents "
        f"coloured in {GROUPS} groups")
    costs = {}
    for count in COUNTS:
        scenario, positions = grid_to_ring(count)
        assignment = np.tile(np.arange(count) % GROUPS, (len(positions), 1))
        costs[count] = per_frame(scenario, positions, stage="plan", assignment=assignment,
                                 fps=15)
        table.add(count, costs[count] * 1e3, costs[count] / costs[COUNTS[0]])
    record.write()


if __name__ == "__main__":
    main()
