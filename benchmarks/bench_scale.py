"""Benchmark: the optimiser at scale, per transport solver, and time to a converged plan.

1. One full-cost iteration at N = 25 (``flying-v-obstacle``, every term) against the paper-style
   loop of ``bench_optimiser.py``, in the same run (target: at least 50x).
2. Per-evaluation time (cost + gradient) and peak memory at N = 25, 100, 400, 1000, 2000
   (S = 100) for the fresh exact solver (every plan solved from scratch, one problem at a time,
   by scipy's ``linear_sum_assignment`` or ``ot.emd``), the exact engine (assignments in one
   native batch by lapx, other weights by the warm-started network simplex) and the Sinkhorn
   mode, on a grid that
   spreads into two rings with the running shape equal to the terminal shape (M = N, the heaviest
   transport load) and congestion. The controls move a little between evaluations, as along an
   optimisation. Each configuration runs in its own process, so its peak RSS is its own.
   Then the seconds the exact engine spends in its plans per evaluation, assignments by lapx's
   batch from scratch against the warm-started network simplex, interleaved along the same
   controls (what sets ``WARM_ASSIGNMENT_AGENTS``).
3. Time to a converged plan for ``pincer-1000``, ``circle-in-circle-1000`` and a 200-agent
   scale problem, by the shipped method (held plans) beside the previous one (plans solved
   at every evaluation), each in its own process within the same budget, with the plan's
   minimum separation (targets: 5 minutes, 4 GB peak RSS and a non-negative separation at
   N = 1000; 10 s at N = 200).
4. Drone shows at N = 25, 200, 1000 (``show-1000``) and 10 000 (``show-10000``): seconds per
   evaluation, evaluations and seconds to a converged plan, and peak RSS, for the shipped method
   (limits as constraints, preconditioned, held plans) beside the previous one (penalties with
   the earlier weights, no preconditioner, plans solved at every evaluation), each in its own
   process with the same time budget (the targets: 60 s up to N = 200, 10 minutes at 1000, an
   hour at 10 000) and the same gtol. At N = 10 000 the previous method is timed over one
   evaluation only (four 10 000 x 10 000 assignments solved afresh).
5. Freed memory reused: seconds, kernel seconds and minor page faults per evaluation (plans held)
   of the shows at N = 1000 and 10 000, inside ``mascot_mj.plan.allocator.reused_heap`` (as a
   solve runs) and outside it (glibc's defaults), each in its own process.

    python benchmarks/bench_scale.py [--quick] [--shows-only [--show-sizes N ...] |
        --convergence-only | --heap-only] [--show-out DIR]

``--quick`` stops the sizes at N = 400 and runs no convergence at N = 1000 and no show beyond
N = 200. ``--show-out DIR`` keeps each shipped-method show plan as a run directory
``DIR/show-N`` (for ``mascot-mj simulate`` and ``check``). ``--show-sizes`` other than the
default writes its own record (``results/scale-shows-25-200-1000.json``), so the hour at
N = 10 000 runs on its own. The machine these figures come from is shared: compare the ratios
within one run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import ot
import torch
from scipy.optimize import linear_sum_assignment

sys.path.insert(0, str(Path(__file__).parent))
from bench_optimiser import iteration_against_paper  # noqa: E402
from record import Record  # noqa: E402

from mascot_mj import metrics, pipeline  # noqa: E402
from mascot_mj.plan import Problem, optimise, solve  # noqa: E402
from mascot_mj.plan.allocator import reused_heap  # noqa: E402
from mascot_mj.plan.transport import (  # noqa: E402
    ExactTransport,
    SinkhornTransport,
    TransportPlan,
    chunks,
    is_assignment,
    squared_distances,
)
from mascot_mj.plan.transport.exact import EMD_MAX_ITERATIONS  # noqa: E402
from mascot_mj.plan.transport.plans import assignment_plan, dense_plan  # noqa: E402
from mascot_mj.scenario import resolve  # noqa: E402

SIZES = (25, 100, 400, 1000, 2000)
ASSIGNMENT_SIZES = (200, 400, 550, 700, 1000)
SOLVERS = ("fresh", "engine", "sinkhorn")
#: Surface gap between ring neighbours of the scale problem (m), agent radius 0.015 m.
RING_SPACING = 0.041
SINKHORN_BLUR = 0.05


def scale_scenario(count: int, *, iterations: int = 600, optimiser: dict | None = None):
    """A grid of ``count`` agents (spacing 0.1 m) spreading into two rings (2/5 inner, 3/5
    outer, neighbours 4.1 cm apart), the running shape equal to the terminal shape, congestion
    at sigma = 0.06 m with its weight scaled by 25 / N (the neighbours each agent sees);
    ``optimiser`` adds to its ``[optimiser]`` table."""
    cols = math.ceil(math.sqrt(count * 1.6))
    while count % cols:
        cols += 1
    inner = round(count * 0.4)
    outer = count - inner
    return resolve({
        "name": f"scale-{count}",
        "agents": {"count": count, "radius": 0.015, "max_accel": 10.0, "start": {
            "layout": "grid", "rows": count // cols, "cols": cols, "spacing": 0.1}},
        "horizon": {"duration": 2.0, "steps": 100, "substeps": 4},
        "terminal": {"shape": {
            "kind": "circle-in-circle", "centre": [0.0, 0.0], "inner_count": inner,
            "outer_count": outer, "inner_radius": max(0.3, inner * RING_SPACING / (2 * math.pi)),
            "outer_radius": max(0.45, outer * RING_SPACING / (2 * math.pi))}},
        "costs": {"terminal_shape": 1000.0, "terminal_velocity": 1000.0, "running_shape": 20.0,
                  "congestion": 2.0 * 25 / count, "congestion_sigma": 0.06, "effort": 1.0},
        "optimiser": {"method": "lbfgs", "iterations": iterations, **(optimiser or {})},
    }, name=f"scale-{count}")


class ScratchTransport:
    """The baseline: every plan solved from scratch, one problem at a time, by scipy's
    ``linear_sum_assignment`` (assignments) or POT's ``ot.emd``, in chunks of bounded memory."""

    name = "exact"

    def plan(self, positions: torch.Tensor, references, *, key: str) -> TransportPlan:
        flat = positions.detach().reshape(-1, *positions.shape[-2:])
        parts = [self._solve(flat[part], references) for part in
                 chunks(len(flat), flat.shape[-2], len(references.weights))]
        return TransportPlan.concatenate(parts, positions.shape[:-2])

    @staticmethod
    def _solve(positions: torch.Tensor, references) -> TransportPlan:
        costs = squared_distances(positions, references.points).cpu().numpy()
        a = np.full(costs.shape[-2], 1.0 / costs.shape[-2])
        if is_assignment(a, references.weights):
            columns = np.array([linear_sum_assignment(cost)[1] for cost in costs])
            value = np.take_along_axis(costs, columns[..., None], axis=-1)[..., 0].mean(axis=-1)
            return assignment_plan(torch.as_tensor(columns), references, value=value)
        plans = np.array([ot.emd(a, references.weights, cost, numItermax=EMD_MAX_ITERATIONS)
                          for cost in costs])
        return dense_plan(plans, references, value=(plans * costs).sum(axis=(-2, -1)))


