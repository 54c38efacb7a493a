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

from mascot_mj import pipeline
from mascot_mj.plan.costs import Problem
from mascot_mj.show import baseline, safety


def _timed(label: str, function, *args, **kwargs):
    started = time.perf_counter()
    result = function(*args, **kwargs)
    print(f"{label:34s} {time.perf_counter() - started:8.2f} s")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="show-100")
    parser.add_argument("--iterations", type=int)
    args = parser.parse_args()
    overrides = {} if args.iterations is None else {"optimiser.iterations": args.iterations}
    scenario = _timed("load (shapes, checks)", pipeline.load, args.scenario,
                      overrides=overrides)
    horizon = scenario.horizon
    print(f"{scenario.name}: N = {scenario.agents.count}, S = {horizon.steps}, "
          f"T = {horizon.duration:g} s, {len(scenario.keyframes)} keyframes, "
          f"{scenario.optimiser.method} x {scenario.optimiser.iterations}")
    problem = Problem(scenario)
    controls = problem.tensor(baseline.baseline_controls(scenario)).requires_grad_(True)

    def evaluation():
        total, _, _ = problem.evaluate(controls)
        total.backward()

    _timed("cost + gradient (one evaluation)", evaluation)
    with tempfile.TemporaryDirectory() as out:
        solution = _timed("optimise", pipeline.optimise, scenario, out, progress=False)
        print(f"  {solution.iterations} iterations, {solution.evaluations} evaluations, "
              f"stop: {solution.stop_reason}")
        _timed("MuJoCo replay", pipeline.replay_plan, out)
        _timed("tracking", pipeline.track_plan, out, progress=False)
        report = _timed("safety check", pipeline.check_safety, out)
    print("safety:", "all limits pass" if report["pass"] else
          "FAIL " + ", ".join(report["failures"]))
    plan, line = report["comparison"]["plan"], report["comparison"]["baseline"]
    print(f"{'':16s} {'plan':>10s} {'baseline':>10s} {'plan/baseline':>14s}")
    for key in ("min_distance", "max_accel", "effort", "max_speed_xy", "max_speed_z"):
        if key in plan:
            print(f"{key:16s} {plan[key]:10.4g} {line[key]:10.4g} {plan[key] / line[key]:14.3f}")
    reference = safety.show_figures(scenario, baseline.straight_line_baseline(scenario))
    assert reference == line  # the report's baseline is the one defined here


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
