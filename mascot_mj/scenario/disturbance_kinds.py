"""Disturbance kinds: each simulation-only disturbance is one class, registered in
:data:`DISTURBANCES` (the ``kind`` of a ``[[disturbances]]`` table).

A kind declares its fields, checks them against the horizon, and adds its effect to the
per-step :class:`Effects` a run meets (external forces, actuator noise, true masses). Every
draw is made from the scenario's seed before the first step, so two runs of one scenario meet
the same disturbances. The loader reads the fields from here; MuJoCo applies the effects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from mascot_mj.errors import ScenarioError
from mascot_mj.registry import Registry
from mascot_mj.scenario.fields import Field

#: Mixed with the seed and the disturbance's index for the gusts' draws.
GUST_STREAM = 0x67757374


@dataclass(frozen=True)
class Gust:
    """One drawn gust: ``force`` (d,), N, on ``agents`` (K,) from ``start`` for ``duration`` s."""

    agents: np.ndarray
    force: np.ndarray
    start: float
    duration: float


@dataclass
class Effects:
    """What the disturbances do, accumulated kind by kind: ``forces`` (S, N, d) in N on each
    agent during each control step, ``variance`` (N,) of the actuator noise per component in
    (m/s^2)^2, ``mass_scale`` (N,) true / nominal mass, and the drawn ``gusts``; ``starts``
    (S,) are the control steps' start times and ``dt`` their length, s."""

    forces: np.ndarray
    variance: np.ndarray
    mass_scale: np.ndarray
    starts: np.ndarray
    dt: float
    gusts: list[Gust] = field(default_factory=list)

    def push(self, agents: np.ndarray, force: np.ndarray, *, start: float, duration: float
             ) -> None:
        """Add ``force`` (d,) on ``agents`` over [start, start + duration): a step it covers in
        part gets the covered fraction, so the impulse is exact."""
        end = start + duration
        covered = (np.minimum(self.starts + self.dt, end) - np.maximum(self.starts, start)
                   ).clip(min=0.0) / self.dt
        self.forces[:, agents] += covered[:, None, None] * force


class DisturbanceKind:
    """A kind of disturbance: ``name``, ``fields`` (besides the common ``agents``),
    :meth:`check` and :meth:`apply`."""

    name: ClassVar[str]
    fields: ClassVar[dict[str, Field]]

    @classmethod
    def check(cls, table: dict, path: str, *, duration: float) -> None:
        """Refuse a resolved ``table`` inconsistent with the horizon (``duration``, s)."""

    @classmethod
    def apply(cls, params: dict, agents: np.ndarray, effects: Effects, *, seed: int,
              index: int, duration: float) -> None:
        """Add the effect of one disturbance (``params``: its fields, on ``agents`` (K,)),
        the ``index``-th of the scenario, to ``effects``."""
        raise NotImplementedError


#: Every disturbance kind, by its ``kind`` name.
DISTURBANCES: Registry[DisturbanceKind] = Registry("disturbance kind")


@DISTURBANCES.register
class Push(DisturbanceKind):
    """A force on some agents over an interval."""

    name = "push"
    fields = {
        "force": Field("vector", unit="N", doc="force on each pushed agent"),
        "start": Field("float", unit="s", doc="when the push begins (< horizon.duration)",
                       minimum=0),
        "duration": Field("float", unit="s", doc="how long it lasts (the impulse force x "
                          "duration is kept exactly however it falls on the control steps)",
                          minimum=0, strict_minimum=True),
    }

    @classmethod
    def check(cls, table: dict, path: str, *, duration: float) -> None:
        if table["start"] >= duration:
            raise ScenarioError(f"{path}.start", f"must be < horizon.duration = {duration:g} s, "
                                                 f"got {table['start']:g}")

    @classmethod
    def apply(cls, params, agents, effects, *, seed, index, duration) -> None:
        effects.push(agents, np.asarray(params["force"], dtype=float), start=params["start"],
                     duration=params["duration"])


