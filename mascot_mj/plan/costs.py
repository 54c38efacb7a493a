"""The MASCOT objective: every cost term of the paper, batched over time steps.

Shape terms use exact EMD plans computed on detached cost matrices; by the envelope theorem
the gradient of ``min_pi <pi, C(x)>`` is ``<pi*, dC/dx>``, so autograd through ``C`` with the plan
held fixed is the exact gradient wherever the optimal plan is unique.

State-dependent running terms are summed over the states x_1 .. x_S (x_0 is fixed and only adds a
constant) and multiplied by the control step dt, a rectangle rule for the paper's integrals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mascot_mj.plan import limits
from mascot_mj.plan.dynamics import rollout
from mascot_mj.plan.transport import exact_plans
from mascot_mj.scenario import Keyframe, Scenario, Shape
from mascot_mj.scenario.geometry import surface_distances

TERMS = ("terminal_shape", "terminal_velocity", "terminal_mean", "effort", "running_shape",
         "congestion", "obstacle", "keyframe_hold", "separation", "speed_limit", "accel_limit",
         "altitude")

#: Sharpness of the obstacle penalty, in units of 1 / obstacle_margin.
OBSTACLE_SHARPNESS = 8.0


def centred(points: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Subtract the (weighted) mean over the point axis: (..., N, d) -> (..., N, d)."""
    mean = points.mean(dim=-2, keepdim=True) if weights is None else (
        weights.unsqueeze(-1) * points).sum(dim=-2, keepdim=True)
    return points - mean


def box_normalised(points: torch.Tensor) -> torch.Tensor:
    """Divide (..., N, d) points by the largest side of their bounding box."""
    extent = (points.amax(dim=-2) - points.amin(dim=-2)).amax(dim=-1)
    return points / extent.clamp(min=torch.finfo(points.dtype).eps)[..., None, None]


