"""Simulation-only disturbances of a scenario, resolved into per-step arrays.

A scenario's ``[[disturbances]]`` (push, wind, mass, actuator_noise, gusts) act on the MuJoCo
scene and never on the optimiser's :class:`~mascot_mj.plan.costs.Problem`, so they are exactly what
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
#: Mixed with the seed and the disturbance's index for the gusts' draws.
GUST_STREAM = 0x67757374


@dataclass(frozen=True)
class Gust:
    """One drawn gust: ``force`` (d,), N, on ``agents`` (K,) from ``start`` for ``duration`` s."""

    agents: np.ndarray
    force: np.ndarray
    start: float
    duration: float


def draw_gusts(disturbance, *, index: int, seed: int, duration: float, dimension: int
               ) -> tuple[Gust, ...]:
    """The gusts of a ``kind = "gusts"`` disturbance, drawn from ``(seed, index)``.

    Each gust starts uniformly in [0, T), lasts uniformly in [duration / 2, duration] (cut at
    T), blows in a uniform direction with a magnitude uniform in [strength / 2, strength], on a
    uniformly drawn subset of the disturbance's agents of uniform size in 1 .. ceil(K / 2).
    """
    rng = np.random.default_rng([GUST_STREAM, seed, index])
    agents = disturbance.agents
    gusts = []
    for _ in range(disturbance.count):
        size = int(rng.integers(1, -(-len(agents) // 2) + 1))
        subset = np.sort(rng.choice(agents, size=size, replace=False))
        direction = rng.standard_normal(dimension)
        direction /= np.linalg.norm(direction)
        magnitude = rng.uniform(disturbance.strength / 2, disturbance.strength)
        start = rng.uniform(0.0, duration)
        length = min(rng.uniform(disturbance.duration / 2, disturbance.duration),
                     duration - start)
        gusts.append(Gust(subset, magnitude * direction, float(start), float(length)))
    return tuple(gusts)


def _covered(starts: np.ndarray, dt: float, start: float, duration: float) -> np.ndarray:
    """Fraction of each control step [t, t + dt) inside [start, start + duration), (S,)."""
    end = start + duration
    return (np.minimum(starts + dt, end) - np.maximum(starts, start)).clip(min=0.0) / dt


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
        forces = np.zeros((horizon.steps, count, d))
        variance = np.zeros(count)
        mass_scale = np.ones(count)
        starts = horizon.times[:-1]
        gusts: list[Gust] = []
        for index, disturbance in enumerate(scenario.disturbances):
            agents = disturbance.agents
            if disturbance.kind == "wind":
                forces[:, agents] += disturbance.force
            elif disturbance.kind == "push":
                covered = _covered(starts, horizon.dt, disturbance.start, disturbance.duration)
                forces[:, agents] += covered[:, None, None] * disturbance.force
            elif disturbance.kind == "gusts":
                drawn = draw_gusts(disturbance, index=index, seed=scenario.seed,
                                   duration=horizon.duration, dimension=d)
                for gust in drawn:
                    covered = _covered(starts, horizon.dt, gust.start, gust.duration)
                    forces[:, gust.agents] += covered[:, None, None] * gust.force
                gusts.extend(drawn)
            elif disturbance.kind == "mass":
                mass_scale[agents] *= disturbance.factor
            else:
                variance[agents] += disturbance.std ** 2
        rng = np.random.default_rng([NOISE_STREAM, scenario.seed])
        noise = np.sqrt(variance)[:, None] * rng.standard_normal((horizon.steps, count, d))
        return cls(forces=forces, noise=noise, mass_scale=mass_scale, gusts=tuple(gusts))

    def model(self, scenario: Scenario) -> mujoco.MjModel:
        """The scene with the true masses (unmodelled obstacles included)."""
        return compile_scene(scenario, mass_scale=self.mass_scale)
