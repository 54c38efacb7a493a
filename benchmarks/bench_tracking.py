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
obstacle and the deepest penetration, then the targets of issue 10 as PASS / FAIL.

Wall-clock figures depend on the machine's load: compare runs of one invocation only.

    python benchmarks/bench_tracking.py [--parts] [--budget 0.2] [--horizon 0.6] [--no-baseline]
                                        [NAME ...]
"""

from __future__ import annotations

import argparse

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


def parts() -> None:
    names = [name for name, path in shipped_scenarios().items()
             if pipeline.load(path).disturbances
             or any(not o.modelled for o in pipeline.load(path).obstacles)]
    print(f"{'scenario':24s} {'variant':15s} {'EMD (m^2)':>10s} {'x plan':>8s} "
          f"{'resolves':>8s} {'solve s':>8s}")
    for name in names:
        scenario = pipeline.load(name)
        plan = solve(Problem(scenario), progress=False)
        plan_emd = metrics.terminal_shape_emd(scenario, plan.positions[-1])
        print(f"{name:24s} {'undisturbed':15s} {plan_emd:10.3g} {1.0:8.2f}")
        first_resolve = None
        for label, (overrides, mode) in VARIANTS.items():
            variant = pipeline.load(name, overrides=overrides)
            result = track(variant, plan.controls, plan.positions, plan.velocities, mode=mode,
                           progress=False)
            emd = metrics.terminal_shape_emd(variant, result.positions[-1])
            print(f"{'':24s} {label:15s} {emd:10.3g} {emd / plan_emd:8.2f} "
                  f"{len(result.resolves):8d} {result.resolve_seconds.sum():8.2f}")
            if label == "tracked" and result.resolves:
                first_resolve = result.resolves[0]
        if first_resolve is not None:
            remaining = Problem(scenario, positions=first_resolve.positions[0],
                                velocities=first_resolve.velocities[0],
                                steps=scenario.horizon.steps - first_resolve.step)
            cold = solve(remaining, progress=False)
            print(f"{'':24s} first re-solve: {first_resolve.iterations} iterations warm, "
                  f"{cold.iterations} cold")


def _hidden_agents(scenario, report: dict) -> int:
    hidden = {k for k, o in enumerate(scenario.obstacles) if not o.modelled}
    return len({agent for agent, k in report["obstacle_contact_pairs"] if k in hidden})


def _targets(name: str, label: str, report: dict, ratio: float, touched: int) -> list[str]:
    """Issue 10's targets that apply to this run, as 'PASS target' / 'FAIL target'."""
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
    return [f"{'PASS' if ok else 'FAIL'} {what}" for what, ok in checks]


def real_time(names: list[str], *, budget: float, horizon: float | None,
              baseline: bool) -> None:
    wall = {"tracking.latency": "wall", "tracking.solve_budget": budget}
    runs = {"none": {}} if baseline else {}
    runs[f"wall {budget:g} s"] = wall
    if horizon is not None:
        runs[f"wall {budget:g} s, H {horizon:g} s"] = {**wall, "tracking.horizon": horizon}
    print(f"{'scenario':24s} {'latency':20s} {'resolves':>8s} {'dropped':>7s} {'lat st':>6s} "
          f"{'max c/s':>7s} {'total c/s':>9s} {'EMD':>9s} {'x plan':>6s} {'agent c':>7s} "
          f"{'hidden':>6s} {'pen mm':>6s}")
    for name in names:
        scenario = pipeline.load(name)
        plan = solve(Problem(scenario), progress=False)
        plan_emd = metrics.terminal_shape_emd(scenario, plan.positions[-1])
        print(f"{name:24s} {'undisturbed plan':20s} {'':8s} {'':7s} {'':6s} {'':7s} {'':9s} "
              f"{plan_emd:9.4g} {1.0:6.2f}")
        for label, overrides in runs.items():
            variant = pipeline.load(name, overrides=overrides)
            result = track(variant, plan.controls, plan.positions, plan.velocities,
                           progress=False)
            report = tracking_report(variant, result, open_loop_terminal_shape_emd=float("nan"))
            emd = report["terminal_shape_emd"]
            touched = _hidden_agents(variant, report)
            print(f"{'':24s} {label:20s} {report['resolves']:8d} {report['dropped_resolves']:7d} "
                  f"{report['max_latency_steps']:6d} "
                  f"{report['max_resolve_seconds_per_simulated_second']:7.2f} "
                  f"{report['real_time_ratio']:9.2f} {emd:9.4g} {emd / plan_emd:6.2f} "
                  f"{report['agent_contacts']:7d} {touched:6d} "
                  f"{1e3 * report['max_penetration']:6.1f}")
            for line in _targets(name, label, report, emd / plan_emd, touched):
                print(f"{'':26s}{line}")
            for found in report["discoveries"]:
                size = ("kind differs" if found["size_error"] is None
                        else f"{found['size_error']:.2g} m")
                print(f"{'':26s}discovered obstacle {found['obstacle']} at {found['time']:.2f} s:"
                      f" {found['estimate']['kind']}, centre error {found['centre_error']:.2g} m,"
                      f" size error {size}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(REAL_TIME))
    parser.add_argument("--parts", action="store_true", help="part 1 instead of part 2")
    parser.add_argument("--budget", type=float, default=0.2, help="solve_budget, s")
    parser.add_argument("--horizon", type=float, default=None, help="receding horizon, s")
    parser.add_argument("--no-baseline", action="store_true",
                        help='skip the latency = "none" runs (unbudgeted re-solves)')
    args = parser.parse_args()
    if args.parts:
        parts()
    else:
        real_time(args.names, budget=args.budget, horizon=args.horizon,
                  baseline=not args.no_baseline)


if __name__ == "__main__":
    main()
