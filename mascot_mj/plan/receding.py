"""A re-solve over a receding horizon shorter than what remains of the run.

The horizon [t, t + H] stops before T, where the terminal costs live. Dropping them would leave
the agents nothing to aim for; costing the horizon's end state against the terminal shape would
ask them to arrive early. Instead the terminal terms are charged on the state at T that the end
state leads to when the rest of the plan in force (its ``tail`` controls after t + H, held fixed)
is followed. The dynamics are linear, so that state is exactly

    x_T = x_e + tau v_e + dx_tail,    v_T = v_e + dv_tail,

with ``tau`` the tail's duration and ``(dx_tail, dv_tail)`` the tail rolled out from rest. The
running terms (running shape, congestion, obstacles, effort) count over the H steps only: beyond
them the tail is what the next re-solve will revise. A horizon that reaches T is the ordinary
:class:`~mascot_mj.plan.costs.Problem`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from mascot_mj.plan.costs import Problem
from mascot_mj.plan.dynamics import rollout
from mascot_mj.scenario import Scenario


class RecedingProblem(Problem):
    """The MASCOT problem over the first ``steps`` of the remaining horizon, the rest of the
    plan in force (``tail``, (K, N, d), K >= 1) carrying its state to T for the terminal terms.

    Other parameters as :class:`~mascot_mj.plan.costs.Problem`.
    """

    def __init__(self, scenario: Scenario, *, tail: np.ndarray, positions: np.ndarray,
                 velocities: np.ndarray, steps: int, **placement):
        super().__init__(scenario, positions=positions, velocities=velocities, steps=steps,
                         **placement)
        tail = self.tensor(tail)
        if tail.dim() != 3 or len(tail) < 1 or tuple(tail.shape[1:]) != tuple(self.x0.shape):
            raise ValueError(f"tail must have shape (K >= 1, {', '.join(map(str, self.x0.shape))})"
                             f", got {tuple(tail.shape)}")
        rest = torch.zeros_like(self.x0)
        displacement, velocity = rollout(rest, rest, tail, dt=self.dt, substeps=self.substeps,
                                         integrator=self.integrator)
        self.tail_seconds = len(tail) * self.dt
        self.tail_displacement, self.tail_velocity = displacement[-1], velocity[-1]
        self.terminal_costs = scenario.costs
        # The parent's terminal terms are switched off; evaluate() charges them at T.
        self.costs = replace(scenario.costs, terminal_shape=0.0, terminal_velocity=0.0,
                             terminal_mean=0.0)

    def final_state(self, positions: torch.Tensor, velocities: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """State at T (N, d) reached from the horizon's end state (N, d) along the tail."""
        return (positions + self.tail_seconds * velocities + self.tail_displacement,
                velocities + self.tail_velocity)

    def evaluate(self, controls: torch.Tensor, *, plans: dict | None = None
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict]:
        """As :meth:`Problem.evaluate`, the terminal terms taken at the extrapolated state."""
        plans = plans or {}
        _, terms, used = super().evaluate(controls, plans=plans)
        positions, velocities = self.rollout(controls)
        x, v = self.final_state(positions[-1], velocities[-1])
        costs = self.terminal_costs
        if costs.terminal_shape > 0:
            match = self.terminal_match(x, plans.get("terminal"))
            terms["terminal_shape"] = costs.terminal_shape * match.cost
            used["terminal"] = match.plans
        terms["terminal_velocity"] = costs.terminal_velocity * 0.5 * (v ** 2).sum(dim=-1).mean()
        if costs.terminal_mean > 0:
            terms["terminal_mean"] = costs.terminal_mean * (
                (x.mean(dim=0) - self.mean_target) ** 2).sum()
        return sum(terms.values()), terms, used