def _with_solver(problem: Problem, solver: str) -> Problem:
    problem.terminal_transport = ScratchTransport() if solver == "fresh" else ExactTransport()
    problem.running_transport = {
        "fresh": ScratchTransport, "engine": ExactTransport,
        "sinkhorn": lambda: SinkhornTransport(blur=SINKHORN_BLUR, scaling=0.8)}[solver]()
    return problem


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def moving_controls(problem: Problem, evaluations: int):
    """``evaluations`` + 1 controls drifting a little from one to the next, as along an
    optimisation (so only a few plans change between evaluations)."""
    rng = np.random.default_rng(0)
    controls = torch.tensor(rng.normal(scale=1.0, size=problem.shape))
    drift = torch.tensor(rng.normal(scale=1e-3, size=problem.shape))
    return [controls + index * drift for index in range(evaluations + 1)]


class TimedTransport:
    """A transport solver that adds up the seconds its ``plan`` calls take."""

    def __init__(self, transport):
        self.transport, self.name, self.seconds = transport, transport.name, 0.0

    def plan(self, positions, references, *, key):
        start = time.perf_counter()
        try:
            return self.transport.plan(positions, references, key=key)
        finally:
            self.seconds += time.perf_counter() - start


def one_size(count: int, solver: str, evaluations: int) -> dict:
    """Median seconds of an evaluation (cost + gradient) along slowly moving controls."""
    problem = _with_solver(Problem(scale_scenario(count)), solver)
    times = []
    for controls in moving_controls(problem, evaluations):
        parameters = controls.requires_grad_(True)
        start = time.perf_counter()
        total, _, _ = problem.evaluate(parameters)
        total.backward()
        times.append(time.perf_counter() - start)
    # The first evaluation solves everything cold in every mode: report it separately.
    return {"count": count, "solver": solver, "first": times[0],
            "median": statistics.median(times[1:]), "peak_rss_gb": peak_rss_gb()}