@DISTURBANCES.register
class Wind(DisturbanceKind):
    """A constant force over the whole horizon."""

    name = "wind"
    fields = {
        "force": Field("vector", unit="N", doc="constant force on each agent over the whole "
                       "horizon"),
    }

    @classmethod
    def apply(cls, params, agents, effects, *, seed, index, duration) -> None:
        effects.forces[:, agents] += np.asarray(params["force"], dtype=float)


@DISTURBANCES.register
class Mass(DisturbanceKind):
    """Agents heavier (or lighter) than the plan assumes."""

    name = "mass"
    fields = {
        "factor": Field("float", doc="true mass / nominal mass (1.3: 30 % heavier); the motors "
                        "keep the nominal gear, so the agents fall short of the plan",
                        minimum=0, strict_minimum=True),
    }

    @classmethod
    def apply(cls, params, agents, effects, *, seed, index, duration) -> None:
        effects.mass_scale[agents] *= params["factor"]


@DISTURBANCES.register
class ActuatorNoise(DisturbanceKind):
    """Gaussian noise on every commanded acceleration."""

    name = "actuator_noise"
    fields = {
        "std": Field("float", unit="m/s^2", doc="standard deviation of Gaussian noise added to "
                     "every control component at every control step (drawn from seed)",
                     minimum=0, strict_minimum=True),
    }

    @classmethod
    def apply(cls, params, agents, effects, *, seed, index, duration) -> None:
        effects.variance[agents] += params["std"] ** 2


@DISTURBANCES.register
class Gusts(DisturbanceKind):
    """Random gusts on random subsets of the agents, drawn from the seed."""

    name = "gusts"
    fields = {
        "count": Field("int", doc="number of gusts; each one's start, duration, direction, "
                       "strength and subset of the listed agents are drawn from seed",
                       minimum=1),
        "strength": Field("float", unit="N", doc="largest gust force; each gust's magnitude is "
                          "uniform in [strength / 2, strength], its direction uniform",
                          minimum=0, strict_minimum=True),
        "duration": Field("float", unit="s", doc="longest gust; each lasts uniform in "
                          "[duration / 2, duration] from a uniform start (impulse kept exactly, "
                          "as push)", minimum=0, strict_minimum=True),
    }

    @classmethod
    def apply(cls, params, agents, effects, *, seed, index, duration) -> None:
        drawn = draw_gusts(params, agents, index=index, seed=seed, duration=duration,
                           dimension=effects.forces.shape[-1])
        for gust in drawn:
            effects.push(gust.agents, gust.force, start=gust.start, duration=gust.duration)
        effects.gusts.extend(drawn)


def draw_gusts(params: dict, agents: np.ndarray, *, index: int, seed: int, duration: float,
               dimension: int) -> tuple[Gust, ...]:
    """The gusts of a ``kind = "gusts"`` disturbance (``params``: count, strength, duration;
    on ``agents`` (K,)), drawn from ``(seed, index)``.

    Each gust starts uniformly in [0, T), lasts uniformly in [duration / 2, duration] (cut at
    T), blows in a uniform direction with a magnitude uniform in [strength / 2, strength], on a
    uniformly drawn subset of the disturbance's agents of uniform size in 1 .. ceil(K / 2).
    """
    rng = np.random.default_rng([GUST_STREAM, seed, index])
    gusts = []
    for _ in range(params["count"]):
        size = int(rng.integers(1, -(-len(agents) // 2) + 1))
        subset = np.sort(rng.choice(agents, size=size, replace=False))
        direction = rng.standard_normal(dimension)
        direction /= np.linalg.norm(direction)
        magnitude = rng.uniform(params["strength"] / 2, params["strength"])
        start = rng.uniform(0.0, duration)
        length = min(rng.uniform(params["duration"] / 2, params["duration"]), duration - start)
        gusts.append(Gust(subset, magnitude * direction, float(start), float(length)))
    return tuple(gusts)
