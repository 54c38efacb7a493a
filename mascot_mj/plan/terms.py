"""Cost terms: each term of the objective is one class, registered in :data:`COST_TERMS`.

A term declares its weight (the ``[costs]`` field of its name) and any options it owns (its
other ``[costs]`` fields), and computes its weighted value on a :class:`Trajectory`.
:meth:`mascot_mj.plan.costs.Problem.evaluate` sums the registered terms in registration order;
the schema, the README's field table, the cost history of ``plan.npz`` and the memory estimate
all read the registry.

A new term is one class (tests/test_registries.py optimises a scenario with one):

>>> from mascot_mj.plan.terms import COST_TERMS, CostTerm
>>> from mascot_mj.scenario.fields import Field
>>> class Spread(CostTerm):
...     '''Weight of mean_i |x_i(T) - mean x(T)|^2: keeps the agents together at T.'''
...     name = "spread"
...     weight = Field("float", 0.0, doc="weight of the final positions' variance", minimum=0)
...     def value(self, trajectory):
...         final = trajectory.final_positions
...         return self.weight_value * ((final - final.mean(dim=0)) ** 2).sum(dim=-1).mean()
>>> _ = COST_TERMS.register(Spread)
>>> "spread" in COST_TERMS.names()
True
>>> COST_TERMS.unregister("spread")
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import torch

from mascot_mj.plan import limits
from mascot_mj.plan.constraints import Constraint
from mascot_mj.plan.transport.plans import squared_norms
from mascot_mj.registry import Registry
from mascot_mj.scenario.fields import Field

if TYPE_CHECKING:
    from mascot_mj.plan.costs import Problem
    from mascot_mj.plan.precondition import Responses
    from mascot_mj.plan.transport import TransportPlan
    from mascot_mj.scenario.memory import ProblemSize


@dataclass
class Trajectory:
    """What the terms are evaluated on: ``controls`` (S, N, d); the rollout's ``positions`` and
    ``velocities`` (S + 1, N, d); the state at T, ``final_positions`` and ``final_velocities``
    (N, d); ``dt``; ``plans`` to hold fixed (by key, as for finite differences) and ``used``,
    where the shape terms record the plans they used."""

    controls: torch.Tensor
    positions: torch.Tensor
    velocities: torch.Tensor
    final_positions: torch.Tensor
    final_velocities: torch.Tensor
    dt: float
    plans: dict[str, TransportPlan] = field(default_factory=dict)
    used: dict[str, TransportPlan] = field(default_factory=dict)
    #: Positions x_1 .. x_S (S, N, d), the states running terms integrate over, and their
    #: velocities: one view each, shared by every term (the gradient then sums the terms in
    #: one order, the same in every evaluation).
    path: torch.Tensor = field(init=False)
    path_velocities: torch.Tensor = field(init=False)
    _keyframe_states: dict[str, torch.Tensor] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.path = self.positions[1:]
        self.path_velocities = self.velocities[1:]

    def keyframe_states(self, problem: Problem, group) -> torch.Tensor:
        """The states of a keyframe group
        (:meth:`~mascot_mj.plan.costs.Problem.keyframe_states`), gathered once per
        evaluation for every term that costs them."""
        if group.key not in self._keyframe_states:
            self._keyframe_states[group.key] = problem.keyframe_states(
                group, self.positions, self.final_positions)
        return self._keyframe_states[group.key]


class CostTerm:
    """One weighted term of the objective, bound to a :class:`~mascot_mj.plan.costs.Problem`.

    Subclasses set ``name`` (also its ``[costs]`` weight field), ``weight`` (that field's
    declaration), optionally ``options`` (further ``[costs]`` fields it owns), and implement
    :meth:`value`. A term whose weight is 0 (or that :meth:`applies` says does not apply) is
    not evaluated and counts 0.
    """

    name: ClassVar[str]
    weight: ClassVar[Field]
    options: ClassVar[dict[str, Field]] = {}

    def __init__(self, problem: Problem):
        self.problem = problem
        self.weight_value = float(getattr(problem.costs, self.name))

    def applies(self) -> bool:
        """Whether the term is costed for this problem (default: a positive weight)."""
        return self.weight_value > 0

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        """The weighted term, a () tensor differentiable in ``trajectory.controls``."""
        raise NotImplementedError

    def curvature(self, responses: Responses) -> torch.Tensor | None:
        """The term's Hessian (S, S) in one agent's controls along one axis where it is
        quadratic in them (:mod:`mascot_mj.plan.precondition`), from the unit-control
        ``responses``; None (the default) for a term that is not."""
        return None

    @property
    def agents(self) -> int:
        """N, the number of agents."""
        return self.problem.shape[1]

    @classmethod
    def memory_bytes(cls, size: ProblemSize) -> int:
        """Bytes the term adds at the peak of an iteration when costed; by default a few
        (S, N, d) temporaries, as an elementwise term over the path takes."""
        return 4 * size.steps * size.agents * size.dimension * size.dtype_bytes


class ElementwiseTerm(CostTerm):
    """A term whose temporaries are a few (S, N, d) arrays, which the estimate's ``controls``
    part (16 such arrays) already holds."""

    @classmethod
    def memory_bytes(cls, size: ProblemSize) -> int:
        """0: the estimate's ``controls`` part holds the term's temporaries."""
        return 0


#: Every cost term, in the order the objective sums them.
COST_TERMS: Registry[CostTerm] = Registry("cost term")


def weight(doc: str, default: float = 0.0) -> Field:
    """The declaration of a term's weight: a float >= 0."""
    return Field("float", default, doc=doc, minimum=0)


