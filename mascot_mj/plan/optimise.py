"""Direct shooting: the controls of a :class:`~mascot_mj.plan.costs.Problem` by torch.optim.

Controls stay inside the actuator bound by a clamp-free parameterisation,
``u = a tanh(theta / a)`` with ``a = agents.max_accel``: ``u ~ theta`` well inside the bound (so
conditioning is that of the unconstrained problem) and ``|u| < a`` always, so MuJoCo never clips
a plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

from mascot_mj.plan.costs import TERMS, Problem

#: Largest |u| / max_accel a warm start is mapped to (artanh is infinite at 1).
WARM_START_LIMIT = 1.0 - 1e-9


@dataclass
class Solution:
    """Result of :func:`solve`.

    ``controls`` (S, N, d); ``positions``, ``velocities`` (S + 1, N, d); ``history`` maps
    ``"total"`` and every term of :data:`~mascot_mj.plan.costs.TERMS` to an (iterations + 1,) array
    (index 0 is the initial guess); ``costs`` holds the final terms.
    """

    controls: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    history: dict[str, np.ndarray]
    costs: dict[str, float]
    iterations: int
    converged: bool
    stop_reason: str
    wall_seconds: float
    method: str
    evaluations: int = 0
    interrupted: bool = False


def _to_parameters(controls: torch.Tensor, bound: float) -> torch.Tensor:
    return bound * torch.atanh((controls / bound).clamp(-WARM_START_LIMIT, WARM_START_LIMIT))


def _to_controls(parameters: torch.Tensor, bound: float) -> torch.Tensor:
    return bound * torch.tanh(parameters / bound)


def _make_optimiser(parameters: torch.Tensor, options):
    if options.method == "lbfgs":
        return torch.optim.LBFGS([parameters], lr=options.learning_rate, max_iter=1,
                                 history_size=options.history_size,
                                 line_search_fn="strong_wolfe", tolerance_grad=0.0,
                                 tolerance_change=0.0), None
    if options.method == "adam":
        optimiser = torch.optim.Adam([parameters], lr=options.learning_rate)
    else:
        optimiser = torch.optim.SGD([parameters], lr=options.learning_rate)
    return optimiser, torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma=options.decay)


def _lbfgs_scale(problem: Problem, parameters: torch.Tensor, bound: float) -> float:
    """Factor that makes the initial gradient's largest entry one.

    torch's L-BFGS has absolute thresholds (it skips curvature pairs with y.s <= 1e-10 and ends
    line searches on brackets below 1e-9), so it only behaves the same on every problem when the
    objective it sees has a fixed gradient scale.
    """
    total, _, _ = problem.evaluate(_to_controls(parameters, bound))
    (gradient,) = torch.autograd.grad(total, parameters)
    largest = gradient.abs().max().item()
    return 1.0 / largest if largest > 0 and np.isfinite(largest) else 1.0


def solve(problem: Problem, *, initial_controls: np.ndarray | None = None,
          iterations: int | None = None, progress: bool = True,
          description: str = "optimise", time_budget: float | None = None) -> Solution:
    """Minimise the MASCOT objective.

    Parameters
    ----------
    problem : Problem
        The objective and dynamics.
    initial_controls : np.ndarray, optional
        Warm start (S, N, d); default zeros.
    iterations : int, optional
        Iteration cap; default the scenario's ``optimiser.iterations``.
    progress : bool
        Show a tqdm bar.
    time_budget : float, optional
        Wall-clock seconds; the loop stops after the first iteration that ends past it
        (``stop_reason = "time budget"``). Default: no budget.

    Returns
    -------
    Solution
        ``stop_reason`` is ``"tolerance"`` when both the relative change of J (``ftol``) and of
        u (``xtol``) fell below their tolerances in one iteration, ``"no descent"`` when a
        restarted L-BFGS line search found no decrease (a stationary point to machine
        precision), ``"iterations"`` at the cap, ``"non-finite cost"`` on overflow. The first
        two count as converged.
    """
    options = problem.scenario.optimiser
    bound = problem.scenario.agents.max_accel
    cap = options.iterations if iterations is None else iterations
    start = time.perf_counter()
    controls0 = (torch.zeros(problem.shape, dtype=problem.dtype, device=problem.device)
                 if initial_controls is None else problem.tensor(initial_controls))
    if tuple(controls0.shape) != problem.shape:
        raise ValueError(f"initial_controls must have shape {problem.shape}, "
                         f"got {tuple(controls0.shape)}")
    parameters = _to_parameters(controls0, bound).requires_grad_(True)
    optimiser, scheduler = _make_optimiser(parameters, options)
    scale = _lbfgs_scale(problem, parameters, bound) if options.method == "lbfgs" else 1.0
    history: dict[str, list[float]] = {name: [] for name in ("total", *TERMS)}
    evaluations = 0
    first_of_step = True

    def closure():
        # Every optimiser here evaluates the current point first in step(): that evaluation is
        # the history entry of the controls the step starts from, so nothing is evaluated twice.
        nonlocal evaluations, first_of_step
        evaluations += 1
        optimiser.zero_grad()
        total, terms, _ = problem.evaluate(_to_controls(parameters, bound))
        (total * scale).backward()
        if first_of_step:
            first_of_step = False
            history["total"].append(total.item())
            for name in TERMS:
                history[name].append(terms[name].item())
        return total * scale

    stop_reason = "iterations"
    iteration = 0
    previous_controls = None
    stalled = False
    # disable=None: tqdm draws only on a terminal, so logs and CI output stay readable.
    bar = tqdm(total=cap, desc=description, disable=None if progress else True, leave=False)
    try:
        while iteration < cap:
            iteration += 1
            first_of_step = True
            controls = _to_controls(parameters, bound).detach().clone()
            before = parameters.detach().clone()
            optimiser.step(closure)
            if scheduler is not None:
                scheduler.step()
            bar.update()
            cost = history["total"][-1]
            bar.set_postfix(J=f"{cost:.6g}")
            if not np.isfinite(cost):
                stop_reason = "non-finite cost"
                break
            if torch.equal(before, parameters.detach()):
                # A failed strong-Wolfe line search (the EMD plan switched inside the bracket)
                # leaves L-BFGS repeating the same direction forever: restart it from steepest
                # descent, and stop only when even that finds no decrease.
                if stalled:
                    stop_reason = "no descent"
                    break
                stalled = True
                optimiser, scheduler = _make_optimiser(parameters, options)
                continue
            stalled = False
            if previous_controls is not None:
                previous_cost = history["total"][-2]
                cost_change = abs(cost - previous_cost) <= options.ftol * max(abs(cost), 1e-300)
                step = torch.linalg.vector_norm(controls - previous_controls).item()
                control_change = step <= options.xtol * max(
                    torch.linalg.vector_norm(controls).item(), 1e-300)
                if cost_change and control_change:
                    stop_reason = "tolerance"
                    break
            previous_controls = controls
            if time_budget is not None and time.perf_counter() - start >= time_budget:
                stop_reason = "time budget"
                break
    except KeyboardInterrupt:
        # Shim of the optimiser work (best iterate on interrupt): the current iterate.
        stop_reason = "interrupted"
    bar.close()
    with torch.no_grad():
        controls = _to_controls(parameters, bound)
        total, terms, _ = problem.evaluate(controls)
        positions, velocities = problem.rollout(controls)
    history["total"].append(total.item())
    for name in TERMS:
        history[name].append(terms[name].item())
    return Solution(
        controls=controls.cpu().numpy(), positions=positions.cpu().numpy(),
        velocities=velocities.cpu().numpy(),
        history={name: np.asarray(values) for name, values in history.items()},
        costs={"total": total.item(), **{name: value.item() for name, value in terms.items()}},
        iterations=iteration, converged=stop_reason in ("tolerance", "no descent"),
        stop_reason=stop_reason,
        wall_seconds=time.perf_counter() - start, method=options.method,
        evaluations=evaluations, interrupted=stop_reason == "interrupted")
