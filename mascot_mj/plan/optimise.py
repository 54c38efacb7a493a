"""Direct shooting: the controls of a :class:`~mascot_mj.plan.costs.Problem` by torch.optim.

Controls stay inside the actuator bound by a clamp-free parameterisation,
``u = a tanh(theta / a)`` with ``a = agents.max_accel``: ``u ~ theta`` well inside the bound (so
conditioning is that of the unconstrained problem) and ``|u| < a`` always, so MuJoCo never clips
a plan. The optimisers work on ``theta``, so the gradient that decides convergence is
``dJ/dtheta = dJ/du (1 - (u / a)^2)``: small where J is stationary in the bound-respecting
parameters.

A solve returns the best iterate it evaluated (lowest J), never merely the last one, and calls
it converged only when its measured gradient passes ``optimiser.gtol`` (see
:func:`relative_gradient`).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

from mascot_mj.plan.costs import TERMS, Problem

#: Largest |u| / max_accel a warm start is mapped to (artanh is infinite at 1).
WARM_START_LIMIT = 1.0 - 1e-9

#: Most objective evaluations of one L-BFGS iteration (the strong-Wolfe line search gets all but
#: the first). torch's default for ``max_iter = 1`` is ``max_eval = 1``: no line search at all.
LINE_SEARCH_EVALUATIONS = 25

#: Armijo backtracking of ``gd``: sufficient-decrease constant, step factor per rejection, step
#: growth after an accepted step, and the most trial steps of one iteration.
ARMIJO_DECREASE = 1e-4
ARMIJO_SHRINK = 0.5
ARMIJO_GROW = 2.0
ARMIJO_TRIALS = 40

#: ``adam`` (or fixed-step ``gd``) has diverged when J exceeds this many times the larger of the
#: initial J and the best J seen.
DIVERGENCE_FACTOR = 10.0

#: Seconds between progress lines when stderr is not a terminal (no tqdm bar there).
PROGRESS_INTERVAL = 10.0


@dataclass
class Solution:
    """Result of :func:`solve`.

    ``controls`` (S, N, d); ``positions``, ``velocities`` (S + 1, N, d) are those of the best
    iterate (lowest J among every evaluation). ``history`` maps ``"total"`` and every term of
    :data:`~mascot_mj.plan.costs.TERMS` to an (iterations + 1,) array: entry k is the point
    iteration k started from (index 0 the initial guess) and the last entry is the returned best
    iterate. ``costs`` holds the returned iterate's terms.

    ``gradient_norm`` is ``max |dJ/dtheta|`` at the returned controls, ``relative_gradient``
    the same as :func:`relative_gradient` scales it, ``converged`` whether that passed ``gtol``.
    ``diverged`` flags a solve whose J blew up (see :data:`DIVERGENCE_FACTOR`); ``interrupted``
    a solve ended by KeyboardInterrupt (the caller should save what it needs and re-raise).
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
    gradient_norm: float = math.nan
    relative_gradient: float = math.nan
    gtol: float = math.nan
    diverged: bool = False
    interrupted: bool = False


def relative_gradient(gradient_norm: float, cost: float, *, bound: float,
                      floor: float) -> float:
    """The convergence measure ``max|dJ/dtheta| * a / max(J, floor)``.

    It is the largest first-order relative change of J when one control component moves by the
    whole actuator bound ``a``: dimensionless, independent of the cost weights' overall scale and
    of the number of agents and steps. ``floor`` keeps it finite when J is zero.
    """
    return gradient_norm * bound / max(abs(cost), floor)


class ArmijoDescent(torch.optim.Optimizer):
    """Gradient descent with a backtracking (Armijo) step: the paper's method without a
    hand-tuned step size.

    Each step tries ``x - t g`` from ``t = ARMIJO_GROW * t_previous`` (``lr`` at first), halving
    ``t`` until ``J(x - t g) <= J(x) - ARMIJO_DECREASE t |g|^2``; with no such ``t`` in
    ``ARMIJO_TRIALS`` trials the parameters stay where they are. So J never increases.
    """

    def __init__(self, params, *, lr: float):
        if not lr > 0:
            raise ValueError(f"lr must be positive, got {lr}")
        super().__init__(params, {"lr": lr})

    @torch.no_grad()
    def step(self, closure):  # type: ignore[override]
        closure = torch.enable_grad()(closure)
        loss = float(closure())
        parameters = [p for group in self.param_groups for p in group["params"]]
        start = [p.detach().clone() for p in parameters]
        gradients = [p.grad.detach().clone() for p in parameters]
        squared = sum(float((g * g).sum()) for g in gradients)
        state = self.state[parameters[0]]
        trial = state.get("step", self.param_groups[0]["lr"] / ARMIJO_GROW) * ARMIJO_GROW
        for _ in range(ARMIJO_TRIALS):
            for p, x, g in zip(parameters, start, gradients, strict=True):
                p.copy_(x - trial * g)
            value = float(closure())
            if value <= loss - ARMIJO_DECREASE * trial * squared:
                state["step"] = trial
                return value
            trial *= ARMIJO_SHRINK
        for p, x in zip(parameters, start, strict=True):
            p.copy_(x)
        state["step"] = trial
        return loss


