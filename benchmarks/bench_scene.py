"""Benchmark: building and compiling the MuJoCo scene as the agent count grows.

For N = 25, 100, 400, 1000, 2000 agents on a square grid (planar, a ring of N reference
markers) prints the median over a few repeats of :func:`~mascot_mj.physics.scene.build_spec`
(agents copied from ``models/agent.xml`` into one spec), of ``MjSpec.compile`` and of both, and
the time per agent, which stays flat when building is linear in N. The README quotes the
quadratic ``MjSpec.attach`` route this replaced, measured by running this file on that code.

    python benchmarks/bench_scene.py
"""

from __future__ import annotations

import math
import statistics
import time

from mascot_mj.physics.scene import build_spec
from mascot_mj.scenario import resolve

COUNTS = (25, 100, 400, 1000, 2000)
REPEATS = 3


def grid_scenario(count: int):
    """``count`` agents on a near-square grid 0.3 m apart moving to a ring of ``count`` points."""
    rows = max(r for r in range(1, math.isqrt(count) + 1) if count % r == 0)
    spacing = 0.3
    return resolve({
        "agents": {"count": count, "start": {"layout": "grid", "rows": rows,
                                             "cols": count // rows, "spacing": spacing}},
        "horizon": {"duration": 2.0, "steps": 100},
        "terminal": {"shape": {"kind": "ring", "radius": spacing * count // rows,
                               "count": count}},
    }, name=f"grid-{count}")


def main() -> None:
    print(f"{'N':>6s} {'build s':>9s} {'compile s':>10s} {'total s':>9s} {'us/agent':>9s}")
    for count in COUNTS:
        scenario = grid_scenario(count)
        builds, compiles = [], []
        for _ in range(REPEATS):
            started = time.perf_counter()
            spec = build_spec(scenario)
            built = time.perf_counter()
            spec.compile()
            builds.append(built - started)
            compiles.append(time.perf_counter() - built)
        build, compiled = statistics.median(builds), statistics.median(compiles)
        total = build + compiled
        print(f"{count:6d} {build:9.4f} {compiled:10.4f} {total:9.4f} {total / count * 1e6:9.1f}")


if __name__ == "__main__":
    main()