def gram(rows: torch.Tensor) -> torch.Tensor:
    """``sum_k r_k r_k^T`` of rows (K, S) (or one row (S,)): (S, S)."""
    rows = rows.reshape(-1, rows.shape[-1])
    return rows.mT @ rows


def keyframe_rows(problem: Problem, group) -> torch.Tensor:
    """The rollout state indices (K,) a keyframe group is costed at (the last keyframe at T is
    the horizon's last state)."""
    states = group.states
    if isinstance(states, int):
        return torch.tensor([min(states, problem.steps)])
    return states.cpu()


@COST_TERMS.register
class TerminalShape(CostTerm):
    """Exact EMD of every keyframe's state to its shape (the terminal shape is the last)."""

    name = "terminal_shape"
    weight = weight("weight of sum_ij pi_ij |x_i(T) - z_j|^2", 1.0)

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        problem, total = self.problem, trajectory.controls.new_zeros(())
        for group in problem.keyframe_groups:
            states = trajectory.keyframe_states(problem, group)
            match = problem.match(states, group.references, key=group.key,
                                  transport=problem.terminal_transport,
                                  plans=trajectory.plans.get(group.key))
            total = total + self.weight_value * match.cost.sum()
            trajectory.used[group.key] = match.plans
        return total

    def curvature(self, responses: Responses) -> torch.Tensor:
        """``2 w / N`` per keyframe state: each agent's transport marginal is 1/N (the centring
        of placement = mean is left out)."""
        rows = torch.cat([keyframe_rows(self.problem, group)
                          for group in self.problem.keyframe_groups])
        return 2.0 * self.weight_value / self.agents * gram(responses.positions[rows])

    @classmethod
    def memory_bytes(cls, size: ProblemSize) -> int:
        """0: counted with the match every keyframe needs (the estimate's ``terminal`` part)."""
        return 0


@COST_TERMS.register
class TerminalVelocity(ElementwiseTerm):
    """Kinetic energy left at T."""

    name = "terminal_velocity"
    weight = weight("weight of mean_i |v_i(T)|^2 / 2", 1.0)

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        return self.weight_value * 0.5 * squared_norms(trajectory.final_velocities).mean()

    def curvature(self, responses: Responses) -> torch.Tensor:
        return self.weight_value / self.agents * gram(responses.velocities[-1])