def _to_parameters(controls: torch.Tensor, bound: float) -> torch.Tensor:
    return bound * torch.atanh((controls / bound).clamp(-WARM_START_LIMIT, WARM_START_LIMIT))


def _to_controls(parameters: torch.Tensor, bound: float) -> torch.Tensor:
    return bound * torch.tanh(parameters / bound)


def _make_optimiser(parameters: torch.Tensor, options):
    if options.method == "lbfgs":
        return torch.optim.LBFGS([parameters], lr=options.learning_rate, max_iter=1,
                                 max_eval=LINE_SEARCH_EVALUATIONS,
                                 history_size=options.history_size,
                                 line_search_fn="strong_wolfe"
                                 if options.line_search == "strong-wolfe" else None,
                                 tolerance_grad=0.0,
                                 tolerance_change=0.0), None
    if options.method == "gd" and options.line_search == "armijo":
        return ArmijoDescent([parameters], lr=options.learning_rate), None
    if options.method == "adam":
        optimiser = torch.optim.Adam([parameters], lr=options.learning_rate)
    else:
        optimiser = torch.optim.SGD([parameters], lr=options.learning_rate)
    return optimiser, torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma=options.decay)


def _monotone(options) -> bool:
    """Whether the method never accepts a step that raises J (so it cannot diverge)."""
    return options.line_search != "none"


def _objective_scale(problem: Problem, parameters: torch.Tensor, bound: float) -> float:
    """Factor that makes the initial gradient's largest entry one.

    torch's L-BFGS has absolute thresholds (it skips curvature pairs with y.s <= 1e-10 and ends
    line searches on brackets below 1e-9), so it only behaves the same on every problem when the
    objective it sees has a fixed gradient scale; the first Armijo trial step of ``gd`` is then
    ``learning_rate`` in the units of the controls.
    """
    total, _, _ = problem.evaluate(_to_controls(parameters, bound))
    (gradient,) = torch.autograd.grad(total, parameters)
    largest = gradient.abs().max().item()
    return 1.0 / largest if largest > 0 and np.isfinite(largest) else 1.0