def assignment_engines(count: int, evaluations: int) -> dict:
    """Median seconds per evaluation in the exact engine's plans, with assignments solved by
    lapx's batch from scratch or by the warm-started network simplex, interleaved per
    evaluation so that both see the same machine load."""
    problem = Problem(scale_scenario(count))
    engines = {"lapx": count + 1, "warm simplex": 1}  # warm_assignment_agents of each
    engines = {mode: [TimedTransport(ExactTransport(warm_assignment_agents=agents))
                      for _ in range(2)] for mode, agents in engines.items()}
    times = {mode: [] for mode in engines}
    for controls in moving_controls(problem, evaluations):
        for mode, (terminal, running) in engines.items():
            problem.terminal_transport, problem.running_transport = terminal, running
            before = terminal.seconds + running.seconds
            with torch.no_grad():
                problem.evaluate(controls)
            times[mode].append(terminal.seconds + running.seconds - before)
    return {"count": count, **{mode: {"first": values[0], "median": statistics.median(
        values[1:])} for mode, values in times.items()}}


#: The problems of the convergence table (module notes, 3.) and the seconds each may take.
CONVERGENCE_SOLVES = ("scale-200", "pincer-1000", "circle-in-circle-1000")
CONVERGENCE_BUDGET = 300.0
#: The 200-agent problem's method; the 1000-agent scenarios ship theirs (held plans).
SCALE_METHOD = {"plans": "held", "preconditioner": "dynamics", "iterations": 3000}
#: The previous method: every plan solved afresh at every evaluation, plain coordinates and
#: the limits as penalties.
PREVIOUS_METHOD = {"plans": "fresh", "preconditioner": "none", "constraints": "penalty"}


def one_solve(name: str, method: str) -> dict:
    """Solve a problem of :data:`CONVERGENCE_SOLVES` by ``method`` (``shipped`` or
    ``previous``) within :data:`CONVERGENCE_BUDGET`."""
    previous = method == "previous"
    if name == "scale-200":
        scenario = scale_scenario(200, optimiser=PREVIOUS_METHOD if previous else SCALE_METHOD)
    else:
        scenario = pipeline.load(name, overrides={
            f"optimiser.{key}": value for key, value in PREVIOUS_METHOD.items()} if previous
            else None)
    solution = solve(Problem(scenario), progress=False, time_budget=CONVERGENCE_BUDGET)
    return {"name": name, "method": method, "iterations": solution.iterations,
            "evaluations": solution.evaluations, "seconds": solution.wall_seconds,
            "converged": solution.converged, "relative_gradient": solution.relative_gradient,
            "stop": solution.stop_reason, "J": solution.costs["total"],
            "min_separation": metrics.min_separation(solution.positions,
                                                     scenario.agents.radius),
            "peak_rss_gb": peak_rss_gb()}


SHOW_SIZES = (25, 200, 1000, 10000)
#: Seconds each show plan may take (the targets).
SHOW_BUDGETS = {25: 60.0, 200: 60.0, 1000: 600.0, 10000: 3600.0}
#: The previous method: the paper's penalties with the weights the shows had before they held
#: their limits as constraints, plain coordinates and plans solved at every evaluation.
PREVIOUS_SHOW = {"optimiser.constraints": "penalty", "optimiser.preconditioner": "none",
                 "optimiser.plans": "fresh", "costs.separation": 100.0,
                 "costs.speed_limit": 100.0, "costs.accel_limit": 100.0,
                 "costs.altitude": 1000.0}


