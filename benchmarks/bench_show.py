"""Benchmark: a drone show planned, simulated, tracked and checked, against the straight-line
baseline on the same keyframes.

Prints the time of each stage (load, one cost + gradient evaluation, optimise, MuJoCo replay,
tracking, safety check), the safety verdict, and the plan's minimum distance, largest
acceleration and effort next to the baseline's (measured in the same run). ``--iterations``
caps the optimiser for a short run; the shipped value is the default. Rendering is timed by
``bench_render.py``.

    python benchmarks/bench_show.py [--scenario show-100|show-500] [--iterations N]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch
from record import Record, Table

from mascot_mj import pipeline
from mascot_mj.plan.costs import Problem
from mascot_mj.show import baseline, safety


def _timed(stages: Table, label: str, function, *args, **kwargs):
    started = time.perf_counter()
    result = function(*args, **kwargs)
    stages.add(label, time.perf_counter() - started)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="show-100")
    parser.add_argument("--iterations", type=int)
    args = parser.parse_args()
    overrides = {} if args.iterations is None else {"optimiser.iterations": args.iterations}
    record = Record(__file__, __doc__)
    stages = record.table("Stages", [("stage", "", 32), ("seconds", ".2f")])
    scenario = _timed(stages, "load (shapes, checks)", pipeline.load, args.scenario,
                      overrides=overrides)
    problem = Problem(scenario)
    controls = problem.tensor(baseline.baseline_controls(scenario)).requires_grad_(True)

    def evaluation():
        total, _, _ = problem.evaluate(controls)
        total.backward()

    _timed(stages, "cost + gradient (one evaluation)", evaluation)
    with tempfile.TemporaryDirectory() as out:
        solution = _timed(stages, "optimise", pipeline.optimise, scenario, out, progress=False)
        _timed(stages, "MuJoCo replay", pipeline.replay_plan, out)
        _timed(stages, "tracking", pipeline.track_plan, out, progress=False)
        report = _timed(stages, "safety check", pipeline.check_safety, out)

    horizon = scenario.horizon
    table = record.table("The show", [
        ("scenario", "", 10), ("N", "d"), ("S", "d"), ("T (s)", "g"), ("keyframes", "d"),
        ("method", ""), ("iteration cap", "d"), ("iterations", "d"), ("evaluations", "d"),
        ("stop", "", 10), ("safety", "")])
    table.add(scenario.name, scenario.agents.count, horizon.steps, horizon.duration,
              len(scenario.keyframes), scenario.optimiser.method, scenario.optimiser.iterations,
              solution.iterations, solution.evaluations, solution.stop_reason,
              "all limits pass" if report["pass"] else "FAIL " + ", ".join(report["failures"]))

    plan, line = report["comparison"]["plan"], report["comparison"]["baseline"]
    reference = safety.show_figures(scenario, baseline.straight_line_baseline(scenario))
    assert reference == line  # the report's baseline is the one defined here
    table = record.table("Plan against the straight-line baseline", [
        ("figure", "", 14), ("plan", ".4g"), ("baseline", ".4g"), ("plan / baseline", ".3f")],
        note="the safety report's figures of the plan and of straight lines between "
        "the same keyframes")
    for key in ("min_distance", "max_accel", "effort", "max_speed_xy", "max_speed_z"):
        if key in plan:
            table.add(key, plan[key], line[key], plan[key] / line[key])
    record.write()


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