def squared_distances(points: torch.Tensor, references: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean cost matrices: (..., N, d), (..., M, d) -> (..., N, M).

    Expanded as |p|^2 + |r|^2 - 2 p.r so that no (..., N, M, d) temporary is built; clamped at
    zero against the expansion's rounding.
    """
    cross = points @ references.transpose(-1, -2)
    norms = (points ** 2).sum(dim=-1).unsqueeze(-1) + (references ** 2).sum(dim=-1).unsqueeze(-2)
    return (norms - 2 * cross).clamp(min=0)


class GaussianCongestion(torch.autograd.Function):
    """Pairwise Gaussian kernel sum with its gradient in closed form.

    For K_ij = exp(-|x_i - x_j|^2 / (2 sigma^2)), d/dx_i sum_{k != l} K_kl
    = -(2 / sigma^2) (x_i sum_j K_ij - sum_j K_ij x_j): two (N, N) products instead of autograd
    through every elementwise step of the (..., N, N) kernel.
    """

    @staticmethod
    def forward(ctx, positions: torch.Tensor, sigma: float) -> torch.Tensor:
        kernel = torch.exp(squared_distances(positions, positions) * (-0.5 / sigma ** 2))
        ctx.save_for_backward(positions, kernel)
        ctx.sigma = sigma
        return kernel.sum(dim=(-2, -1)) - positions.shape[-2]

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        positions, kernel = ctx.saved_tensors
        gradient = (positions * kernel.sum(dim=-1, keepdim=True) - kernel @ positions) * (
            -2.0 / ctx.sigma ** 2)
        return grad_output[..., None, None] * gradient, None


@dataclass(frozen=True)
class References:
    """A shape as the matching sees it: ``points`` (M, d) tensor, possibly centred and
    normalised; ``weights`` (M,); ``spread`` = sum_j b_j |z_j|^2."""

    points: torch.Tensor
    weights: np.ndarray
    centre: bool
    normalise: bool
    spread: float


@dataclass(frozen=True)
class KeyframeTerm:
    """A keyframe as the objective sees it: the rollout state ``index`` where its shape and
    mean are costed (None when a re-solve starts after it, its hold still running), its
    ``references``, ``mean_target`` (d,), the ``hold`` states whose velocities are costed, and
    ``key``, its name in the plans dict (``"terminal"`` for the last keyframe, ``"keyframe<k>"``
    before it)."""

    index: int | None
    references: References
    mean_target: torch.Tensor
    hold: slice
    key: str


@dataclass(frozen=True)
class ShapeMatch:
    """Exact plans (..., N, M) and the differentiable transport cost (...)."""

    plans: np.ndarray
    cost: torch.Tensor


class Problem:
    """A MASCOT optimal control problem on torch tensors.

    Parameters
    ----------
    scenario : Scenario
        Costs, shapes, obstacles and horizon.
    positions, velocities : np.ndarray, optional
        Initial state (N, d); default the scenario's start at rest.
    steps : int, optional
        Control steps to plan over (the remaining horizon when re-solving); default S.
    device, dtype : optional
        Torch placement; default the scenario's optimiser options.
    """

    def __init__(self, scenario: Scenario, *, positions: np.ndarray | None = None,
                 velocities: np.ndarray | None = None, steps: int | None = None,
                 device: str | torch.device | None = None, dtype: torch.dtype | None = None):
        self.scenario = scenario
        options = scenario.optimiser
        self.device = torch.device(device or options.device)
        self.dtype = dtype or getattr(torch, options.dtype)
        self.steps = scenario.horizon.steps if steps is None else steps
        self.dt = scenario.horizon.dt
        self.substeps = scenario.horizon.substeps
        self.integrator = scenario.horizon.integrator
        start = scenario.agents.start if positions is None else positions
        self.x0 = self.tensor(start)
        self.v0 = torch.zeros_like(self.x0) if velocities is None else self.tensor(velocities)
        self.agent_weights = np.full(scenario.agents.count, 1.0 / scenario.agents.count)
        self.costs = scenario.costs
        self.obstacles = scenario.modelled_obstacles
        self._keyframes = self._keyframe_terms(scenario.keyframes)
        self._terminal = self._references(scenario.terminal.shape,
                                          centre=scenario.terminal.placement == "mean")
        self._running = self._references(scenario.running.shape, centre=True,
                                         normalise=scenario.running.normalise == "box")

    @property
    def shape(self) -> tuple[int, int, int]:
        """Shape (S, N, d) of the controls."""
        return (self.steps, *self.x0.shape)

    def tensor(self, array) -> torch.Tensor:
        return torch.as_tensor(np.asarray(array, dtype=float), dtype=self.dtype,
                               device=self.device)

    def _references(self, shape: Shape, *, centre: bool, normalise: bool = False
                    ) -> References:
        points = self.tensor(shape.points)
        if centre:
            points = centred(points, self.tensor(shape.weights))
        if normalise:
            points = box_normalised(points)
        return References(points, shape.weights, centre, normalise,
                          spread=float(shape.weights @ (points ** 2).sum(dim=-1).cpu().numpy()))

    def _keyframe_terms(self, keyframes: tuple[Keyframe, ...]) -> list[KeyframeTerm]:
        """Keyframes on this problem's steps: a re-solve over the last ``steps`` control steps
        drops the keyframes already passed (their state is fixed) and the passed part of holds."""
        offset = self.scenario.horizon.steps - self.steps
        terms = []
        for k, keyframe in enumerate(keyframes):
            index = keyframe.step - offset
            end = min(index + keyframe.hold_steps, self.steps)
            if end < 1:
                continue
            hold = slice(max(index, 1), end + 1) if keyframe.hold_steps else slice(0, 0)
            terms.append(KeyframeTerm(
                index=index if index >= 1 else None,
                references=self._references(keyframe.shape, centre=keyframe.placement == "mean"),
                mean_target=self.tensor(keyframe.mean_target), hold=hold,
                key="terminal" if k == len(keyframes) - 1 else f"keyframe{k}"))
        return terms

    def rollout(self, controls: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and velocities (..., S + 1, N, d) under ``controls`` (..., S, N, d)."""
        return rollout(self.x0, self.v0, controls, dt=self.dt, substeps=self.substeps,
                       integrator=self.integrator)

    def _match(self, positions: torch.Tensor, references: References,
               plans: np.ndarray | None) -> ShapeMatch:
        if references.centre:
            positions = centred(positions)
        if references.normalise:
            positions = box_normalised(positions)
        if plans is None:
            with torch.no_grad():
                costs = squared_distances(positions, references.points)
            plans = exact_plans(costs.cpu().numpy(), self.agent_weights, references.weights)
        # <pi, C> expanded with the plan's marginals (rows sum to a, columns to b):
        # sum_i a_i |x_i|^2 + sum_j b_j |z_j|^2 - 2 sum_i x_i . (pi z)_i. Equal to the matrix
        # form, but autograd only sees (..., N, d) tensors instead of (..., N, M) ones.
        targets = self.tensor(plans) @ references.points
        cost = ((positions ** 2).sum(dim=(-2, -1)) / positions.shape[-2] + references.spread
                - 2 * (positions * targets).sum(dim=(-2, -1)))
        return ShapeMatch(plans, cost)

    def terminal_match(self, positions: torch.Tensor, plans: np.ndarray | None = None
                       ) -> ShapeMatch:
        """EMD of positions (..., N, d) to the terminal shape, per the placement."""
        return self._match(positions, self._terminal, plans)

    def running_match(self, positions: torch.Tensor, plans: np.ndarray | None = None
                      ) -> ShapeMatch:
        """EMD of mean-centred (optionally box-normalised) positions to the running shape."""
        return self._match(positions, self._running, plans)

    def assignment(self, positions: torch.Tensor) -> np.ndarray:
        """Reference point each agent is matched to, (T, N, d) -> (T, N) integer indices.

        Matched against the running shape when it is costed (the paper's roles along the path),
        else against the terminal shape.
        """
        match = self.running_match if self.costs.running_shape > 0 else self.terminal_match
        with torch.no_grad():
            return match(positions).plans.argmax(axis=-1)

    def congestion(self, positions: torch.Tensor) -> torch.Tensor:
        """sum_{i != j} exp(-|x_i - x_j|^2 / (2 sigma^2)) for positions (..., N, d) -> (...)."""
        return GaussianCongestion.apply(positions, self.costs.congestion_sigma)

    def obstacle_penalty(self, positions: torch.Tensor) -> torch.Tensor:
        """Smooth penalty on surface distances below the margin, positions (..., N, d) -> (...).

        ``(softplus(beta (m - g)) / beta)^2`` for surface gap g and margin m: about (m - g)^2
        inside the margin, exponentially small outside it, and smooth everywhere.
        """
        gaps = surface_distances(positions, self.obstacles, self.scenario.agents.radius)
        beta = OBSTACLE_SHARPNESS / self.costs.obstacle_margin
        soft = torch.nn.functional.softplus(beta * (self.costs.obstacle_margin - gaps)) / beta
        return (soft ** 2).sum(dim=(-2, -1))

    def evaluate(self, controls: torch.Tensor, *, plans: dict | None = None
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict]:
        """Total cost, each weighted term, and the plans used.

        Parameters
        ----------
        controls : torch.Tensor
            Accelerations (S, N, d).
        plans : dict, optional
            ``{"terminal": (N, M), "running": (S, N, M)}`` (and ``"keyframe<k>"``: (N, M) for
            every keyframe before the last) to hold plans fixed (as for finite differences);
            default: fresh exact plans.

        Notes
        -----
        The shape and mean terms are costed at every keyframe's state (the terminal shape is
        the last keyframe; a scenario without ``[[keyframes]]`` has that one keyframe at T).
        """
        plans = plans or {}
        positions, velocities = self.rollout(controls)
        costs, dt = self.costs, self.dt
        terms: dict[str, torch.Tensor] = {}
        used: dict[str, np.ndarray] = {}
        zero = controls.new_zeros(())
        for keyframe in self._keyframes:
            state = None if keyframe.index is None else positions[keyframe.index]
            if state is not None and costs.terminal_shape > 0:
                match = self._match(state, keyframe.references, plans.get(keyframe.key))
                terms["terminal_shape"] = terms.get("terminal_shape", zero) + (
                    costs.terminal_shape * match.cost)
                used[keyframe.key] = match.plans
            if state is not None and costs.terminal_mean > 0:
                terms["terminal_mean"] = terms.get("terminal_mean", zero) + costs.terminal_mean * (
                    (state.mean(dim=0) - keyframe.mean_target) ** 2).sum()
            if costs.keyframe_hold > 0 and keyframe.hold.stop > keyframe.hold.start:
                terms["keyframe_hold"] = terms.get("keyframe_hold", zero) + (
                    costs.keyframe_hold * 0.5 * (velocities[keyframe.hold] ** 2).sum(dim=-1)
                    .mean(dim=-1).sum())
        terms["terminal_velocity"] = costs.terminal_velocity * 0.5 * (
            velocities[-1] ** 2).sum(dim=-1).mean()
        terms["effort"] = costs.effort * dt * 0.5 * (controls ** 2).sum()
        path = positions[1:]
        if costs.running_shape > 0:
            match = self.running_match(path, plans.get("running"))
            terms["running_shape"] = costs.running_shape * dt * match.cost.sum()
            used["running"] = match.plans
        if costs.congestion > 0:
            terms["congestion"] = costs.congestion * dt * self.congestion(path).sum()
        if costs.obstacle > 0 and self.obstacles:
            terms["obstacle"] = costs.obstacle * dt * self.obstacle_penalty(path).sum()
        terms.update(limits.limit_terms(self.scenario, path, velocities[1:], controls, dt=dt))
        terms = {name: terms.get(name, zero) for name in TERMS}
        return sum(terms.values()), terms, used