def show_scenario(count: int, overrides: dict | None = None):
    """``show-1000`` and ``show-10000`` as shipped; below, ``show-1000`` scaled down to
    ``count`` drones (a square-ish take-off grid at 2 m, formations scaled with sqrt(N))."""
    if count in (1000, 10000):
        return pipeline.load(f"show-{count}", overrides=overrides)
    cols = math.ceil(math.sqrt(count * 1.6))
    while count % cols:
        cols += 1
    scale = math.sqrt(count / 1000)
    grid = {"kind": "grid", "rows": count // cols, "cols": cols, "spacing": 2.0,
            "centre": [0.0, 0.0, 0.25]}
    changes = {
        "agents.count": count,
        "agents.start": {"layout": "grid", **{k: v for k, v in grid.items() if k != "kind"}},
        "keyframes": [
            {"time": 40.0, "hold": 4.0, "shape": {
                "kind": "text", "text": "MASCOT", "count": count, "height": 37.0 * scale,
                "centre": [0.0, 0.0, 40.0], "normal": [0.0, -1.0, 0.0]}},
            {"time": 72.0, "hold": 4.0, "shape": {
                "kind": "sphere", "centre": [0.0, 0.0, 40.0], "radius": 20.0 * scale,
                "count": count}},
            {"time": 150.0, "shape": grid}],
        **(overrides or {})}
    return pipeline.load("show-1000", overrides=changes)


def one_show(count: int, method: str, out: str | None) -> dict:
    """Plan one show by ``method`` (``shipped`` or ``previous``) within its budget."""
    from mascot_mj.show.baseline import baseline_controls

    overrides = {} if method == "shipped" else dict(PREVIOUS_SHOW)
    scenario = show_scenario(count, overrides)
    if out is not None and method == "shipped":  # the pipeline builds its own initial guess
        solution = pipeline.optimise(scenario, Path(out) / f"show-{count}", progress=False,
                                     time_budget=SHOW_BUDGETS[count])
        return _show_row(count, method, solution)
    problem = Problem(scenario)
    initial = baseline_controls(scenario)
    if method == "previous" and count >= 10000:
        controls = problem.tensor(initial).requires_grad_(True)
        start = time.perf_counter()
        total, _, _ = problem.evaluate(controls)
        total.backward()
        return {"count": count, "method": method, "per_evaluation": time.perf_counter() - start,
                "peak_rss_gb": peak_rss_gb()}
    solution = solve(problem, initial_controls=initial, progress=False,
                     time_budget=SHOW_BUDGETS[count])
    return _show_row(count, method, solution)


def _show_row(count: int, method: str, solution) -> dict:
    """The figures of one show plan."""
    constraints = solution.constraints or {}
    return {"count": count, "method": method, "evaluations": solution.evaluations,
            "seconds": solution.wall_seconds,
            "per_evaluation": solution.wall_seconds / max(solution.evaluations, 1),
            "converged": solution.converged, "stop": solution.stop_reason,
            "relative_gradient": solution.relative_gradient,
            "violation": constraints.get("violation"), "peak_rss_gb": peak_rss_gb()}


def shows(record: Record, sizes, out: str | None) -> None:
    """The show table (module notes, 4.)."""
    table = record.table("Drone shows: shipped method against the previous one", [
        ("N", "d"), ("method", ""), ("s / evaluation", ".3f"), ("evaluations", "d"),
        ("seconds", ".1f"), ("converged", ""), ("stop", "", 11), ("relative gradient", ".2g"),
        ("violation", ".2g"), ("peak RSS (GB)", ".2f"), ("previous / shipped (s)", ".2f")],
        note="each in its own process, straight-line initial guess, gtol 1e-3 for both, "
        "time budget 60 s (N <= 200), 600 s (1000), 3600 s (10 000); the ratio is of the "
        "seconds per evaluation (at N = 10 000 the previous method is one timed evaluation)")
    for count in sizes:
        rows = {}
        for method in ("shipped", "previous"):
            arguments = ["--show", str(count), method] + (["--show-out", out] if out else [])
            row = _child(*arguments)
            if "error" in row:
                table.remark(f"N = {count} {method} failed: {row['error']}")
                continue
            rows[method] = row
            ratio = (row["per_evaluation"] / rows["shipped"]["per_evaluation"]
                     if method == "previous" and "shipped" in rows else None)
            table.add(count, method, row["per_evaluation"], row.get("evaluations"),
                      row.get("seconds"), row.get("converged"), row.get("stop"),
                      row.get("relative_gradient"), row.get("violation"), row["peak_rss_gb"],
                      ratio)


HEAP_SIZES = (1000, 10000)