@COST_TERMS.register
class TerminalMean(ElementwiseTerm):
    """The agents' mean at every keyframe against its target (placement = mean)."""

    name = "terminal_mean"
    weight = weight("weight of |mean_i x_i(T) - mean_target|^2 (needs placement = mean)")

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        problem, total = self.problem, trajectory.controls.new_zeros(())
        for group in problem.keyframe_groups:
            states = trajectory.keyframe_states(problem, group)
            total = total + self.weight_value * (
                (states.mean(dim=-2) - group.mean_target) ** 2).sum()
        return total

    def curvature(self, responses: Responses) -> torch.Tensor:
        """The diagonal block ``2 w / N^2`` per keyframe state (the mean couples agents)."""
        rows = torch.cat([keyframe_rows(self.problem, group)
                          for group in self.problem.keyframe_groups])
        return 2.0 * self.weight_value / self.agents ** 2 * gram(responses.positions[rows])


@COST_TERMS.register
class Effort(ElementwiseTerm):
    """Control effort."""

    name = "effort"
    weight = weight("weight of dt sum_s sum_i |u_i|^2 / 2", 1.0)

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        return self.weight_value * trajectory.dt * 0.5 * (trajectory.controls ** 2).sum()

    def curvature(self, responses: Responses) -> torch.Tensor:
        steps = responses.positions.shape[-1]
        return self.weight_value * responses.dt * torch.eye(
            steps, dtype=responses.positions.dtype, device=responses.positions.device)


@COST_TERMS.register
class RunningShape(CostTerm):
    """Transport cost of the mean-centred path to the running shape, by the scenario's
    solver."""

    name = "running_shape"
    weight = weight("weight of dt sum_s EMD of mean-centred positions to the running shape")

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        match = self.problem.running_match(trajectory.path, trajectory.plans.get("running"))
        trajectory.used["running"] = match.plans
        return self.weight_value * trajectory.dt * match.cost.sum()

    def curvature(self, responses: Responses) -> torch.Tensor:
        """``2 w dt / N`` per state of the path (box normalisation is left out)."""
        return (2.0 * self.weight_value * responses.dt / self.agents
                * gram(responses.positions[1:]))

    @classmethod
    def memory_bytes(cls, size: ProblemSize) -> int:
        """0: counted as the estimate's ``running`` part."""
        return 0


@COST_TERMS.register
class Congestion(CostTerm):
    """The paper's Gaussian congestion penalty between every pair of agents."""

    name = "congestion"
    weight = weight("weight of dt sum_s sum_{i!=j} exp(-|x_i - x_j|^2 / (2 sigma^2))")
    options = {"congestion_sigma": Field("float", 0.15, "m", "Gaussian kernel width sigma",
                                         minimum=0, strict_minimum=True)}

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        return self.weight_value * trajectory.dt * self.problem.congestion(
            trajectory.path).sum()

    @classmethod
    def memory_bytes(cls, size: ProblemSize) -> int:
        """The (S, N, N) kernel and the temporaries that build it."""
        return 5 * size.steps * size.agents ** 2 * size.dtype_bytes


class ConstraintTerm(CostTerm):
    """A term that is also a family of constraints ``c <= 0`` (:mod:`mascot_mj.plan.constraints`):
    ``dt`` x its :meth:`penalty` with ``optimiser.constraints = "penalty"``, the augmented
    Lagrangian of its :meth:`constraints` with ``"augmented-lagrangian"``."""

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        multipliers = self.problem.multipliers
        if multipliers is None:
            return self.weight_value * trajectory.dt * self.penalty(trajectory)
        return multipliers.augmented(self.name, self.constraints(trajectory))

    def penalty(self, trajectory: Trajectory) -> torch.Tensor:
        """The unweighted penalty over the path, a () tensor."""
        raise NotImplementedError

    def constraints(self, trajectory: Trajectory) -> dict[str, Constraint]:
        """The constraint families of the path by name (the term's name, or
        ``"<name>/<part>"``), the limits taken ``safety.margin`` inside as the penalty does."""
        raise NotImplementedError


