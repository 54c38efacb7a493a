"""The MASCOT objective: every cost term of the paper, batched over time steps.

Shape terms use plans computed on detached positions by a transport solver
(:mod:`mascot_mj.plan.transport`: exact by default, reusing the previous evaluation's plans); by
the envelope theorem the gradient of ``min_pi <pi, C(x)>`` is ``<pi*, dC/dx>``, so autograd
through ``C`` with the plan held fixed is the exact gradient wherever the optimal plan is unique.

State-dependent running terms are summed over the states x_1 .. x_S (x_0 is fixed and only adds a
constant) and multiplied by the control step dt, a rectangle rule for the paper's integrals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from mascot_mj.plan.constraints import Constraint, Multipliers
from mascot_mj.plan.dynamics import rollout
from mascot_mj.plan.neighbours import NeighbourList
from mascot_mj.plan.terms import COST_TERMS, ConstraintTerm, Trajectory, keyframe_rows
from mascot_mj.plan.transport import (
    ExactTransport,
    References,
    TransportPlan,
    chunks,
    make_transport,
    squared_norms,
)
from mascot_mj.scenario import Keyframe, Scenario, Shape
from mascot_mj.scenario.geometry import surface_distances

#: Sharpness of the obstacle penalty, in units of 1 / obstacle_margin.
OBSTACLE_SHARPNESS = 8.0
#: Largest block of keyframe cost matrices the terminal engine builds at once (bytes): below
#: glibc's 32 MiB mmap ceiling, so the blocks of a many-keyframe show reuse heap memory instead
#: of page-faulting fresh maps (``benchmarks/bench_keyframes.py``).
KEYFRAME_CHUNK_BYTES = 4 * 2 ** 20
#: Largest block of congestion kernels built at once (bytes); below it the kernel is dense.
CONGESTION_CHUNK_BYTES = 64 * 2 ** 20
#: From this many agents congestion sums over KD-tree neighbours instead of all pairs.
CONGESTION_NEIGHBOUR_AGENTS = 500
#: Neighbour cut-off in units of sigma: exp(-8.6^2 / 2) = 8.6e-17.
CONGESTION_CUTOFF = 8.6


def centred(points: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Subtract the (weighted) mean over the point axis: (..., N, d) -> (..., N, d)."""
    mean = points.mean(dim=-2, keepdim=True) if weights is None else (
        weights.unsqueeze(-1) * points).sum(dim=-2, keepdim=True)
    return points - mean


def box_normalised(points: torch.Tensor) -> torch.Tensor:
    """Divide (..., N, d) points by the largest side of their bounding box."""
    extent = (points.amax(dim=-2) - points.amin(dim=-2)).amax(dim=-1)
    return points / extent.clamp(min=torch.finfo(points.dtype).eps)[..., None, None]


class GaussianCongestion(torch.autograd.Function):
    """Pairwise Gaussian kernel sum with its gradient in closed form, in bounded memory.

    For ``K_ij = exp(-|x_i - x_j|^2 / (2 sigma^2))``, ``d/dx_i sum_{k != l} K_kl
    = -(2 / sigma^2) sum_j K_ij (x_i - x_j)``, formed in the forward pass (the backward pass only
    scales it), so no (..., N, N) kernel outlives its chunk: memory O(S N d) plus one chunk.
    Dense: the kernels of a chunk of steps of at most ``budget`` bytes (a batch that fits is one
    chunk, the plain dense form). Neighbours: per step, the pairs closer than
    :data:`CONGESTION_CUTOFF` sigma from a KD-tree (``scipy.spatial.cKDTree``); every dropped
    term is below exp(-CUTOFF^2 / 2) < 1e-16.
    """

    @staticmethod
    def forward(ctx, positions: torch.Tensor, sigma: float, budget: int, neighbours: bool
                ) -> torch.Tensor:
        """Kernel sums (...) of positions (..., N, d); the gradient is kept for backward."""
        flat = positions.reshape(-1, *positions.shape[-2:])
        values = flat.new_empty(len(flat))
        gradient = torch.empty_like(flat) if ctx.needs_input_grad[0] else None
        if neighbours:
            _neighbour_kernel(flat, sigma, values, gradient)
        else:
            _dense_kernel(flat, sigma, budget, values, gradient)
        if gradient is not None:
            ctx.save_for_backward(gradient.reshape(positions.shape))
        return values.reshape(positions.shape[:-2])

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor):
        """The kept gradient scaled by ``grad_output`` (...); none for the other inputs."""
        (gradient,) = ctx.saved_tensors
        return grad_output[..., None, None] * gradient, None, None, None