def held_evaluations(count: int, reuse: bool, evaluations: int) -> dict:
    """Per evaluation (cost and gradient, plans held) of the ``count``-drone show at its
    straight-line controls: wall and kernel seconds and minor page faults, inside
    :func:`~mascot_mj.plan.allocator.reused_heap` when ``reuse``, after one evaluation that
    grows the heap."""
    from mascot_mj.show.baseline import baseline_controls

    scenario = show_scenario(count)
    problem = Problem(scenario)
    controls = problem.tensor(baseline_controls(scenario))
    plans = problem.evaluate(controls)[2]

    def evaluate():
        variables = controls.clone().requires_grad_(True)
        problem.evaluate(variables, plans=plans)[0].backward()

    with optimise.intra_op_threads(problem), (
            reused_heap() if reuse else contextlib.nullcontext()):
        evaluate()
        before, start = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        for _ in range(evaluations):
            evaluate()
        seconds = (time.perf_counter() - start) / evaluations
        after = resource.getrusage(resource.RUSAGE_SELF)
    return {"count": count, "reuse": reuse, "seconds": seconds,
            "kernel": (after.ru_stime - before.ru_stime) / evaluations,
            "faults": (after.ru_minflt - before.ru_minflt) / evaluations,
            "peak_rss_gb": peak_rss_gb()}


def heap(record: Record, sizes, evaluations: int) -> None:
    """The table of freed memory reused (module notes, 5.)."""
    table = record.table("Freed memory reused: evaluations with and without reused_heap", [
        ("N", "d"), ("reused", ""), ("s / evaluation", ".3f"), ("kernel s", ".3f"),
        ("page faults", ".0f"), ("peak RSS (GB)", ".2f"), ("default / reused", ".2f")],
        note=f"show plans held, straight-line controls, mean of {evaluations} evaluations "
        "after a first; each in its own process, with the solve's torch threads")
    for count in sizes:
        rows = {}
        for reuse in (False, True):
            row = _child("--heap", str(count), "yes" if reuse else "no", "--evaluations",
                         str(evaluations))
            if "error" in row:
                table.remark(f"N = {count} reused = {reuse} failed: {row['error']}")
                continue
            rows[reuse] = row
            ratio = rows[False]["seconds"] / row["seconds"] if reuse and False in rows else None
            table.add(count, reuse, row["seconds"], row["kernel"], row["faults"],
                      row["peak_rss_gb"], ratio)


