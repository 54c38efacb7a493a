"""Benchmark: what each part of the tracking loop buys on the shipped disturbed scenarios.

For every scenario with disturbances: the undisturbed plan's terminal shape EMD, then the plan run
among the disturbances open loop, tracked (divergence re-solves + feedback), receding-horizon,
with feedback alone (``tracking.max_resolves = 0``) and with re-solves alone (gains 0), each as
EMD and as a ratio to the undisturbed plan's; the re-solve count and wall time against the 2 s
simulated; and the iterations of the first re-solve warm-started against a cold solve of the same
remaining problem.

    python benchmarks/bench_tracking.py
"""

from __future__ import annotations

from mascot_mj import metrics, pipeline
from mascot_mj.physics.track import track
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


def main() -> None:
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


if __name__ == "__main__":
    main()
