"""Benchmark: the optimiser at scale, per transport solver, and time to a converged plan.

1. One full-cost iteration at N = 25 (``flying-v-obstacle``, every term) against the paper-style
   loop of ``bench_optimiser.py``, in the same run (target: at least 50x).
2. Per-evaluation time (cost + gradient) and peak memory at N = 25, 100, 400, 1000, 2000
   (S = 100) for the fresh exact solver (every plan solved from scratch), the exact engine
   (plans carried between evaluations, certified by duals) and the Sinkhorn mode, on a grid that
   spreads into two rings with the running shape equal to the terminal shape (M = N, the heaviest
   transport load) and congestion. The controls move a little between evaluations, as along an
   optimisation. Each configuration runs in its own process, so its peak RSS is its own.
3. Time to a converged plan for ``pincer-1000``, ``circle-in-circle-1000`` and a 200-agent
   scale problem (targets: 5 minutes, 4 GB peak RSS; 10 s).

    python benchmarks/bench_scale.py [--quick]

``--quick`` stops the sizes at N = 400 and runs no convergence at N = 1000. The machine these
figures come from is shared: compare the ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_optimiser import adam_iteration, paper_style_cost, time_iterations  # noqa: E402

from mascot_mj import pipeline  # noqa: E402
from mascot_mj.plan import Problem, solve  # noqa: E402
from mascot_mj.plan.transport import ExactTransport, SinkhornTransport  # noqa: E402
from mascot_mj.scenario import resolve  # noqa: E402

SIZES = (25, 100, 400, 1000, 2000)
SOLVERS = ("fresh", "engine", "sinkhorn")
#: Surface gap between ring neighbours of the scale problem (m), agent radius 0.015 m.
RING_SPACING = 0.041
SINKHORN_BLUR = 0.05


def scale_scenario(count: int, *, iterations: int = 600):
    """A grid of ``count`` agents (spacing 0.1 m) spreading into two rings (2/5 inner, 3/5
    outer, neighbours 4.1 cm apart), the running shape equal to the terminal shape, congestion
    at sigma = 0.06 m with its weight scaled by 25 / N (the neighbours each agent sees)."""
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
        "optimiser": {"method": "lbfgs", "iterations": iterations},
    }, name=f"scale-{count}")


def _with_solver(problem: Problem, solver: str) -> Problem:
    problem.terminal_transport = ExactTransport(reuse=solver != "fresh")
    problem.running_transport = {
        "fresh": lambda: ExactTransport(reuse=False), "engine": ExactTransport,
        "sinkhorn": lambda: SinkhornTransport(blur=SINKHORN_BLUR, scaling=0.8)}[solver]()
    return problem


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def one_size(count: int, solver: str, evaluations: int) -> dict:
    """Median seconds of an evaluation (cost + gradient) along slowly moving controls."""
    problem = _with_solver(Problem(scale_scenario(count)), solver)
    rng = np.random.default_rng(0)
    controls = torch.tensor(rng.normal(scale=1.0, size=problem.shape))
    drift = torch.tensor(rng.normal(scale=1e-3, size=problem.shape))
    times = []
    for index in range(evaluations + 1):
        parameters = (controls + index * drift).requires_grad_(True)
        start = time.perf_counter()
        total, _, _ = problem.evaluate(parameters)
        total.backward()
        times.append(time.perf_counter() - start)
    # The first evaluation solves everything cold in every mode: report it separately.
    return {"count": count, "solver": solver, "first": times[0],
            "median": statistics.median(times[1:]), "peak_rss_gb": peak_rss_gb()}


def one_solve(name: str) -> dict:
    scenario = scale_scenario(200) if name == "scale-200" else pipeline.load(name)
    solution = solve(Problem(scenario), progress=False)
    return {"name": name, "iterations": solution.iterations,
            "evaluations": solution.evaluations, "seconds": solution.wall_seconds,
            "stop": solution.stop_reason, "J": solution.costs["total"],
            "peak_rss_gb": peak_rss_gb()}


def _child(*arguments: str) -> dict:
    result = subprocess.run([sys.executable, __file__, *arguments], capture_output=True,
                            text=True, check=False)
    if result.returncode:
        return {"error": result.stderr.strip().splitlines()[-1]}
    return json.loads(result.stdout.strip().splitlines()[-1])


def paper_ratio(repeats: int) -> None:
    scenario = pipeline.load("flying-v-obstacle")
    problem = Problem(scenario)
    controls = torch.tensor(np.random.default_rng(0).normal(scale=1.0, size=problem.shape),
                            requires_grad=True)

    ours = time_iterations(adam_iteration(controls, lambda: problem.evaluate(controls)[0]),
                           repeats)
    baseline = time_iterations(
        adam_iteration(controls, lambda: paper_style_cost(scenario, controls)),
        max(3, repeats // 10))
    print(f"N = 25 full-cost iteration (flying-v-obstacle): ours {ours * 1e3:.2f} ms, "
          f"paper-style {baseline * 1e3:.1f} ms, ratio {baseline / ours:.1f}x (target >= 50x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="sizes up to 400, no N = 1000 "
                        "convergence runs")
    parser.add_argument("--one", nargs=2, metavar=("N", "SOLVER"), help=argparse.SUPPRESS)
    parser.add_argument("--solve", metavar="SCENARIO", help=argparse.SUPPRESS)
    parser.add_argument("--evaluations", type=int, default=5)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one_size(int(args.one[0]), args.one[1], args.evaluations)))
        return
    if args.solve:
        print(json.dumps(one_solve(args.solve)))
        return

    paper_ratio(repeats=10 if args.quick else 30)
    sizes = [n for n in SIZES if n <= 400] if args.quick else SIZES
    print(f"\nper evaluation (cost + gradient), S = 100, M = N running shape, congestion; "
          f"median of {args.evaluations} after a cold first one:")
    print(f"{'N':>5s} {'solver':9s} {'first (s)':>10s} {'median (s)':>11s} {'peak RSS (GB)':>14s}"
          f" {'vs fresh':>9s}")
    for count in sizes:
        fresh = None
        for solver in SOLVERS:
            # One fresh evaluation at N = 2000 is 101 assignments of 2000 x 2000: time one.
            evaluations = 1 if solver == "fresh" and count >= 1000 else args.evaluations
            row = _child("--one", str(count), solver, "--evaluations", str(evaluations))
            if "error" in row:
                print(f"{count:5d} {solver:9s} failed: {row['error']}")
                continue
            fresh = row["median"] if solver == "fresh" else fresh
            ratio = f"{fresh / row['median']:8.1f}x" if fresh else ""
            print(f"{count:5d} {solver:9s} {row['first']:10.3f} {row['median']:11.4f} "
                  f"{row['peak_rss_gb']:14.2f} {ratio:>9s}")

    names = ["scale-200"] + ([] if args.quick else ["pincer-1000", "circle-in-circle-1000"])
    print("\ntime to a converged plan (exact engine, shipped settings; targets: 10 s at 200, "
          "5 min and 4 GB at 1000):")
    print(f"{'scenario':24s} {'iters':>6s} {'evals':>6s} {'seconds':>8s} {'stop':12s} "
          f"{'J':>12s} {'peak RSS (GB)':>14s}")
    for name in names:
        row = _child("--solve", name)
        if "error" in row:
            print(f"{name:24s} failed: {row['error']}")
            continue
        print(f"{name:24s} {row['iterations']:6d} {row['evaluations']:6d} {row['seconds']:8.1f} "
              f"{row['stop']:12s} {row['J']:12.6g} {row['peak_rss_gb']:14.2f}")


if __name__ == "__main__":
    main()
