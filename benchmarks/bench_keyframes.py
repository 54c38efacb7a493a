"""Benchmark: shows of many keyframes, loaded and costed, against the per-keyframe loop.

64 agents fly through 100, 1000 and 10 000 keyframes, one every two control steps, every third
held for a step. Two families of formations: rings of 64 points (one point per agent, so each
keyframe is an assignment; the keyframes are matched in one native batch) and rings of 8 points
(8 agents per point: network-simplex problems, matched in one call). For each show this prints

* the load time (``resolve``: the loader's per-keyframe tables, then the formation checks), the
  checks alone, and the same checks one keyframe at a time (``assess`` and ``reach`` per
  keyframe, as the loader used to run them), with their ratio;
* the seconds per evaluation of the objective and its gradient (median of ``--repeats``, after
  one evaluation that warms the solvers' carried plans), and the same objective summed one
  keyframe at a time (each matched by its own transport call, its state picked from the path
  alone; one evaluation after the warm-up, as it takes minutes at 10 000 keyframes), with their
  ratio. Both are checked to agree to 1e-12.

A show may hold 100 000 points in all (``scenario.load.MAX_POINTS``): 10 000 keyframes of 64
points exceed it, so that row lifts the limit for this benchmark and is marked so.

    python benchmarks/bench_keyframes.py [--sizes 100 1000 10000] [--repeats 3]

The machine these figures come from is shared: compare the ratios within one run.
"""

from __future__ import annotations

import argparse
import statistics
import time
from unittest import mock

import numpy as np
import torch
from record import Record, Table

from mascot_mj.plan.costs import Problem
from mascot_mj.plan.transport import ExactTransport, References
from mascot_mj.scenario import feasibility, load, resolve

AGENTS = 64
#: Points per keyframe of each family.
FAMILIES = {"assignment": AGENTS, "8 points": 8}


def show(keyframes: int, points: int) -> dict:
    """A 3D show of ``keyframes`` rings of ``points`` points around moving centres."""
    frames = [{"time": 0.2 * (k + 1), "hold": 0.1 if k % 3 == 0 and k < keyframes - 1 else 0.0,
               "shape": {"kind": "ring", "centre": [3 * np.cos(k), 3 * np.sin(k), 10.0],
                         "radius": 12.0, "count": points}}
              for k in range(keyframes)]
    return {"dimension": 3, "agents": {"count": AGENTS, "radius": 0.25, "max_accel": 6.0,
                                       "start": {"layout": "grid", "rows": 8, "cols": 8,
                                                 "spacing": 2.0, "centre": [0, 0, 0.25]}},
            "horizon": {"duration": 0.2 * keyframes, "steps": 2 * keyframes},
            "costs": {"terminal_shape": 1.0, "terminal_velocity": 1.0, "effort": 0.01,
                      "keyframe_hold": 1.0},
            "keyframes": frames}


def checks_one_at_a_time(scenario) -> None:
    """The formation checks of every keyframe, one keyframe at a time."""
    starts = feasibility.cKDTree(scenario.agents.start)
    for keyframe in scenario.keyframes:
        shape = keyframe.placed_shape
        feasibility.assess(shape.points, shape.weights, count=AGENTS,
                           radius=scenario.agents.radius)
        feasibility.reach(shape.points, shape.weights, starts,
                          max_accel=scenario.agents.max_accel, time=keyframe.time,
                          dt=scenario.horizon.dt)


class KeyframeLoop:
    """The show's objective (keyframe shapes, holds, terminal velocity, effort) summed one
    keyframe at a time, each keyframe's state picked from the path and matched alone."""

    def __init__(self, problem: Problem):
        self.problem, self.engine = problem, ExactTransport()
        self.references = [References(problem.tensor(k.shape.points), k.shape.weights,
                                      centre=False, normalise=False,
                                      spread=float(k.shape.weights @ (k.shape.points ** 2)
                                                   .sum(axis=1)))
                           for k in problem.scenario.keyframes]

    def __call__(self, controls: torch.Tensor) -> torch.Tensor:
        problem, costs = self.problem, self.problem.costs
        positions, velocities = problem.rollout(controls)
        total = costs.effort * problem.dt * 0.5 * (controls ** 2).sum() + (
            costs.terminal_velocity * 0.5 * (velocities[-1] ** 2).sum(dim=-1).mean())
        for k, keyframe in enumerate(problem.scenario.keyframes):
            state = positions[keyframe.step]
            total = total + costs.terminal_shape * problem.match(
                state, self.references[k], key=f"keyframe{k}", transport=self.engine).cost
            if keyframe.hold_steps:
                hold = velocities[keyframe.step:keyframe.step + keyframe.hold_steps + 1]
                total = total + costs.keyframe_hold * 0.5 * (hold ** 2).sum(dim=-1).mean(
                    dim=-1).sum()
        return total


def seconds_per_evaluation(objective, controls: torch.Tensor, repeats: int
                           ) -> tuple[float, float, torch.Tensor]:
    """Median seconds of value + gradient over ``repeats`` after one warm-up; the last value
    and gradient."""
    times = []
    for _ in range(repeats + 1):
        started = time.perf_counter()
        value = objective(controls)
        (gradient,) = torch.autograd.grad(value, controls)
        times.append(time.perf_counter() - started)
    return statistics.median(times[1:]), value.item(), gradient


def row(table: Table, family: str, keyframes: int, repeats: int) -> None:
    points = FAMILIES[family]
    lifted = keyframes * points > load.MAX_POINTS
    document = show(keyframes, points)
    with mock.patch.object(load, "MAX_POINTS", max(load.MAX_POINTS, keyframes * points)):
        started = time.perf_counter()
        scenario = resolve(document)
        loaded = time.perf_counter() - started
    started = time.perf_counter()
    feasibility.formations(scenario)
    checks = time.perf_counter() - started
    started = time.perf_counter()
    checks_one_at_a_time(scenario)
    looped_checks = time.perf_counter() - started
    problem = Problem(scenario)
    controls = problem.tensor(np.random.default_rng(0).normal(scale=0.1, size=problem.shape)
                              ).requires_grad_(True)
    batched, value, gradient = seconds_per_evaluation(lambda u: problem.evaluate(u)[0],
                                                      controls, repeats)
    looped, loop_value, loop_gradient = seconds_per_evaluation(KeyframeLoop(problem), controls,
                                                               1)
    assert abs(value - loop_value) <= 1e-12 * abs(loop_value)
    assert (gradient - loop_gradient).abs().max() <= 1e-12 * loop_gradient.abs().max()
    label = f"{family}{' (limit lifted)' if lifted else ''}"
    table.add(label, keyframes, loaded, checks, looped_checks, looped_checks / checks, batched,
              looped, looped / batched)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    record = Record(__file__, __doc__)
    table = record.table("Shows of many keyframes against the per-keyframe loop", [
        ("family", "", 25), ("keyframes", "d"), ("load (s)", ".2f"), ("checks (s)", ".3f"),
        ("looped checks (s)", ".3f"), ("checks: looped / batched", ".1f"),
        ("evaluation (s)", ".3f"), ("looped evaluation (s)", ".3f"),
        ("evaluation: looped / batched", ".1f")],
        note=f"{AGENTS} agents; an evaluation is the objective and its gradient, the median of "
        f"{args.repeats} after a warm-up (the looped one: one after its warm-up); looped = one "
        "keyframe at a time, measured in the same run")
    for family in FAMILIES:
        for keyframes in args.sizes:
            row(table, family, keyframes, args.repeats)
    record.write()


if __name__ == "__main__":
    torch.set_num_threads(1)
    main()
