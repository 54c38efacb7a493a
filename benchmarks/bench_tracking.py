"""Benchmark: what each part of the tracking loop buys, and the loop in real time.

Part 1 (``--parts``), for every shipped scenario with disturbances: the undisturbed plan's
terminal shape EMD, then the plan run among the disturbances open loop, tracked (divergence
re-solves + feedback), receding-horizon, with feedback alone (``tracking.max_resolves = 0``) and
with re-solves alone (gains 0), each as EMD and as a ratio to the undisturbed plan's; the re-solve
count and wall time; and the iterations of the first re-solve warm-started against a cold solve
of the same remaining problem.

Part 2 (default), the loop in real time, on the four disturbed scenarios and flying-v-100-gusts:
``latency = "none"`` (the simulation waits for every re-solve, the comparison) against
``latency = "wall"`` (the plan in force runs while a re-solve computes; it takes over when its
measured wall time has elapsed in simulated time) with ``tracking.solve_budget = --budget``, and
optionally a receding ``tracking.horizon``. Printed per run: latency mode, re-solves (dropped),
worst latency in control steps, the largest compute / simulated ratio of a re-solve
(``max_resolve_seconds_per_simulated_second``) and the total (``real_time_ratio``), the terminal
EMD and its ratio to the undisturbed plan's, agent-agent contacts, agents that touched a hidden
obstacle and the deepest penetration; then the targets of issue 10 that apply to each run, met
or not, and the hidden obstacles each run discovered.

Wall-clock figures depend on the machine's load: compare runs of one invocation only.

    python benchmarks/bench_tracking.py [--parts] [--budget 0.2] [--horizon 0.6] [--no-baseline]
                                        [NAME ...]
"""

from __future__ import annotations

import argparse

from record import Record

from mascot_mj import metrics, pipeline
from mascot_mj.physics.track import track, tracking_report
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve
from mascot_mj.resources import shipped_scenarios

VARIANTS = {
    "open loop": ({}, "open-loop"),
    "tracked": ({}, "divergence"),
    "receding": ({}, "receding"),
    "feedback only": ({"tracking.max_resolves": 0}, "divergence"),
    "re-solves only": ({"tracking.position_gain": 0.0, "tracking.velocity_gain": 0.0},
                       "divergence"),
}

REAL_TIME = ("split-push", "flying-v-wind", "pincer-hidden-obstacle", "circle-heavy",
             "flying-v-100-gusts")


def parts(record: Record) -> None:
    names = [name for name, path in shipped_scenarios().items()
             if pipeline.load(path).disturbances
             or any(not o.modelled for o in pipeline.load(path).obstacles)]
    table = record.table("What each part of the loop buys", [
        ("scenario", "", 22), ("variant", "", 15), ("terminal EMD (m^2)", ".3g"),
        ("EMD / plan's", ".2f"), ("re-solves", "d"), ("re-solve seconds", ".2f")],
        note="the plan run among the disturbances; EMD / plan's is against the undisturbed "
        "plan's terminal shape EMD")
    warm_cold = []
    for name in names:
        scenario = pipeline.load(name)
        plan = solve(Problem(scenario), progress=False)
        plan_emd = metrics.terminal_shape_emd(scenario, plan.positions[-1])
        table.add(name, "undisturbed", plan_emd, 1.0, None, None)
        first_resolve = None
        for label, (overrides, mode) in VARIANTS.items():
            variant = pipeline.load(name, overrides=overrides)
            result = track(variant, plan.controls, plan.positions, plan.velocities, mode=mode,
                           progress=False)
            emd = metrics.terminal_shape_emd(variant, result.positions[-1])
            table.add(name, label, emd, emd / plan_emd, len(result.resolves),
                      result.resolve_seconds.sum())
            if label == "tracked" and result.resolves:
                first_resolve = result.resolves[0]
        if first_resolve is not None:
            remaining = Problem(scenario, positions=first_resolve.positions[0],
                                velocities=first_resolve.velocities[0],
                                steps=scenario.horizon.steps - first_resolve.step)
            cold = solve(remaining, progress=False)
            warm_cold.append((name, first_resolve.iterations, cold.iterations))
    table = record.table("First re-solve, warm-started against cold", [
        ("scenario", "", 22), ("warm iterations", "d"), ("cold iterations", "d")],
        note="the tracked run's first re-solve, and a cold solve of the same remaining problem")
    for row in warm_cold:
        table.add(*row)


def _hidden_agents(scenario, report: dict) -> int:
    hidden = {k for k, o in enumerate(scenario.obstacles) if not o.modelled}
    return len({agent for agent, k in report["obstacle_contact_pairs"] if k in hidden})


