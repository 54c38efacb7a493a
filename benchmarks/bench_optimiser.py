"""Benchmark: one optimiser iteration (cost, gradient, step) against a paper-style baseline.

The baseline is written here, independently of the package: a Python loop over control steps
and substeps, ``ot.emd2`` on torch tensors once per step for the running shape, and the
congestion kernel per step (vectorised over agent pairs within the step). Both are timed in the
same run on the full cost of ``flying-v-obstacle`` (N = 25, S = 100: terminal shape with mean
placement, terminal mean, terminal velocity, effort, running shape, congestion, obstacle), after
checking that they give the same J at the same controls, both with the torch thread count a
solve of this problem uses. Then the two small kernels the evaluation rests on (squared
norms, pairwise squared distances) against the plain torch forms they replaced, the time to a
converged plan for every shipped scenario up to 50 agents, the three methods on the
terminal-only scenarios, and the cold solve (``plan.wall_seconds`` of a fresh ``mascot-mj
optimise`` process) with the whole process's wall time.

    python benchmarks/bench_optimiser.py [--repeats 30] [--skip-cold]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import ot
import torch
from record import Record

from mascot_mj import pipeline
from mascot_mj.plan import optimise
from mascot_mj.plan.costs import OBSTACLE_SHARPNESS, Problem
from mascot_mj.plan.optimise import solve
from mascot_mj.resources import shipped_scenarios

SCENARIO = "flying-v-obstacle"
PAPER_SCENARIOS = ("circle-in-circle", "split", "flying-v", "pincer", "pincer-congestion",
                   "flying-v-obstacle")
TERMINAL_ONLY = ("circle-in-circle", "split")
#: Shipped scenarios up to this many agents are solved to convergence here.
PAPER_SCALE_AGENTS = 50
#: The columns of a solve's row (:func:`solve_row`), after a label column.
SOLVE_COLUMNS = [("method", ""), ("iterations", "d"), ("evaluations", "d"), ("seconds", ".2f"),
                 ("ms per iteration", ".2f"), ("stop", "", 10), ("relative gradient", ".1e"),
                 ("converged", "", 9), ("J", ".6g")]


def paper_style_cost(scenario, controls: torch.Tensor) -> torch.Tensor:
    """The full MASCOT cost the way the paper's loop computes it, one step at a time."""
    horizon, costs, agents = scenario.horizon, scenario.costs, scenario.agents
    h = horizon.timestep
    count = agents.count
    a = torch.full((count,), 1.0 / count, dtype=torch.float64)

    def centred_references(shape):
        points = torch.tensor(shape.points)
        weights = torch.tensor(shape.weights)
        return points - weights @ points, weights

    running_points, running_weights = centred_references(scenario.running.shape)
    terminal_points, terminal_weights = centred_references(scenario.terminal.shape)
    x = torch.tensor(agents.start)
    v = torch.zeros_like(x)
    total = torch.zeros((), dtype=torch.float64)
    for step in range(horizon.steps):
        u = controls[step]
        total = total + costs.effort * horizon.dt * 0.5 * (u ** 2).sum()
        for _ in range(horizon.substeps):
            v = v + h * u
            x = x + h * v
        y = x - x.mean(dim=0)
        running = ot.emd2(a, running_weights, ot.dist(y, running_points))
        total = total + costs.running_shape * horizon.dt * running
        gaps = ((x[:, None] - x[None]) ** 2).sum(dim=-1)
        congestion = torch.exp(-gaps / (2 * costs.congestion_sigma ** 2)).sum() - count
        total = total + costs.congestion * horizon.dt * congestion
        beta = OBSTACLE_SHARPNESS / costs.obstacle_margin
        for obstacle in scenario.obstacles:
            gap = torch.linalg.vector_norm(x - torch.tensor(obstacle.centre), dim=1) \
                - obstacle.size["radius"] - agents.radius
            soft = torch.nn.functional.softplus(beta * (costs.obstacle_margin - gap)) / beta
            total = total + costs.obstacle * horizon.dt * (soft ** 2).sum()
    y = x - x.mean(dim=0)
    total = total + costs.terminal_shape * ot.emd2(a, terminal_weights,
                                                   ot.dist(y, terminal_points))
    total = total + costs.terminal_mean * ((x.mean(dim=0) - torch.tensor(
        scenario.terminal.mean_target)) ** 2).sum()
    total = total + costs.terminal_velocity * 0.5 * (v ** 2).sum(dim=1).mean()
    return total


