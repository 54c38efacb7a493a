"""Simulation-only disturbances of a scenario, resolved into per-step arrays.

A scenario's ``[[disturbances]]`` (push, wind, mass, actuator_noise) act on the MuJoCo scene and
never on the optimiser's :class:`~mascot_mj.plan.costs.Problem`, so they are exactly what a
plan does not know about. Unmodelled obstacles (``[[obstacles]] modelled = false``) are the fifth
kind: the scene always contains them and the problem never does.

Everything is fixed before the first step, the actuator noise included (drawn from the
scenario's seed), so two runs of the same scenario, open-loop or tracked, meet the very same
disturbances.

Examples
--------
>>> from mascot_mj.scenario import load_scenario
>>> disturbances = Disturbances.of(load_scenario("circle-heavy"))
>>> float(disturbances.mass_scale.min())
1.3
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mascot_mj.physics.scene import compile_scene
from mascot_mj.scenario import Scenario

#: Mixed with the scenario's seed so the noise stream is not the random start layout's stream.
NOISE_STREAM = 0x6E6F697365


@dataclass(frozen=True)
class Disturbances:
    """The disturbances a simulated run meets, control step by control step.

    Attributes
    ----------
    forces : np.ndarray
        External force on each agent during each control step, (S, N, d), N: wind plus pushes.
        A push that covers part of a step contributes its force times the covered fraction, so
        its impulse is exact.
    noise : np.ndarray
        Added to the commanded accelerations at each control step, (S, N, d), m/s^2; MuJoCo then
        clips the sum to the actuator range.
    mass_scale : np.ndarray
        True mass / nominal mass of each agent, (N,).
    """

    forces: np.ndarray
    noise: np.ndarray
    mass_scale: np.ndarray

    @classmethod
    def of(cls, scenario: Scenario) -> Disturbances:
        """Resolve ``scenario.disturbances`` over its horizon."""
        horizon = scenario.horizon
        count, d = scenario.agents.count, scenario.dimension
        forces = np.zeros((horizon.steps, count, d))
        variance = np.zeros(count)
        mass_scale = np.ones(count)
        starts = horizon.times[:-1]
        for disturbance in scenario.disturbances:
            agents = disturbance.agents
            if disturbance.kind == "wind":
                forces[:, agents] += disturbance.force
            elif disturbance.kind == "push":
                end = disturbance.start + disturbance.duration
                covered = (np.minimum(starts + horizon.dt, end)
                           - np.maximum(starts, disturbance.start)).clip(min=0.0) / horizon.dt
                forces[:, agents] += covered[:, None, None] * disturbance.force
            elif disturbance.kind == "mass":
                mass_scale[agents] *= disturbance.factor
            else:
                variance[agents] += disturbance.std ** 2
        rng = np.random.default_rng([NOISE_STREAM, scenario.seed])
        noise = np.sqrt(variance)[:, None] * rng.standard_normal((horizon.steps, count, d))
        return cls(forces=forces, noise=noise, mass_scale=mass_scale)

    def model(self, scenario: Scenario) -> mujoco.MjModel:
        """The scene with the true masses (unmodelled obstacles included)."""
        return compile_scene(scenario, mass_scale=self.mass_scale)