@COST_TERMS.register
class ObstacleTerm(ConstraintTerm):
    """Smooth penalty on surface distances to the modelled obstacles below the margin; as a
    constraint, a surface distance of at least the margin."""

    name = "obstacle"
    weight = weight("weight of dt sum_s sum_i,k softplus penalty on the surface-to-surface "
                    "distance")
    options = {"obstacle_margin": Field("float", 0.05, "m", "surface distance below which the "
                                        "obstacle penalty grows quadratically (the clearance "
                                        "held as a constraint)", minimum=0,
                                        strict_minimum=True)}

    def applies(self) -> bool:
        return super().applies() and bool(self.problem.obstacles)

    def penalty(self, trajectory: Trajectory) -> torch.Tensor:
        return self.problem.obstacle_penalty(trajectory.path).sum()

    def constraints(self, trajectory: Trajectory) -> dict[str, Constraint]:
        """The margin less the surface distance, per instant, agent and obstacle."""
        margin = self.problem.costs.obstacle_margin
        return {self.name: Constraint(margin - self.problem.surface_gaps(trajectory.path),
                                      margin)}

    @classmethod
    def memory_bytes(cls, size: ProblemSize) -> int:
        """The (S, N, K) surface distances to K obstacles and the penalty's temporaries."""
        return (2 * size.dimension + 6) * size.steps * size.agents * size.obstacles * (
            size.dtype_bytes)


@COST_TERMS.register
class KeyframeHold(ElementwiseTerm):
    """Kinetic energy over every keyframe's hold."""

    name = "keyframe_hold"
    weight = weight("weight of sum over the states of every keyframe hold of mean_i |v_i|^2 / "
                    "2", 10.0)

    def applies(self) -> bool:
        return super().applies() and len(self.problem.hold_states) > 0

    def value(self, trajectory: Trajectory) -> torch.Tensor:
        held = trajectory.velocities[self.problem.hold_states]
        return self.weight_value * 0.5 * squared_norms(held).mean(dim=-1).sum()

    def curvature(self, responses: Responses) -> torch.Tensor:
        held = responses.velocities[self.problem.hold_states.cpu()]
        return self.weight_value / self.agents * gram(held)


class LimitTerm(ConstraintTerm, ElementwiseTerm):
    """A show limit (:mod:`mascot_mj.plan.limits`) of the ``[safety]`` table, costed when the
    scenario has one."""

    def applies(self) -> bool:
        return super().applies() and self.problem.scenario.safety is not None


@COST_TERMS.register
class Separation(LimitTerm):
    """Pairs of agents closer than ``safety.min_distance`` plus the margin."""

    name = "separation"
    weight = weight("weight of dt sum_s sum over pairs closer than safety.min_distance of the "
                    "squared shortfall")

    def penalty(self, trajectory: Trajectory) -> torch.Tensor:
        return limits.separation_penalty(trajectory.path, self._limit(),
                                         neighbours=self.problem.neighbours)

    def constraints(self, trajectory: Trajectory) -> dict[str, Constraint]:
        """``limit - |x_i - x_j|`` over the pairs within the limit plus the multipliers' reach,
        keyed by ``(instant, i, j)``."""
        limit, count = self._limit(), trajectory.path.shape[-2]
        reach = self.problem.multipliers.reach(self.name, self.name)
        pairs, distances = limits.pair_distances(trajectory.path, self.problem.neighbours,
                                                 limit + reach)
        keys = (pairs[:, 0] * count + pairs[:, 1]) * count + pairs[:, 2]
        return {self.name: Constraint(limit - distances,
                                      self.problem.scenario.safety.min_distance, keys)}

    def _limit(self) -> float:
        safety = self.problem.scenario.safety
        return safety.min_distance * (1.0 + safety.margin)


