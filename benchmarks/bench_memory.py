"""Benchmark: the loader's memory estimate against the measured peak of optimise + replay.

Each case runs in a fresh interpreter (peak resident memory, ``ru_maxrss``, only grows): the
scenario is loaded, optimised for a few iterations through the pipeline (plan, report and the
per-step assignment included) and replayed in MuJoCo. The estimate should sit above the measured
peak (it refuses problems that do not fit) without being wildly above it.

    python benchmarks/bench_memory.py
"""

from __future__ import annotations

import json
import subprocess
import sys

from record import Record

CASES = {
    "N=400 ring, S=40, congestion, lbfgs": {
        "agents.count": 400, "grid": (20, 20), "ring": 400, "steps": 40, "congestion": 1.0,
        "method": "lbfgs"},
    "N=1000 split, S=100, adam": {
        "agents.count": 1000, "grid": (25, 40), "ring": None, "steps": 100, "congestion": 0.0,
        "method": "adam"},
    "N=600 ring, S=60, substeps 10": {
        "agents.count": 600, "grid": (20, 30), "ring": 600, "steps": 60, "congestion": 0.0,
        "method": "adam", "substeps": 10},
}

CHILD = r"""
import json, resource, sys, tempfile
from mascot_mj import pipeline
from mascot_mj.scenario import memory, resolve
case = json.loads(sys.argv[1])
rows, cols = case["grid"]
shape = ({"kind": "ring", "centre": [0.0, 0.0], "radius": 0.05 * case["ring"] / 2,
          "count": case["ring"]} if case["ring"] else
         {"kind": "points", "points": [[30.0, 10.0], [30.0, -10.0]], "weights": [0.4, 0.6]})
raw = {"agents": {"count": case["agents.count"],
                  "start": {"layout": "grid", "rows": rows, "cols": cols, "spacing": 0.2}},
       "horizon": {"duration": 2.0, "steps": case["steps"], "substeps": case.get("substeps", 1)},
       "terminal": {"shape": shape},
       "costs": {"congestion": case["congestion"]},
       "optimiser": {"method": case["method"], "iterations": 3}}
scenario = resolve(raw)
size = memory.ProblemSize(agents=scenario.agents.count,
                          terminal_points=len(scenario.terminal.shape.points), running_points=0,
                          steps=case["steps"], substeps=case.get("substeps", 1), dimension=2,
                          dtype_bytes=8, obstacles=0,
                          costed=("congestion",) if case["congestion"] > 0 else (),
                          method=case["method"], history_size=20)
estimate = memory.peak_bytes(size)["total"]
out = tempfile.mkdtemp()
pipeline.optimise(scenario, out, progress=False)
pipeline.replay_plan(out)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"estimate": estimate, "peak": peak}))
"""


def main() -> None:
    record = Record(__file__, __doc__)
    table = record.table("Estimate against measured peak", [
        ("case", "", 36), ("estimate (MB)", ".0f"), ("measured peak (MB)", ".0f"),
        ("estimate / measured", ".2f")], note="peak resident memory (`ru_maxrss`) of a fresh "
        "interpreter that loads, optimises for 3 iterations and replays the case")
    for name, case in CASES.items():
        result = subprocess.run([sys.executable, "-c", CHILD, json.dumps(case)],
                                capture_output=True, text=True, check=True)
        figures = json.loads(result.stdout.strip().splitlines()[-1])
        table.add(name, figures["estimate"] / 1e6, figures["peak"] / 1e6,
                  figures["estimate"] / figures["peak"])
    record.write()


if __name__ == "__main__":
    main()
