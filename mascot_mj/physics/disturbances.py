"""Simulation-only disturbances of a scenario, resolved into per-step arrays.

A scenario's ``[[disturbances]]`` (the kinds of :mod:`mascot_mj.scenario.disturbance_kinds`:
push, wind, mass, actuator_noise, gusts) act on the MuJoCo scene and never on the optimiser's
:class:`~mascot_mj.plan.costs.Problem`, so they are exactly what the plan does not know about.
Unmodelled obstacles (``[[obstacles]] modelled = false``) are one more: the scene always
contains them and the problem never does.

Everything is fixed before the first step, the actuator noise included (drawn from the
scenario's seed), so two runs of the same scenario, open-loop or tracked, meet the very same
disturbances.

The disturbances of a shipped scenario with heavier agents:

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
from mascot_mj.scenario.disturbance_kinds import DISTURBANCES, Effects, Gust

#: Mixed with the scenario's seed so the noise stream is not the random start layout's stream.
NOISE_STREAM = 0x6E6F697365

__all__ = ["NOISE_STREAM", "Disturbances", "Gust"]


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
    gusts : tuple of Gust
        The gusts drawn for the scenario's ``gusts`` disturbances, in order.
    """

    forces: np.ndarray
    noise: np.ndarray
    mass_scale: np.ndarray
    gusts: tuple[Gust, ...] = ()

    @classmethod
    def of(cls, scenario: Scenario) -> Disturbances:
        """Resolve ``scenario.disturbances`` over its horizon."""
        horizon = scenario.horizon
        count, d = scenario.agents.count, scenario.dimension
        effects = Effects(forces=np.zeros((horizon.steps, count, d)), variance=np.zeros(count),
                          mass_scale=np.ones(count), starts=horizon.times[:-1], dt=horizon.dt)
        for index, disturbance in enumerate(scenario.disturbances):
            DISTURBANCES[disturbance.kind].apply(
                disturbance.params, disturbance.agents, effects, seed=scenario.seed,
                index=index, duration=horizon.duration)
        rng = np.random.default_rng([NOISE_STREAM, scenario.seed])
        noise = np.sqrt(effects.variance)[:, None] * rng.standard_normal((horizon.steps, count, d))
        return cls(forces=effects.forces, noise=noise, mass_scale=effects.mass_scale,
                   gusts=tuple(effects.gusts))

    def model(self, scenario: Scenario) -> mujoco.MjModel:
        """The scene with the true masses (unmodelled obstacles included)."""
        return compile_scene(scenario, mass_scale=self.mass_scale)