@COST_TERMS.register
class SpeedLimit(LimitTerm):
    """Speeds beyond ``safety.max_speed_xy`` (horizontal) and ``max_speed_z``, less the margin."""

    name = "speed_limit"
    weight = weight("weight of dt sum_s sum_i squared excess over safety.max_speed_xy and "
                    "max_speed_z")

    def penalty(self, trajectory: Trajectory) -> torch.Tensor:
        scenario = self.problem.scenario
        return limits.speed_penalty(trajectory.path_velocities, scenario.safety,
                                    dimension=scenario.dimension)

    def constraints(self, trajectory: Trajectory) -> dict[str, Constraint]:
        """Horizontal (``speed_limit/xy``) and, in 3D, vertical (``speed_limit/z``) speed less
        the bound, per instant and agent."""
        scenario, velocities = self.problem.scenario, trajectory.path_velocities
        safety, inside = scenario.safety, 1.0 - scenario.safety.margin
        families = {f"{self.name}/xy": Constraint(
            limits.norm(velocities[..., :2]) - inside * safety.max_speed_xy,
            safety.max_speed_xy)}
        if scenario.dimension == 3:
            families[f"{self.name}/z"] = Constraint(
                velocities[..., 2].abs() - inside * safety.max_speed_z, safety.max_speed_z)
        return families


@COST_TERMS.register
class AccelLimit(LimitTerm):
    """Accelerations beyond ``safety.max_accel``, less the margin."""

    name = "accel_limit"
    weight = weight("weight of dt sum_s sum_i squared excess of |u| over safety.max_accel")

    def penalty(self, trajectory: Trajectory) -> torch.Tensor:
        return limits.accel_penalty(trajectory.controls, self.problem.scenario.safety)

    def constraints(self, trajectory: Trajectory) -> dict[str, Constraint]:
        """``|u|`` less the bound, per step and agent."""
        safety = self.problem.scenario.safety
        return {self.name: Constraint(limits.norm(trajectory.controls)
                                      - (1.0 - safety.margin) * safety.max_accel,
                                      safety.max_accel)}


@COST_TERMS.register
class Altitude(LimitTerm):
    """Costed in 3D whenever there is a bound: the floor of ``arena.ground`` or the safety
    altitudes (with or without a ``[safety]`` table)."""

    name = "altitude"
    weight = weight("weight of dt sum_s sum_i squared excursion below the floor (z < "
                    "agents.radius with arena.ground) or outside safety.min/max_altitude",
                    1000.0)

    def applies(self) -> bool:
        low, high = self.problem.scenario.altitude_bounds
        return (self.weight_value > 0 and self.problem.scenario.dimension == 3
                and (low is not None or high is not None))

    def penalty(self, trajectory: Trajectory) -> torch.Tensor:
        return limits.altitude_penalty(trajectory.path, *self.problem.scenario.altitude_bounds,
                                       margin=self._margin())

    def constraints(self, trajectory: Trajectory) -> dict[str, Constraint]:
        """Height below the floor (``altitude/low``) and above the ceiling
        (``altitude/high``), per instant and agent, for the bounds the scenario has.

        The ground (``arena.ground``, when ``safety.min_altitude`` does not lie above it) is
        taken ``optimiser.constraint_tolerance`` inside rather than ``safety.margin``: agents
        take off from it and land on it, so a reserve above it cannot be kept, and a violation
        within the tolerance still leaves every centre at least ``agents.radius`` high."""
        scenario = self.problem.scenario
        low, high = scenario.altitude_bounds
        heights, margin, families = trajectory.path[..., 2], self._margin(), {}
        if low is not None:
            floor = scenario.ground and low == scenario.agents.radius
            inside = scenario.optimiser.constraint_tolerance if floor else margin
            families[f"{self.name}/low"] = Constraint(low * (1.0 + inside) - heights, low)
        if high is not None:
            families[f"{self.name}/high"] = Constraint(heights - high * (1.0 - margin), high)
        return families

    def _margin(self) -> float:
        safety = self.problem.scenario.safety
        return limits.DEFAULT_MARGIN if safety is None else safety.margin


def cost_fields() -> dict[str, Field]:
    """The ``[costs]`` table: every registered term's weight, followed by its options."""
    fields: dict[str, Field] = {}
    for name, term in COST_TERMS.items():
        fields[name] = term.weight
        fields.update(term.options)
    return fields
