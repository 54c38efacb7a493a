"""The straight-line optimal-matching baseline of show planners (CAPT).

Between keyframes every agent flies a straight line to the point the assignment minimising the
summed squared distance gives it (``exact_plans``, as the exact engine solves it), all agents
leaving and arriving together (synchronised), with a ``smooth`` (cubic ease, zero velocity at
both ends) or ``linear`` (constant speed) profile. Turpin, Michael and Kumar (ICRA 2013) show
the synchronised lines are collision-free when starts and goals are more than 2 sqrt(2) R apart;
Skybrush Studio plans transitions the same way. It is the reference a show plan must match or beat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from mascot_mj.plan.transport import exact_plans, is_assignment
from mascot_mj.scenario import Scenario, Shape

PROFILES = ("smooth", "linear")


@dataclass(frozen=True)
class Trajectory:
    """States on the horizon's instants: ``times`` (T,), ``positions`` and ``velocities``
    (T, N, d); ``accelerations`` (T - 1, N, d), the velocity change over each control step / dt
    (what a show check measures on any sampled run)."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray


def matched_targets(positions: np.ndarray, shape: Shape) -> np.ndarray:
    """The point of ``shape`` each agent (N, d) flies to, (N, d).

    Equal counts with uniform weights: the assignment minimising summed squared distance.
    Otherwise the barycentre of the agent's row of the exact EMD plan (the straight-line
    version of a split).
    """
    agents = np.full(len(positions), 1.0 / len(positions))
    costs = cdist(positions, shape.points, "sqeuclidean")
    plan = exact_plans(costs, agents, shape.weights)
    if is_assignment(agents, shape.weights):
        return shape.points[plan.argmax(axis=1)]
    return (plan @ shape.points) / agents[:, None]


def _progress(fraction: np.ndarray, profile: str) -> tuple[np.ndarray, np.ndarray]:
    """Path fraction s and its derivative ds/dtau for tau in [0, 1]."""
    if profile == "linear":
        return fraction, np.ones_like(fraction)
    return 3 * fraction ** 2 - 2 * fraction ** 3, 6 * fraction * (1 - fraction)


def straight_line_baseline(scenario: Scenario, *, profile: str = "smooth") -> Trajectory:
    """Synchronised straight lines through the scenario's keyframes, sampled like the plan.

    Agents leave the start (or the end of the previous keyframe's hold) together and reach each
    keyframe, placed as the agents must end there, at its time; after the last keyframe they
    stay put.
    """
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
    times = scenario.horizon.times
    positions = np.repeat(scenario.agents.start[None], len(times), axis=0)
    velocities = np.zeros_like(positions)
    current, leave = scenario.agents.start, 0.0
    for keyframe in scenario.keyframes:
        target = matched_targets(current, keyframe.placed_shape)
        during = (times > leave) & (times <= keyframe.time)
        fraction = (times[during] - leave) / (keyframe.time - leave)
        s, rate = _progress(fraction, profile)
        positions[during] = current + s[:, None, None] * (target - current)
        velocities[during] = rate[:, None, None] * (target - current) / (keyframe.time - leave)
        if profile == "linear":
            velocities[np.isclose(times, keyframe.time)] = 0.0  # arrives and stops
        positions[times > keyframe.time] = target
        velocities[times > keyframe.time] = 0.0
        current, leave = target, keyframe.time + keyframe.hold
    accelerations = np.diff(velocities, axis=0) / scenario.horizon.dt
    return Trajectory(times, positions, velocities, accelerations)


def baseline_controls(scenario: Scenario, *, profile: str = "smooth") -> np.ndarray:
    """Accelerations (S, N, d) that fly :func:`straight_line_baseline` under the optimiser's
    dynamics, a warm start for a show: the velocity change of each control step / dt, so the
    rolled-out velocities equal the baseline's at every instant and the positions follow it to
    the trapezoid rule's accuracy. Clipped inside the actuator bound."""
    bound = scenario.agents.max_accel
    accelerations = straight_line_baseline(scenario, profile=profile).accelerations
    return np.clip(accelerations, -0.999 * bound, 0.999 * bound)