def _child(*arguments: str) -> dict:
    result = subprocess.run([sys.executable, __file__, *arguments], capture_output=True,
                            text=True, check=False)
    if result.returncode:
        return {"error": result.stderr.strip().splitlines()[-1]}
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="sizes up to 400, no N = 1000 "
                        "convergence runs")
    parser.add_argument("--one", nargs=2, metavar=("N", "SOLVER"), help=argparse.SUPPRESS)
    parser.add_argument("--solve", nargs=2, metavar=("SCENARIO", "METHOD"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--assignments", type=int, metavar="N", help=argparse.SUPPRESS)
    parser.add_argument("--evaluations", type=int, default=5)
    parser.add_argument("--shows-only", action="store_true", help="only the show table")
    parser.add_argument("--convergence-only", action="store_true",
                        help="only the table of time to a converged plan")
    parser.add_argument("--show-sizes", type=int, nargs="+", metavar="N",
                        help=f"show sizes (default {' '.join(map(str, SHOW_SIZES))})")
    parser.add_argument("--show-out", metavar="DIR", help="keep the shipped-method show plans "
                        "as run directories DIR/show-N")
    parser.add_argument("--show", nargs=2, metavar=("N", "METHOD"), help=argparse.SUPPRESS)
    parser.add_argument("--heap-only", action="store_true",
                        help="only the table of freed memory reused")
    parser.add_argument("--heap", nargs=2, metavar=("N", "REUSE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.heap:
        print(json.dumps(held_evaluations(int(args.heap[0]), args.heap[1] == "yes",
                                          args.evaluations)))
        return
    if args.show:
        print(json.dumps(one_show(int(args.show[0]), args.show[1], args.show_out)))
        return
    if args.one:
        print(json.dumps(one_size(int(args.one[0]), args.one[1], args.evaluations)))
        return
    if args.solve:
        print(json.dumps(one_solve(*args.solve)))
        return
    if args.assignments:
        print(json.dumps(assignment_engines(args.assignments, args.evaluations)))
        return

    show_sizes = args.show_sizes or [n for n in SHOW_SIZES if n <= (200 if args.quick else n)]
    heap_sizes = [n for n in HEAP_SIZES if n <= (1000 if args.quick else n)]
    if args.shows_only or args.convergence_only or args.heap_only:  # their own records
        variant = ("shows" if args.shows_only else "convergence" if args.convergence_only
                   else "heap")
        if args.shows_only and tuple(show_sizes) != SHOW_SIZES:  # a record per set of sizes
            variant += "".join(f"-{count}" for count in show_sizes)
        record = Record(__file__, __doc__, variant=variant)
        if args.shows_only:
            shows(record, show_sizes, args.show_out)
        elif args.convergence_only:
            convergence(record, CONVERGENCE_SOLVES)
        else:
            heap(record, heap_sizes, args.evaluations)
        record.write()
        return
    record = Record(__file__, __doc__)
    iteration_against_paper(record, repeats=10 if args.quick else 30)
    sizes = [n for n in SIZES if n <= 400] if args.quick else SIZES
    table = record.table("Per evaluation, by transport solver", [
        ("N", "d"), ("solver", ""), ("first (s)", ".3f"), ("median (s)", ".4f"),
        ("peak RSS (GB)", ".2f"), ("fresh / this", ".1f")],
        note=f"cost and gradient, S = 100, running shape = terminal shape (M = N), congestion; "
        f"median of {args.evaluations} after a cold first one (one at N >= 1000 for fresh); "
        "each configuration in its own process")
    for count in sizes:
        fresh = None
        for solver in SOLVERS:
            # One fresh evaluation at N = 2000 is 101 assignments of 2000 x 2000: time one.
            evaluations = 1 if solver == "fresh" and count >= 1000 else args.evaluations
            row = _child("--one", str(count), solver, "--evaluations", str(evaluations))
            if "error" in row:
                table.remark(f"N = {count} {solver} failed: {row['error']}")
                continue
            fresh = row["median"] if solver == "fresh" else fresh
            table.add(count, solver, row["first"], row["median"], row["peak_rss_gb"],
                      fresh / row["median"] if fresh else None)

    table = record.table("Exact engine's plans: lapx batch against warm simplex", [
        ("N", "d"), ("lapx (s)", ".3f"), ("warm simplex (s)", ".3f"), ("lapx / warm", ".2f")],
        note="seconds in the plans per evaluation, the two interleaved along the same "
        "controls; median after a cold first one")
    for count in [n for n in ASSIGNMENT_SIZES if n <= 400] if args.quick else ASSIGNMENT_SIZES:
        row = _child("--assignments", str(count), "--evaluations",
                     str(min(args.evaluations, 2) if count >= 700 else args.evaluations))
        if "error" in row:
            table.remark(f"N = {count} failed: {row['error']}")
            continue
        lapx, warm = row["lapx"]["median"], row["warm simplex"]["median"]
        table.add(count, lapx, warm, lapx / warm)

    convergence(record, CONVERGENCE_SOLVES[:1] if args.quick else CONVERGENCE_SOLVES)
    shows(record, show_sizes, args.show_out)
    heap(record, heap_sizes, args.evaluations)
    record.write()


def convergence(record: Record, names) -> None:
    """The convergence table (module notes, 3.)."""
    table = record.table("Time to a converged plan: shipped method against the previous one", [
        ("scenario", "", 22), ("method", ""), ("iterations", "d"), ("evaluations", "d"),
        ("seconds", ".1f"), ("converged", ""), ("relative gradient", ".2g"), ("stop", "", 10),
        ("J", ".6g"), ("min separation (m)", ".4f"), ("peak RSS (GB)", ".2f")],
        note=f"each in its own process, budget {CONVERGENCE_BUDGET:.0f} s; shipped: held "
        "plans (scale-200 also preconditioned), previous: plans solved at every evaluation; "
        "targets: 10 s at N = 200, 5 minutes and 4 GB at N = 1000, a non-negative minimum "
        "separation")
    for name in names:
        for method in ("shipped", "previous"):
            row = _child("--solve", name, method)
            if "error" in row:
                table.remark(f"{name} {method} failed: {row['error']}")
                continue
            table.add(name, method, row["iterations"], row["evaluations"], row["seconds"],
                      row["converged"], row["relative_gradient"], row["stop"], row["J"],
                      row["min_separation"], row["peak_rss_gb"])


if __name__ == "__main__":
    main()