def time_iterations(step, repeats: int) -> float:
    """Median seconds of ``step()`` over ``repeats`` calls after two warm-up calls."""
    step(), step()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def adam_iteration(controls: torch.Tensor, cost_function):
    """One optimiser iteration to time: the cost, its gradient and an Adam step on ``controls``."""
    optimiser = torch.optim.Adam([controls], lr=1e-3)

    def step():
        optimiser.zero_grad()
        cost_function().backward()
        optimiser.step()
    return step


def iteration_against_paper(record: Record, repeats: int) -> None:
    """Check that ours and the paper-style loop give the same J on ``flying-v-obstacle``, then
    time one iteration of each (median of ``repeats``, a tenth of them for the slow baseline)
    with the torch thread count a solve of this problem uses."""
    scenario = pipeline.load(SCENARIO)
    problem = Problem(scenario)
    controls = torch.tensor(np.random.default_rng(0).normal(scale=1.0, size=problem.shape),
                            requires_grad=True)
    ours, _, _ = problem.evaluate(controls)
    baseline = paper_style_cost(scenario, controls)
    relative = abs(ours.item() - baseline.item()) / abs(baseline.item())
    table = record.table("Same cost at the same controls", [
        ("scenario", "", 18), ("N", "d"), ("S", "d"), ("substeps", "d"), ("J ours", ".12g"),
        ("J paper-style", ".12g"), ("relative difference", ".1e")],
        note="random controls; the iterations are timed only when the relative "
        "difference is below 1e-9")
    table.add(SCENARIO, scenario.agents.count, scenario.horizon.steps, scenario.horizon.substeps,
              ours.item(), baseline.item(), relative)
    if relative >= 1e-9:
        raise SystemExit("the two costs disagree; the timing comparison would be meaningless")

    baseline_repeats = max(3, repeats // 10)
    with optimise.intra_op_threads(problem):
        ours_seconds = time_iterations(
            adam_iteration(controls, lambda: problem.evaluate(controls)[0]), repeats)
        baseline_seconds = time_iterations(
            adam_iteration(controls, lambda: paper_style_cost(scenario, controls)),
            baseline_repeats)
    table = record.table("One iteration against the paper-style loop", [
        ("ours (ms)", ".2f"), ("paper-style (ms)", ".1f"), ("paper-style / ours", ".1f")],
        note=f"cost, gradient and Adam step; medians of {repeats} (paper-style: "
        f"{baseline_repeats}) after two warm-up calls; target: at least 50")
    table.add(ours_seconds * 1e3, baseline_seconds * 1e3, baseline_seconds / ours_seconds)


#: Shapes (batch, N, d) of the small-kernel table: a running shape of flying-v-obstacle, a
#: 1000-drone show's path.
KERNEL_SHAPES = ((100, 25, 2), (300, 1000, 3))
#: Shapes (batch, N, d) of the pairwise distances timed: the congestion kernels at N = 25, 200.
PAIRWISE_SHAPES = ((100, 25, 2), (100, 200, 2))


def small_kernels(record: Record, repeats: int) -> None:
    """The two rewrites the evaluation rests on, each against the plain torch form it replaced,
    in the same run: squared norms as a product with ones (bitwise the same sum) against
    ``.sum(dim=-1)``, forward and backward; and the congestion's pairwise squared distances as
    one product of lifted points against a product plus a broadcast sum of the norms."""
    from mascot_mj.plan.costs import _pairwise_squared_distances
    from mascot_mj.plan.transport import squared_distances, squared_norms

    table = record.table("Small kernels against the plain torch form", [
        ("kernel", "", 20), ("shape", "", 16), ("plain (us)", ".1f"), ("ours (us)", ".1f"),
        ("plain / ours", ".2f")],
        note=f"medians of {repeats} after two warm-up calls, one torch thread")
    rng = np.random.default_rng(0)
    for shape in KERNEL_SHAPES:
        vectors = torch.tensor(rng.normal(size=shape), requires_grad=True)
        plain, ours = (time_iterations(lambda norms=norms, v=vectors: norms(v).sum().backward(),
                                       repeats)
                       for norms in (lambda v: (v ** 2).sum(dim=-1), squared_norms))
        table.add("squared norms", "x".join(map(str, shape)), plain * 1e6, ours * 1e6,
                  plain / ours)
    for shape in PAIRWISE_SHAPES:
        points = torch.tensor(rng.normal(size=shape))
        plain = time_iterations(lambda p=points: squared_distances(p, p), repeats)
        ours = time_iterations(lambda p=points: _pairwise_squared_distances(p), repeats)
        table.add("pairwise distances", "x".join(map(str, shape)), plain * 1e6, ours * 1e6,
                  plain / ours)


def solve_row(solution) -> tuple:
    """A solve's figures in the order of :data:`SOLVE_COLUMNS`."""
    return (solution.method, solution.iterations, solution.evaluations, solution.wall_seconds,
            solution.wall_seconds / max(solution.iterations, 1) * 1e3, solution.stop_reason,
            solution.relative_gradient, solution.converged, solution.costs["total"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--skip-cold", action="store_true",
                        help="skip the fresh-process solves")
    args = parser.parse_args()
    record = Record(__file__, __doc__)
    iteration_against_paper(record, args.repeats)
    with optimise.intra_op_threads(Problem(pipeline.load(SCENARIO))):
        small_kernels(record, max(args.repeats, 30))

    table = record.table("Time to a converged plan", [("scenario", "", 22), *SOLVE_COLUMNS],
                         note=f"every shipped scenario up to {PAPER_SCALE_AGENTS} agents, "
                         "shipped settings, solved in this process")
    warm = {}
    for name in shipped_scenarios():
        scenario = pipeline.load(name)
        if scenario.agents.count > PAPER_SCALE_AGENTS:
            continue  # bench_scale.py, bench_show.py and bench_tracking.py time the large ones
        solution = solve(Problem(scenario), progress=False)
        warm[name] = solution.wall_seconds
        table.add(name, *solve_row(solution))

    table = record.table("Methods on the terminal-only scenarios", [
        ("scenario", "", 16), *SOLVE_COLUMNS, ("J / J of L-BFGS - 1", "+.1e")],
        note="each method with its default settings")
    for name in TERMINAL_ONLY:
        best = None
        for method in ("lbfgs", "gd", "adam"):
            solution = solve(Problem(pipeline.load(name, overrides={
                "optimiser.method": method})), progress=False)
            best = best or solution.costs["total"]
            table.add(name, *solve_row(solution), solution.costs["total"] / best - 1)

    if not args.skip_cold:
        cold_solves(record, warm)
    record.write()


def cold_solves(record: Record, warm: dict[str, float]) -> None:
    """``mascot-mj optimise NAME`` in fresh processes: the report's solve time, the same solve
    warm in this process (the difference is the one-off toll of a fresh process), and the whole
    process's wall time (imports, scenario, solve, writing)."""
    table = record.table("Cold solves", [
        ("scenario", "", 18), ("plan.wall_seconds", ".2f"), ("warm here (s)", ".2f"),
        ("process (s)", ".2f"), ("stop", "")],
        note="`mascot-mj optimise NAME --out DIR --quiet`, each in a fresh process")
    command = [sys.executable, "-m", "mascot_mj"]
    for name in PAPER_SCENARIOS:
        with tempfile.TemporaryDirectory() as out:
            started = time.perf_counter()
            subprocess.run([*command, "optimise", name, "--out", out, "--quiet"], check=True,
                           stdout=subprocess.DEVNULL)
            process = time.perf_counter() - started
            plan = json.loads((Path(out) / "report.json").read_text())["plan"]
        table.add(name, plan["wall_seconds"], warm[name], process, plan["stop_reason"])


if __name__ == "__main__":
    main()
