"""Coordinates in which direct shooting is well conditioned.

Through the double integrator a control at step j moves every later state, so the curvature of
a terminal or keyframe term in the controls is a sum of rank-one matrices of lever arms that grow
with the time left, while the effort term adds ``w dt`` to the diagonal: at show scale (hundreds
of steps, weights 1e3 against 1e-2) the Hessian's condition number reaches 1e8 and L-BFGS stalls
far from a stationary point.

The quadratic terms treat every agent and every axis alike (an agent's transport marginal is
always 1/N), so their curvature in one agent's controls along one axis is one S x S matrix H,
the sum of each term's :meth:`~mascot_mj.plan.terms.CostTerm.curvature`. With its Cholesky factor
``H = L L^T`` the optimiser works on ``w = L^T theta``: the quadratic model has unit curvature in
w, and the non-quadratic terms (limits, obstacles, congestion) keep their local shape. H is the
curvature in the controls u; the optimiser's parameters are theta (``u = a tanh(theta / a)``),
whose curvature is about ``D H D`` with ``D = du/dtheta``, so each solve scales the factor by D
at its start (:meth:`DynamicsPreconditioner.at`). It is a change of variables only: J, its
minimisers and the convergence test (on ``dJ/dtheta``) are those of the unpreconditioned
problem. The mapping costs two triangular solves over the (S, N d) parameters per evaluation.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch

from mascot_mj.plan.dynamics import rollout

#: Ridge added to H, relative to its mean diagonal: keeps the factor well defined when no term
#: curves some control (an effort weight of 0).
RIDGE = 1e-9
#: Smallest slope du/dtheta the factor is scaled by: a control at the bound (slope 0) would
#: otherwise make its coordinate infinitely stiff.
SLOPE_FLOOR = 1e-2


@dataclass(frozen=True)
class Responses:
    """States of one agent along one axis per unit control at each step: ``positions`` and
    ``velocities`` (S + 1, S), entry (k, j) the state k reached from rest at 0 under a unit
    control at step j alone; ``dt`` the control step."""

    positions: torch.Tensor
    velocities: torch.Tensor
    dt: float


class Identity:
    """No preconditioning: ``w = theta``."""

    name = "none"

    def parameters(self, variables: torch.Tensor) -> torch.Tensor:
        """theta (S, N, d) of the optimiser's variables w (S, N, d)."""
        return variables

    def variables(self, parameters: torch.Tensor) -> torch.Tensor:
        """w (S, N, d) of theta (S, N, d)."""
        return parameters

    def gradient(self, gradient: torch.Tensor) -> torch.Tensor:
        """dJ/dw (S, N, d) of dJ/dtheta (S, N, d)."""
        return gradient

    def at(self, parameters: torch.Tensor, *, bound: float) -> Identity:
        """The preconditioner for a solve starting from theta (S, N, d) under the control
        bound ``bound``."""
        return self


class DynamicsPreconditioner(Identity):
    """``w = L^T theta`` with ``L L^T = H``, the quadratic terms' curvature (see the module).

    Parameters
    ----------
    problem : Problem
        Its terms' :meth:`~mascot_mj.plan.terms.CostTerm.curvature` and its dynamics.
    """

    name = "dynamics"

    def __init__(self, problem):
        steps = problem.steps
        impulses = torch.eye(steps, dtype=problem.dtype, device=problem.device)[:, :, None]
        rest = impulses.new_zeros(steps, 1)
        positions, velocities = rollout(rest, rest, impulses, dt=problem.dt,
                                        substeps=problem.substeps,
                                        integrator=problem.integrator)
        responses = Responses(positions[..., 0], velocities[..., 0], problem.dt)
        hessian = impulses.new_zeros(steps, steps)
        for term in problem.terms:
            if term.applies():
                curvature = term.curvature(responses)
                if curvature is not None:
                    hessian = hessian + curvature
        diagonal = hessian.diagonal().mean()
        scale = diagonal if diagonal > 0 else hessian.new_ones(())
        hessian = hessian / scale + RIDGE * torch.eye(steps, dtype=hessian.dtype,
                                                      device=hessian.device)
        self.factor = torch.linalg.cholesky(hessian)
        self.slope: torch.Tensor | float = 1.0

    def at(self, parameters: torch.Tensor, *, bound: float) -> DynamicsPreconditioner:
        """This factor with the slope ``D = du/dtheta = 1 - tanh(theta / a)^2`` at ``theta``
        (S, N, d): the curvature in theta is about ``D H D``, whose factor is ``D L``."""
        located = copy.copy(self)
        located.slope = (1.0 - torch.tanh(parameters.detach() / bound) ** 2).clamp(
            min=SLOPE_FLOOR)
        return located

    def parameters(self, variables: torch.Tensor) -> torch.Tensor:
        flat = variables.reshape(variables.shape[0], -1)
        return torch.linalg.solve_triangular(self.factor.mT, flat, upper=True).reshape(
            variables.shape) / self.slope

    def variables(self, parameters: torch.Tensor) -> torch.Tensor:
        scaled = (parameters * self.slope).reshape(parameters.shape[0], -1)
        return (self.factor.mT @ scaled).reshape(parameters.shape)

    def gradient(self, gradient: torch.Tensor) -> torch.Tensor:
        flat = (gradient / self.slope).reshape(gradient.shape[0], -1)
        return torch.linalg.solve_triangular(self.factor, flat, upper=False).reshape(
            gradient.shape)


def make_preconditioner(problem) -> Identity:
    """The preconditioner ``optimiser.preconditioner`` names, for ``problem``."""
    if problem.scenario.optimiser.preconditioner == "dynamics":
        return DynamicsPreconditioner(problem)
    return Identity()