def _dense_kernel(flat, sigma, budget, values, gradient) -> None:
    count = flat.shape[-2]
    for part in chunks(len(flat), count, count, budget=budget):
        points = flat[part]
        # In place: one (B, N, N) array for the whole kernel.
        kernel = _pairwise_squared_distances(points).mul_(-0.5 / sigma ** 2).exp_()
        values[part] = kernel.sum(dim=(-2, -1)) - count
        if gradient is not None:
            gradient[part] = (points * kernel.sum(dim=-1, keepdim=True)).sub_(
                kernel @ points).mul_(-2.0 / sigma ** 2)


def _pairwise_squared_distances(points: torch.Tensor) -> torch.Tensor:
    """``|x_i - x_j|^2`` of points (B, N, d), (B, N, N), as one product of lifted points
    ``[x, |x|^2, 1] . [-2 x, 1, |x|^2]``: one (B, N, N) array, where adding the norms by
    broadcasting (:func:`~mascot_mj.plan.transport.plans.squared_distances`, whose rounding
    the assignments keep) builds a second (``benchmarks/bench_optimiser.py`` times both)."""
    norms = squared_norms(points).unsqueeze(-1)
    ones = torch.ones_like(norms)
    left = torch.cat([points, norms, ones], dim=-1)
    right = torch.cat([-2 * points, ones, norms], dim=-1)
    return torch.bmm(left, right.mT).clamp_(min=0)


def _neighbour_kernel(flat, sigma, values, gradient) -> None:
    host = flat.detach().cpu().numpy()
    for step, points in enumerate(flat):
        pairs = cKDTree(host[step]).query_pairs(CONGESTION_CUTOFF * sigma, output_type="ndarray")
        first, second = torch.as_tensor(pairs.T, device=flat.device)
        difference = points[first] - points[second]
        kernel = torch.exp(squared_norms(difference) * (-0.5 / sigma ** 2))
        values[step] = 2 * kernel.sum()
        if gradient is not None:
            pull = difference * (kernel * (-2.0 / sigma ** 2))[:, None]
            gradient[step] = torch.zeros_like(points).index_add_(0, first, pull).index_add_(
                0, second, -pull)


@dataclass(frozen=True)
class KeyframeTerm:
    """A keyframe as the objective sees it: the rollout state ``index`` where its shape and
    mean are costed (None when a re-solve starts after it, its hold still running), the
    scenario's ``keyframe``, the ``hold`` states whose velocities are costed, and ``key``, its
    name (``"terminal"`` for the last keyframe, ``"keyframe<k>"`` before it)."""

    index: int | None
    keyframe: Keyframe
    hold: slice
    key: str


@dataclass(frozen=True)
class KeyframeGroup:
    """Keyframes whose shapes are matched in one transport call, ``key`` their entry in the
    plans dict.

    One keyframe (the last one always; its ``key`` is the keyframe's): ``states`` is its rollout
    state index (the last keyframe, ``"terminal"``, is costed at the state at T),
    ``references`` its shape and ``mean_target`` (d,), the arithmetic of a scenario with a
    terminal shape only. K > 1 keyframes of one point count, uniform or not, and placement
    (``key`` ``"keyframes/<M> points/<weights>/<placement>"``): ``states`` (K,) indices in
    keyframe order, stacked ``references`` (K, M, d) and ``mean_target`` (K, d).
    """

    states: int | torch.Tensor
    references: References
    mean_target: torch.Tensor
    key: str