def _targets(name: str, label: str, report: dict, ratio: float, touched: int
             ) -> list[tuple[str, bool]]:
    """Issue 10's targets that apply to this run: (target, met) pairs."""
    checks = []
    if label.startswith("wall"):
        checks += [("all re-solves in time", report["all_applied_in_time"]),
                   ("compute/simulated <= 1",
                    report["max_resolve_seconds_per_simulated_second"] <= 1.0),
                   ("EMD <= 2x plan", ratio <= 2.0)]
        if name == "pincer-hidden-obstacle":
            checks += [("<= 1 agent on hidden obstacle", touched <= 1),
                       ("penetration <= 5 mm", report["max_penetration"] <= 5e-3),
                       ("EMD <= 1.25x plan", ratio <= 1.25)]
        if name == "flying-v-100-gusts":
            checks.append(("no agent-agent contact", report["agent_contacts"] == 0))
    return checks


def real_time(record: Record, names: list[str], *, budget: float, horizon: float | None,
              baseline: bool) -> None:
    wall = {"tracking.latency": "wall", "tracking.solve_budget": budget}
    runs = {"none": {}} if baseline else {}
    runs[f"wall {budget:g} s"] = wall
    if horizon is not None:
        runs[f"wall {budget:g} s, H {horizon:g} s"] = {**wall, "tracking.horizon": horizon}
    table = record.table("The loop in real time", [
        ("scenario", "", 22), ("latency", "", 16), ("re-solves", "d"), ("dropped", "d"),
        ("latency (steps)", "d"), ("max compute / simulated", ".2f"),
        ("total compute / simulated", ".2f"), ("terminal EMD (m^2)", ".4g"),
        ("EMD / plan's", ".2f"), ("agent contacts", "d"), ("agents on hidden obstacle", "d"),
        ("penetration (mm)", ".1f")],
        note="compute / simulated: a re-solve's wall time over the simulated time it covers "
        "(max: the largest; total: the whole run); latency (steps): the worst, in control steps")
    targets, discoveries = [], []
    for name in names:
        scenario = pipeline.load(name)
        plan = solve(Problem(scenario), progress=False)
        plan_emd = metrics.terminal_shape_emd(scenario, plan.positions[-1])
        table.add(name, "undisturbed plan", *[None] * 5, plan_emd, 1.0, *[None] * 3)
        for label, overrides in runs.items():
            variant = pipeline.load(name, overrides=overrides)
            result = track(variant, plan.controls, plan.positions, plan.velocities,
                           progress=False)
            report = tracking_report(variant, result, open_loop_terminal_shape_emd=float("nan"))
            emd = report["terminal_shape_emd"]
            touched = _hidden_agents(variant, report)
            table.add(name, label, report["resolves"], report["dropped_resolves"],
                      report["max_latency_steps"],
                      report["max_resolve_seconds_per_simulated_second"],
                      report["real_time_ratio"], emd, emd / plan_emd, report["agent_contacts"],
                      touched, 1e3 * report["max_penetration"])
            targets += [(name, label, *target)
                        for target in _targets(name, label, report, emd / plan_emd, touched)]
            discoveries += [(name, label, found["obstacle"], found["time"],
                             found["estimate"]["kind"], found["centre_error"],
                             found["size_error"]) for found in report["discoveries"]]
    table = record.table("Targets of issue 10", [
        ("scenario", "", 22), ("latency", "", 16), ("target", "", 30), ("met", "", 5)])
    for row in targets:
        table.add(*row)
    table = record.table("Hidden obstacles discovered", [
        ("scenario", "", 22), ("latency", "", 16), ("obstacle", "d"), ("time (s)", ".2f"),
        ("estimated kind", "", 14), ("centre error (m)", ".2g"), ("size error (m)", ".2g")],
        note="a blank size error: the estimated kind differs from the obstacle's")
    for row in discoveries:
        table.add(*row)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(REAL_TIME))
    parser.add_argument("--parts", action="store_true", help="part 1 instead of part 2")
    parser.add_argument("--budget", type=float, default=0.2, help="solve_budget, s")
    parser.add_argument("--horizon", type=float, default=None, help="receding horizon, s")
    parser.add_argument("--no-baseline", action="store_true",
                        help='skip the latency = "none" runs (unbudgeted re-solves)')
    args = parser.parse_args()
    # The two parts keep their figures in separate files.
    record = Record(__file__, __doc__, variant="parts" if args.parts else "")
    if args.parts:
        parts(record)
    else:
        real_time(record, args.names, budget=args.budget, horizon=args.horizon,
                  baseline=not args.no_baseline)
    record.write()


if __name__ == "__main__":
    main()