class _Stop(Exception):
    """Ends a solve from inside an evaluation (time budget, divergence)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class _ProgressLines:
    """One line on stderr about every :data:`PROGRESS_INTERVAL` seconds (logs, CI, batch
    jobs), where tqdm draws nothing: the iteration under way, the best J so far and the rate."""

    def __init__(self, description: str, cap: int):
        self.description, self.cap = description, cap
        self.started = self.last = time.perf_counter()

    def update(self, iteration: int, cost: float) -> None:
        now = time.perf_counter()
        if now - self.last < PROGRESS_INTERVAL:
            return
        self.last = now
        rate = iteration / (now - self.started)
        print(f"{self.description}: iteration {iteration}/{self.cap}, J {cost:.6g}, "
              f"{rate:.2f} it/s", file=sys.stderr, flush=True)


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
        Show a tqdm bar on a terminal; elsewhere one line on stderr about every
        :data:`PROGRESS_INTERVAL` seconds.
    description : str
        Label of the progress bar and lines.
    time_budget : float, optional
        Seconds of wall clock; past it the solve ends with the best iterate so far.

    Returns
    -------
    Solution
        The best iterate evaluated. ``stop_reason`` is ``"gradient"`` when its relative gradient
        fell to ``gtol``, ``"tolerance"`` when the relative change of J (``ftol``) and of u
        (``xtol``) both fell below their tolerances in one iteration, ``"no descent"`` when a
        restarted L-BFGS line search (or a backtracking ``gd`` step) found no decrease,
        ``"iterations"`` at the cap, ``"time budget"``, ``"interrupted"`` (KeyboardInterrupt,
        also sets ``interrupted``), ``"diverged"`` (J above :data:`DIVERGENCE_FACTOR` times the
        start and the best) or ``"non-finite cost"``. Whatever the reason, ``converged`` is true
        only when the returned iterate's relative gradient is at most ``gtol``.
    """
    if time_budget is not None and not time_budget > 0:
        raise ValueError(f"time_budget must be positive seconds, got {time_budget}")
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
    scale = _objective_scale(problem, parameters, bound) if options.method != "adam" else 1.0
    history: dict[str, list[float]] = {name: [] for name in ("total", *TERMS)}
    best = {"cost": math.inf, "parameters": parameters.detach().clone(),
            "gradient_norm": math.nan}
    evaluations = 0
    first_of_step = True
    floor: list[float] = []  # the relative gradient's J floor, set at the first evaluation

    def closure():
        # Every optimiser here evaluates the current point first in step(): that evaluation is
        # the history entry of the controls the step starts from, so nothing is evaluated twice.
        nonlocal evaluations, first_of_step
        evaluations += 1
        optimiser.zero_grad()
        total, terms, _ = problem.evaluate(_to_controls(parameters, bound))
        (total * scale).backward()
        cost = total.item()
        if not floor:
            floor.append(max(abs(cost) * torch.finfo(problem.dtype).eps, sys.float_info.min))
        if first_of_step:
            first_of_step = False
            history["total"].append(cost)
            for name in TERMS:
                history[name].append(terms[name].item())
        if cost < best["cost"]:
            best.update(cost=cost, parameters=parameters.detach().clone(),
                        gradient_norm=parameters.grad.abs().max().item() / scale)
        if lines is not None:  # per evaluation: one L-BFGS iteration of a large problem is long
            lines.update(iteration, best["cost"])
        if time_budget is not None and time.perf_counter() - start > time_budget:
            raise _Stop("time budget")
        return total * scale

    def best_passes_gtol() -> bool:
        return relative_gradient(best["gradient_norm"], best["cost"], bound=bound,
                                 floor=floor[0]) <= options.gtol

    stop_reason = "iterations"
    iteration = 0
    previous_controls = None
    stalled = False
    # disable=None: tqdm draws only on a terminal, so logs and CI output stay readable.
    bar = tqdm(total=cap, desc=description, disable=None if progress else True, leave=False)
    lines = _ProgressLines(description, cap) if progress and bar.disable else None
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
            if best_passes_gtol():
                stop_reason = "gradient"
                break
            if not _monotone(options) and cost > DIVERGENCE_FACTOR * max(history["total"][0],
                                                                        best["cost"]):
                stop_reason = "diverged"
                break
            if torch.equal(before, parameters.detach()):
                # A failed strong-Wolfe line search (the EMD plan switched inside the bracket)
                # leaves L-BFGS repeating the same direction forever: restart it from steepest
                # descent, and stop only when even that finds no decrease.
                if stalled or options.method != "lbfgs":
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
    except _Stop as stop:
        stop_reason = stop.reason
    except KeyboardInterrupt:
        stop_reason = "interrupted"
    finally:
        bar.close()
    if not history["total"]:
        raise KeyboardInterrupt  # interrupted before the first evaluation: nothing to return
    return _solution(problem, best, history, options=options, bound=bound, floor=floor[0],
                     iterations=iteration, stop_reason=stop_reason, started=start,
                     evaluations=evaluations)


def _solution(problem: Problem, best: dict, history: dict[str, list[float]], *, options,
              bound: float, floor: float, iterations: int, stop_reason: str, started: float,
              evaluations: int) -> Solution:
    """The Solution of the best iterate (its terms and rollout evaluated once more)."""
    with torch.no_grad():
        controls = _to_controls(best["parameters"], bound)
        total, terms, _ = problem.evaluate(controls)
        positions, velocities = problem.rollout(controls)
    history["total"].append(total.item())
    for name in TERMS:
        history[name].append(terms[name].item())
    gradient = relative_gradient(best["gradient_norm"], best["cost"], bound=bound, floor=floor)
    return Solution(
        controls=controls.cpu().numpy(), positions=positions.cpu().numpy(),
        velocities=velocities.cpu().numpy(),
        history={name: np.asarray(values) for name, values in history.items()},
        costs={"total": total.item(), **{name: value.item() for name, value in terms.items()}},
        iterations=iterations, converged=bool(gradient <= options.gtol),
        stop_reason=stop_reason, wall_seconds=time.perf_counter() - started,
        method=options.method, evaluations=evaluations,
        gradient_norm=best["gradient_norm"], relative_gradient=gradient, gtol=options.gtol,
        diverged=stop_reason == "diverged", interrupted=stop_reason == "interrupted")