@dataclass(frozen=True)
class ShapeMatch:
    """The plans (statistics of shape (...)) and the differentiable transport cost (...)."""

    plans: TransportPlan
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

    Attributes
    ----------
    terminal_transport, running_transport
        The transport solvers (an exact :class:`~mascot_mj.plan.transport.warm.ExactTransport`
        for the terminal and keyframe shapes, the scenario's ``transport.solver`` for the
        running shape);
        they carry plans between evaluations, so replace them (not mutate the scenario) to
        compare solvers.
    """

    #: Control steps after this problem's horizon, fixed and not optimised, before T (0: the
    #: horizon reaches T; see :class:`~mascot_mj.plan.receding.RecedingProblem`).
    tail_steps = 0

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
        self.costs = scenario.costs
        self.obstacles = scenario.modelled_obstacles
        self._keyframes = self._keyframe_terms(scenario.keyframes)
        self.keyframe_groups = self._grouped(self._keyframes)
        #: Every hold's states (H,), for one gather of their velocities.
        self.hold_states = torch.as_tensor(np.concatenate(
            [np.arange(term.hold.start, term.hold.stop) for term in self._keyframes]
            + [np.zeros(0, dtype=np.int64)]), device=self.device)
        self._terminal = self._references(scenario.terminal.shape,
                                          centre=scenario.terminal.placement == "mean")
        self._running = self._references(scenario.running.shape, centre=True,
                                         normalise=scenario.running.normalise == "box")
        self.terminal_transport = ExactTransport(chunk_bytes=KEYFRAME_CHUNK_BYTES)
        self.running_transport = make_transport(scenario.transport)
        self.congestion_budget = CONGESTION_CHUNK_BYTES
        self.congestion_neighbours = scenario.agents.count >= CONGESTION_NEIGHBOUR_AGENTS
        #: Close pairs of agents along the path, kept between evaluations (separation).
        self.neighbours = NeighbourList()
        #: The augmented Lagrangian's multipliers while a constrained solve runs
        #: (:mod:`mascot_mj.plan.constraints`); None: limits are penalties.
        self.multipliers: Multipliers | None = None
        #: One object per registered cost term, in the order they are summed.
        self.terms = [term(self) for _, term in COST_TERMS.items()]

    @property
    def shape(self) -> tuple[int, int, int]:
        """Shape (S, N, d) of the controls."""
        return (self.steps, *self.x0.shape)

    def tensor(self, array) -> torch.Tensor:
        """``array`` as a tensor of this problem's dtype, on its device."""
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
                          spread=float(shape.weights @ squared_norms(points).cpu().numpy()))

    def _keyframe_terms(self, keyframes: tuple[Keyframe, ...]) -> list[KeyframeTerm]:
        """Keyframes on this problem's steps: a re-solve over the last ``steps`` (+
        ``tail_steps``) control steps drops the keyframes already passed (their state is fixed)
        and the passed part of holds. With a fixed tail, the last keyframe is costed at the
        state it leads to at T (:meth:`final_state`); earlier keyframes and holds inside the
        tail are left to the re-solve whose horizon reaches them."""
        end_index = self.steps + self.tail_steps
        offset = self.scenario.horizon.steps - end_index
        terms = []
        for k, keyframe in enumerate(keyframes):
            last = k == len(keyframes) - 1
            index = keyframe.step - offset
            end = min(index + keyframe.hold_steps, self.steps)
            if end < 1 or (index > self.steps and not last):
                continue
            hold = (slice(max(index, 1), end + 1) if keyframe.hold_steps and end >= index
                    else slice(0, 0))
            terms.append(KeyframeTerm(index=index if index >= 1 else None, keyframe=keyframe,
                                      hold=hold, key="terminal" if last else f"keyframe{k}"))
        return terms

    def _grouped(self, terms: list[KeyframeTerm]) -> list[KeyframeGroup]:
        """The keyframes with a state to cost, grouped for batched matching: earlier keyframes
        by point count, uniform weights or not, and placement (the transport path they take),
        a group of one as that keyframe alone; the last keyframe alone, so that a scenario
        without keyframes keeps the arithmetic of its one terminal shape."""
        groups: dict[tuple, list[KeyframeTerm]] = {}
        for term in terms:
            if term.index is None:
                continue
            weights = term.keyframe.shape.weights
            # The last keyframe comes last: its group is the dict's last.
            signature = ((term.key,) if term.key == "terminal" else (
                len(weights), bool(np.all(weights == weights[0])), term.keyframe.placement))
            groups.setdefault(signature, []).append(term)
        return [self._group(members, signature) for signature, members in groups.items()]

    def _group(self, members: list[KeyframeTerm], signature: tuple) -> KeyframeGroup:
        """One :class:`KeyframeGroup` of ``members`` (keyframe order) of one ``signature``
        (point count, uniform weights, placement)."""
        centre = members[0].keyframe.placement == "mean"
        if len(members) == 1:
            (term,) = members
            return KeyframeGroup(term.index, self._references(term.keyframe.shape, centre=centre),
                                 self.tensor(term.keyframe.mean_target), term.key)
        count, uniform, placement = signature
        points = self.tensor(np.stack([term.keyframe.shape.points for term in members]))
        weights = np.stack([term.keyframe.shape.weights for term in members])
        if centre:
            points = centred(points, self.tensor(weights))
        spread = (weights * squared_norms(points).cpu().numpy()).sum(axis=-1)
        index = np.array([term.index for term in members])
        return KeyframeGroup(
            states=torch.as_tensor(index, device=self.device),
            references=References(points, weights, centre, False, spread=spread),
            mean_target=self.tensor(np.stack([term.keyframe.mean_target for term in members])),
            key=f"keyframes/{count} points/{'uniform' if uniform else 'weighted'}/{placement}")

    def keyframe_states(self, group: KeyframeGroup, positions: torch.Tensor,
                         final_positions: torch.Tensor) -> torch.Tensor:
        """States of a group's keyframes, (K, N, d) ((N, d) for one keyframe), from the
        rollout's positions (S + 1, N, d) and the state at T (N, d).

        Only the last keyframe, at or beyond the horizon's end, is costed at T; an earlier one
        at the end of a receding horizon (:class:`~mascot_mj.plan.receding.RecedingProblem`)
        is costed at that state, not at T, which the fixed tail reaches later.
        """
        if isinstance(group.states, int):
            at_end = group.key == "terminal" and group.states >= self.steps
            return final_positions if at_end else positions[group.states]
        # One gather (not K selections, whose backward passes each fill an (S + 1, N, d) zero).
        return positions[group.states]

    def final_state(self, positions: torch.Tensor, velocities: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """State at T (N, d) from the horizon's end state (N, d): the same state here; a
        problem followed by fixed ``tail_steps`` (a receding re-solve) carries it along them."""
        return positions, velocities

    def rollout(self, controls: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and velocities (..., S + 1, N, d) under ``controls`` (..., S, N, d)."""
        return rollout(self.x0, self.v0, controls, dt=self.dt, substeps=self.substeps,
                       integrator=self.integrator)

    @staticmethod
    def placed(positions: torch.Tensor, references: References) -> torch.Tensor:
        """Positions (..., N, d) as ``references`` are matched: centred, normalised or as is."""
        if references.centre:
            positions = centred(positions)
        if references.normalise:
            positions = box_normalised(positions)
        return positions

    def match(self, positions: torch.Tensor, references: References, *, key: str,
              transport=None, plans: TransportPlan | None = None) -> ShapeMatch:
        """Transport cost of positions (..., N, d) to ``references``, per their placement.

        Parameters
        ----------
        key : str
            Cache entry of the solver's carried plans (one per matched sequence: ``terminal``,
            ``running``, a keyframe); the batch shape under one key must stay the same.
        transport : optional
            Solver; default the exact terminal engine.
        plans : TransportPlan, optional
            Plans to hold fixed (as for finite differences) instead of solving.
        """
        positions = self.placed(positions, references)
        if plans is None:
            with torch.no_grad():
                plans = (transport or self.terminal_transport).plan(positions, references,
                                                                     key=key)
        return ShapeMatch(plans, plans.cost(positions))

    def terminal_match(self, positions: torch.Tensor, plans: TransportPlan | None = None
                       ) -> ShapeMatch:
        """Exact EMD of positions (..., N, d) to the terminal shape, per the placement."""
        return self.match(positions, self._terminal, key="terminal",
                          transport=self.terminal_transport, plans=plans)

    def running_match(self, positions: torch.Tensor, plans: TransportPlan | None = None
                      ) -> ShapeMatch:
        """Transport cost of mean-centred (optionally box-normalised) positions (..., N, d) to
        the running shape, by ``running_transport``."""
        return self.match(positions, self._running, key="running",
                          transport=self.running_transport, plans=plans)

    def assignment(self, positions: torch.Tensor) -> np.ndarray:
        """Reference point each agent is matched to, (T, N, d) -> (T, N) integer indices.

        Matched against the running shape when it is costed (the paper's roles along the path);
        else, in a show (``[[keyframes]]``), each state takes the agent's place in the
        formation of the next keyframe (matched at that keyframe's state: K matches, not T);
        else against the terminal shape at every state.
        """
        running = self.costs.running_shape > 0
        if not running and "keyframes" in self.scenario.config:
            return self._keyframe_roles(positions)
        references, transport = ((self._running, self.running_transport) if running
                                 else (self._terminal, self.terminal_transport))
        with torch.no_grad():
            # Its own cache key: the whole path is another batch than the optimiser's.
            return self.match(positions, references, key="assignment",
                              transport=transport).plans.assigned

    def _keyframe_roles(self, positions: torch.Tensor) -> np.ndarray:
        """Each state's place (T, N) in the next keyframe's formation, positions (T, N, d)."""
        indices, roles = [], []
        with torch.no_grad():
            for group in self.keyframe_groups:
                states = self.keyframe_states(group, positions, positions[-1])
                assigned = self.match(states, group.references, key=f"roles/{group.key}",
                                      transport=self.terminal_transport).plans.assigned
                rows = keyframe_rows(self, group).numpy()
                indices.extend(rows.tolist())
                roles.extend(np.asarray(assigned).reshape(len(rows), -1))
        order = np.argsort(indices, kind="stable")
        indices, roles = np.asarray(indices)[order], np.stack(roles)[order]
        following = np.minimum(np.searchsorted(indices, np.arange(len(positions))),
                               len(indices) - 1)
        return roles[following]

    @property
    def terminal_references(self) -> References:
        """The terminal shape as matched (centred with placement = mean)."""
        return self._terminal

    @property
    def running_references(self) -> References:
        """The running shape as matched (mean-centred, box-normalised if asked)."""
        return self._running

    def transport_report(self, positions: torch.Tensor) -> dict:
        """The ``transport`` part of the plan report for a path (S + 1, N, d), by the running
        shape's solver (its ``report``)."""
        return self.running_transport.report(self, positions)

    def congestion(self, positions: torch.Tensor) -> torch.Tensor:
        """``sum_{i != j} exp(-|x_i - x_j|^2 / (2 sigma^2))``: positions (..., N, d) -> (...)."""
        return GaussianCongestion.apply(positions, self.costs.congestion_sigma,
                                        self.congestion_budget, self.congestion_neighbours)

    def surface_gaps(self, positions: torch.Tensor) -> torch.Tensor:
        """Surface-to-surface distances of positions (..., N, d) to the modelled obstacles,
        (..., N, K)."""
        return surface_distances(positions, self.obstacles, self.scenario.agents.radius)

    def obstacle_penalty(self, positions: torch.Tensor) -> torch.Tensor:
        """Smooth penalty on surface distances below the margin, positions (..., N, d) -> (...).

        ``(softplus(beta (m - g)) / beta)^2`` for surface gap g and margin m: about (m - g)^2
        inside the margin, exponentially small outside it, and smooth everywhere.
        """
        gaps = self.surface_gaps(positions)
        beta = OBSTACLE_SHARPNESS / self.costs.obstacle_margin
        soft = torch.nn.functional.softplus(beta * (self.costs.obstacle_margin - gaps)) / beta
        return (soft ** 2).sum(dim=(-2, -1))

    def constraint_terms(self) -> list[ConstraintTerm]:
        """The costed terms that are constraints under ``optimiser.constraints =
        "augmented-lagrangian"``."""
        return [term for term in self.terms
                if isinstance(term, ConstraintTerm) and term.applies()]

    def constraint_values(self, controls: torch.Tensor) -> dict[str, dict[str, Constraint]]:
        """Every constraint family of :meth:`constraint_terms` under ``controls`` (S, N, d), by
        term name, detached."""
        with torch.no_grad():
            positions, velocities = self.rollout(controls)
            final_positions, final_velocities = self.final_state(positions[-1], velocities[-1])
            trajectory = Trajectory(controls, positions, velocities, final_positions,
                                    final_velocities, self.dt)
            return {term.name: term.constraints(trajectory) for term in self.constraint_terms()}

    def evaluate(self, controls: torch.Tensor, *, plans: dict | None = None
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict]:
        """Total cost, each weighted term, and the plans used.

        Parameters
        ----------
        controls : torch.Tensor
            Accelerations (S, N, d).
        plans : dict, optional
            ``{"terminal": TransportPlan, "running": TransportPlan}`` (as returned; and an entry
            per group of earlier keyframes, see :class:`KeyframeGroup`) to hold plans fixed, as
            for finite differences; default: the solvers' plans.

        Notes
        -----
        The shape and mean terms are costed at every keyframe's state (the terminal shape is
        the last keyframe; a scenario without ``[[keyframes]]`` has that one keyframe at T),
        the keyframes of a group in one batched transport call.
        """
        positions, velocities = self.rollout(controls)
        final_positions, final_velocities = self.final_state(positions[-1], velocities[-1])
        trajectory = Trajectory(controls, positions, velocities, final_positions,
                                final_velocities, self.dt, plans=dict(plans or {}))
        zero = controls.new_zeros(())
        terms = {term.name: term.value(trajectory) if term.applies() else zero
                 for term in self.terms}
        return sum(terms.values()), terms, trajectory.used
