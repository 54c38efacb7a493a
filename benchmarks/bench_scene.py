"""Benchmark: building and compiling the MuJoCo scene as the agent count grows.

For N = 25, 100, 400, 1000, 2000 agents on a square grid (planar, a ring of N reference
markers) prints the median over a few repeats of :func:`~mascot_mj.physics.scene.build_spec`
(agents copied from ``models/agent.xml`` into one spec), of ``MjSpec.compile`` and of both, and
the time per agent, which stays flat when building is linear in N.

    python benchmarks/bench_scene.py
"""

from __future__ import annotations

import math
import statistics
import time

from record import Record

from mascot_mj.physics.scene import build_spec
from mascot_mj.scenario import resolve

COUNTS = (25, 100, 400, 1000, 2000)
REPEATS = 3


def grid_scenario(count: int):
    """``count`` agents on a near-square grid 0.3 m apart moving to a ring of ``count`` points
    as far apart."""
    rows = max(r for r in range(1, math.isqrt(count) + 1) if count % r == 0)
    spacing = 0.3
    return resolve({
        "agents": {"count": count, "start": {"layout": "grid", "rows": rows,
                                             "cols": count // rows, "spacing": spacing}},
        "horizon": {"duration": 2.0, "steps": 100},
        "terminal": {"shape": {"kind": "ring", "radius": spacing * count / (2 * math.pi),
                               "count": count}},
    }, name=f"grid-{count}")


def main() -> None:
    record = Record(__file__, __doc__)
    table = record.table("Scene build and compile", [
        ("N", "d"), ("build (s)", ".4f"), ("compile (s)", ".4f"), ("total (s)", ".4f"),
        ("us per agent", ".1f")], note=f"seconds are medians of {REPEATS} repeats")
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
        table.add(count, build, compiled, total, total / count * 1e6)
    record.write()


if __name__ == "__main__":
    main()
