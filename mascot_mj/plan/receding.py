"""A re-solve over a receding horizon shorter than what remains of the run.

The horizon [t, t + H] stops before T, where the terminal costs live. Dropping them would leave
the agents nothing to aim for; costing the horizon's end state against the terminal shape would
ask them to arrive early. Instead the terminal terms are charged on the state at T that the end
state leads to when the rest of the plan in force (its ``tail`` controls after t + H, held fixed)
is followed. The dynamics are linear, so that state is exactly::

    x_T = x_e + tau v_e + dx_tail,    v_T = v_e + dv_tail,

with ``tau`` the tail's duration and ``(dx_tail, dv_tail)`` the tail rolled out from rest. The
running terms (running shape, congestion, obstacles, effort) count over the H steps only: beyond
them the tail is what the next re-solve will revise. A horizon that reaches T is the ordinary
:class:`~mascot_mj.plan.costs.Problem`.
"""

from __future__ import annotations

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
        tail = np.asarray(tail, dtype=float)
        count_dims = np.shape(positions)
        if tail.ndim != 3 or len(tail) < 1 or tail.shape[1:] != count_dims:
            raise ValueError(f"tail must have shape (K >= 1, {', '.join(map(str, count_dims))})"
                             f", got {tail.shape}")
        # Read by Problem.__init__ to place the keyframes on the horizon and its tail.
        self.tail_steps = len(tail)
        super().__init__(scenario, positions=positions, velocities=velocities, steps=steps,
                         **placement)
        rest = torch.zeros_like(self.x0)
        displacement, velocity = rollout(rest, rest, self.tensor(tail), dt=self.dt,
                                         substeps=self.substeps, integrator=self.integrator)
        self.tail_seconds = len(tail) * self.dt
        self.tail_displacement, self.tail_velocity = displacement[-1], velocity[-1]

    def final_state(self, positions: torch.Tensor, velocities: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """State at T (N, d) reached from the horizon's end state (N, d) along the tail."""
        return (positions + self.tail_seconds * velocities + self.tail_displacement,
                velocities + self.tail_velocity)
