"""Direct shooting: the controls of a :class:`~mascot_mj.plan.costs.Problem` by L-BFGS (scipy's
L-BFGS-B on torch gradients), backtracking gradient descent or Adam (torch.optim).

L-BFGS is scipy's rather than torch's: a ``torch.optim`` optimiser imports ``torch._dynamo`` at
its first step, a one-off cost that dominates a small solve in a fresh process
(``benchmarks/bench_optimiser.py`` times cold solves).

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

import dataclasses
import math
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.optimize
import torch
from tqdm.auto import tqdm

from mascot_mj.plan.allocator import reused_heap
from mascot_mj.plan.constraints import Multipliers
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.precondition import Identity, make_preconditioner

#: Largest ``|u| / max_accel`` a warm start is mapped to (artanh is infinite at 1).
WARM_START_LIMIT = 1.0 - 1e-9

#: Most objective evaluations of one L-BFGS line search (scipy's ``maxls``). A search that gets a
#: single evaluation (torch's default for ``LBFGS(max_iter=1)``) cannot reject a first step.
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

#: Below this many agents a solve runs torch on one thread when ``optimiser.threads`` is 0:
#: parallel regions on such small tensors save nothing and stall behind any other load on the
#: cores.
THREADED_AGENTS = 200

#: Seconds between progress lines when stderr is not a terminal (no tqdm bar there).
PROGRESS_INTERVAL = 10.0


@dataclass
class Solution:
    """Result of :func:`solve`.

    ``controls`` (S, N, d); ``positions``, ``velocities`` (S + 1, N, d) are those of the best
    iterate (lowest J among every evaluation). ``history`` maps ``"total"`` and every term of
    the problem (:data:`~mascot_mj.plan.terms.COST_TERMS`) to an (iterations + 1,) array: entry
    k is the point iteration k started from (index 0 the initial guess) and the last entry is
    the returned best iterate. ``costs`` holds the returned iterate's terms.

    ``gradient_norm`` is ``max |dJ/dtheta|`` at the returned controls, ``relative_gradient``
    the same as :func:`relative_gradient` scales it, ``converged`` whether that passed ``gtol``.
    ``diverged`` flags a solve whose J blew up (see :data:`DIVERGENCE_FACTOR`); ``interrupted``
    a solve ended by KeyboardInterrupt (the caller should save what it needs and re-raise).

    ``constraints`` is None for a penalty solve; with ``optimiser.constraints =
    "augmented-lagrangian"`` it reports the outer iterations, the largest relative
    ``violation`` against its ``tolerance``, and per constraint family the violation and the
    multipliers (:class:`~mascot_mj.plan.constraints.FamilyReport`). J is then the augmented
    Lagrangian of the last inner solve, and ``converged`` also needs the violation within the
    tolerance.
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
    constraints: dict | None = None
    outer_iterations: int = 1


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
        """One iteration; ``closure`` evaluates J and sets the gradient. Returns the J of the
        accepted point (the start's when no trial step decreased it)."""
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
    """The torch optimiser of ``gd`` or ``adam`` (L-BFGS is scipy's, see :func:`_lbfgs`)."""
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


class _Stop(Exception):
    """Ends a solve from inside an evaluation (time budget, non-finite cost)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class _ProgressLines:
    """One line on stderr about every :data:`PROGRESS_INTERVAL` seconds (logs, CI, batch
    jobs), where tqdm draws nothing: the iteration under way, the best J so far and the rate."""

    def __init__(self, description: str, cap: int):
        self.description, self.cap = description, cap
        self.started = self.last = time.perf_counter()

    def update(self, completed: int, cost: float) -> None:
        """``completed`` iterations are done; the next is under way."""
        now = time.perf_counter()
        if now - self.last < PROGRESS_INTERVAL:
            return
        self.last = now
        rate = completed / (now - self.started)
        print(f"{self.description}: iteration {completed + 1}/{self.cap}, J {cost:.6g}, "
              f"{rate:.2f} it/s", file=sys.stderr, flush=True)


class _Evaluation(NamedTuple):
    """What an evaluation of :class:`_Objective` leaves: the optimiser's variables (S, N, d),
    J, its weighted terms and the controls (S, N, d) they map to."""

    variables: torch.Tensor
    cost: float
    terms: dict
    controls: torch.Tensor


class _Objective:
    """The objective a solve's optimiser sees, and what every evaluation leaves behind.

    A call returns J and dJ/dtheta at ``theta``, both multiplied by ``scale``: fixed at the first
    evaluation so that the initial gradient's largest entry is one (unless ``scaled`` is false).
    The optimisers' absolute thresholds (curvature pairs, line-search brackets) then mean the same
    on every problem, and the first trial step of ``gd`` is ``learning_rate`` in control units.
    Every call counts an evaluation, keeps the lowest-J iterate (``best``), prints progress lines
    and enforces the time budget.
    """

    def __init__(self, problem: Problem, initial: torch.Tensor, *, bound: float, scaled: bool,
                 started: float, time_budget: float | None, lines: _ProgressLines | None,
                 precondition: Identity, plans: dict | None = None):
        self.problem, self.bound, self.precondition = problem, bound, precondition
        self.plans = plans
        self.scale = None if scaled else 1.0
        self.started, self.time_budget, self.lines = started, time_budget, lines
        self.history: dict[str, list[float]] = {name: [] for name in (
            "total", *(term.name for term in problem.terms))}
        self.best = {"cost": math.inf, "parameters": initial.detach().clone(),
                     "gradient_norm": math.nan}
        self.evaluations = 0
        self.iteration = 0  # completed iterations
        self.earlier = 0  # iterations of the solve's earlier inner solves (progress lines)
        self.floor = math.nan  # the relative gradient's J floor, set at the first evaluation
        self.last: _Evaluation | None = None

    def controls(self, variables: torch.Tensor) -> torch.Tensor:
        """The controls (S, N, d) of the optimiser's variables (S, N, d)."""
        return _to_controls(self.precondition.parameters(variables), self.bound)

    def __call__(self, variables: torch.Tensor) -> tuple[float, torch.Tensor]:
        self.evaluations += 1
        theta = self.precondition.parameters(variables.detach()).requires_grad_(True)
        controls = _to_controls(theta, self.bound)
        total, terms, _ = self.problem.evaluate(controls, plans=self.plans)
        (gradient,) = torch.autograd.grad(total, theta)
        cost = total.item()
        largest = gradient.abs().max().item()
        gradient = self.precondition.gradient(gradient)
        if self.evaluations == 1:
            self.floor = max(abs(cost) * torch.finfo(self.problem.dtype).eps,
                             sys.float_info.min)
        if self.scale is None:
            steepest = gradient.abs().max().item()
            self.scale = 1.0 / steepest if steepest > 0 and np.isfinite(steepest) else 1.0
        self.last = _Evaluation(variables.detach(), cost, terms, controls.detach())
        if cost < self.best["cost"]:
            self.best.update(cost=cost, parameters=theta.detach().clone(),
                             gradient_norm=largest)
        if self.lines is not None:  # per evaluation: one iteration of a large problem is long
            self.lines.update(self.earlier + self.iteration, self.best["cost"])
        if self.time_budget is not None and time.perf_counter() - self.started > self.time_budget:
            raise _Stop("time budget")
        return cost * self.scale, gradient * self.scale

    def record(self) -> None:
        """Append the last evaluation to the history."""
        cost, terms = self.last.cost, self.last.terms
        self.history["total"].append(cost)
        for name, value in terms.items():
            self.history[name].append(value.item())

    def best_passes(self, gtol: float) -> bool:
        return relative_gradient(self.best["gradient_norm"], self.best["cost"], bound=self.bound,
                                 floor=self.floor) <= gtol


def _stalled(options, costs: list[float], controls: torch.Tensor,
             previous: torch.Tensor | None) -> bool:
    """Whether one iteration changed J by at most ``ftol`` and u by at most ``xtol``
    (relatively): ``costs`` ends with the J before and after it, ``controls`` and ``previous``
    the controls after and before it."""
    if previous is None or len(costs) < 2:
        return False
    cost = costs[-1]
    cost_change = abs(cost - costs[-2]) <= options.ftol * max(abs(cost), 1e-300)
    step = torch.linalg.vector_norm(controls - previous).item()
    return cost_change and step <= options.xtol * max(
        torch.linalg.vector_norm(controls).item(), 1e-300)


def _lbfgs(objective: _Objective, theta: torch.Tensor, *, options, cap: int, bar) -> str:
    """L-BFGS by ``scipy.optimize.minimize(method="L-BFGS-B")`` (no bounds: the tanh map keeps
    the controls bounded) with its Moré-Thuente line search (strong Wolfe conditions), up to
    :data:`LINE_SEARCH_EVALUATIONS` evaluations a search. scipy's stopping tests are switched
    off (``ftol = gtol = 0``): the solve's own tests end it from the callback. When a search
    fails L-BFGS-B has already retried from steepest descent, so a failure is final."""
    shape, device, dtype = theta.shape, theta.device, theta.dtype
    reason = None  # set by the callback when the solve's own tests end it
    previous = objective.controls(theta)  # the controls before the iteration

    def value_and_gradient(x: np.ndarray) -> tuple[float, np.ndarray]:
        cost, gradient = objective(torch.from_numpy(x).to(device=device, dtype=dtype)
                                   .reshape(shape))
        if not objective.history["total"]:  # scipy evaluates the initial guess first
            objective.record()
        if not np.isfinite(cost):
            raise _Stop("non-finite cost")
        return cost, gradient.detach().to("cpu", torch.float64).numpy().ravel()

    def callback(intermediate_result) -> None:
        nonlocal previous, reason
        objective.iteration += 1
        x = torch.from_numpy(intermediate_result.x).to(device=device, dtype=dtype).reshape(shape)
        if not torch.equal(objective.last.variables, x):
            objective(x)  # L-BFGS-B ends a line search on its last trial; this is a safeguard
        objective.record()
        bar.update()
        bar.set_postfix(J=f"{objective.history['total'][-1]:.6g}")
        controls = objective.last.controls  # the iterate's, evaluated just now
        if objective.best_passes(options.gtol):
            reason = "gradient"
        elif _stalled(options, objective.history["total"], controls, previous):
            reason = "tolerance"
        previous = controls
        if reason:
            raise StopIteration

    initial = theta.detach().to("cpu", torch.float64).numpy().ravel()
    # L-BFGS-B's vector operations go through scipy's OpenBLAS, whose idle threads spin between
    # calls and take the cores from torch. Its vectors are O(S N d): one thread is plenty.
    # Imported here, not with the module: threadpoolctl's import sets KMP_DUPLICATE_LIB_OK in
    # os.environ, and importing this package must leave the environment alone.
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        result = scipy.optimize.minimize(
            value_and_gradient, initial, jac=True, method="L-BFGS-B", callback=callback,
            options={"maxiter": cap, "maxfun": np.iinfo(np.int32).max,
                     "maxcor": options.history_size, "maxls": LINE_SEARCH_EVALUATIONS,
                     "ftol": 0.0, "gtol": 0.0})
    if reason:
        return reason
    if result.status == 1:
        return "iterations"
    return "gradient" if objective.best_passes(options.gtol) else "no descent"


def _torch_steps(objective: _Objective, theta: torch.Tensor, *, options, cap: int, bar) -> str:
    """``gd`` or ``adam`` by a torch optimiser, one step per iteration."""
    parameters = theta.detach().clone().requires_grad_(True)
    optimiser, scheduler = _make_optimiser(parameters, options)
    first_of_step = True

    def closure():
        # Every optimiser here evaluates the current point first in step(): that evaluation is
        # the history entry of the controls the step starts from, so nothing is evaluated twice.
        nonlocal first_of_step
        cost, gradient = objective(parameters)
        parameters.grad = gradient
        if first_of_step:
            first_of_step = False
            objective.record()
        return cost

    previous_controls = None
    while objective.iteration < cap:
        first_of_step = True
        controls = objective.controls(parameters).detach().clone()
        before = parameters.detach().clone()
        optimiser.step(closure)
        objective.iteration += 1
        if scheduler is not None:
            scheduler.step()
        bar.update()
        history = objective.history["total"]
        bar.set_postfix(J=f"{history[-1]:.6g}")
        if not np.isfinite(history[-1]):
            return "non-finite cost"
        if objective.best_passes(options.gtol):
            return "gradient"
        if not _monotone(options) and history[-1] > DIVERGENCE_FACTOR * max(
                history[0], objective.best["cost"]):
            return "diverged"
        if torch.equal(before, parameters.detach()):
            return "no descent"  # a backtracking step found no decrease
        if _stalled(options, history, controls, previous_controls):
            return "tolerance"
        previous_controls = controls
    return "iterations"


@contextmanager
def intra_op_threads(problem: Problem):
    """torch's intra-op thread count for solving ``problem`` (``optimiser.threads``; 0: one
    thread below :data:`THREADED_AGENTS` agents, else unchanged), restored afterwards."""
    requested = problem.scenario.optimiser.threads
    if requested == 0:
        requested = 1 if problem.shape[1] < THREADED_AGENTS else torch.get_num_threads()
    previous = torch.get_num_threads()
    torch.set_num_threads(requested)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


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
        (``xtol``) both fell below their tolerances in one iteration, ``"no descent"`` when the
        L-BFGS line search (also from steepest descent) or a backtracking ``gd`` step found no
        decrease, ``"iterations"`` at the cap, ``"time budget"``, ``"interrupted"``
        (KeyboardInterrupt, also sets ``interrupted``), ``"diverged"`` (J above
        :data:`DIVERGENCE_FACTOR` times the start and the best) or ``"non-finite cost"``.
        Whatever the reason, ``converged`` is true only when the returned iterate's relative
        gradient is at most ``gtol``.
    """
    if time_budget is not None and not time_budget > 0:
        raise ValueError(f"time_budget must be positive seconds, got {time_budget}")
    options = problem.scenario.optimiser
    bound = problem.scenario.agents.max_accel
    cap = options.iterations if iterations is None else iterations
    start = time.perf_counter()
    theta = _initial_parameters(problem, initial_controls, bound=bound)
    # disable=None: tqdm draws only on a terminal, so logs and CI output stay readable.
    bar = tqdm(total=cap, desc=description, disable=None if progress else True, leave=False)
    lines = _ProgressLines(description, cap) if progress and bar.disable else None
    try:
        with reused_heap():
            if _outer(problem):
                return _outer_solves(problem, theta, options=options, cap=cap, bar=bar,
                                     lines=lines, started=start, time_budget=time_budget)
            objective = _Objective(problem, theta, bound=bound, scaled=options.method != "adam",
                                   started=start, time_budget=time_budget, lines=lines,
                                   precondition=make_preconditioner(problem).at(theta,
                                                                                bound=bound))
            stop_reason = _run_method(objective, theta, options=options, cap=cap, bar=bar)
    finally:
        bar.close()
    _check_started(objective)
    return _solution(problem, objective, options=options, iterations=objective.iteration,
                     stop_reason=stop_reason, started=start)


def _check_started(objective: _Objective) -> None:
    """Raise KeyboardInterrupt when ``objective`` was interrupted before its first evaluation
    (nothing to return); give a solve stopped inside it that evaluation as its history."""
    if objective.last is None:
        raise KeyboardInterrupt
    if not objective.history["total"]:
        objective.record()


#: Relative-gradient tolerance of the first inner solve of a solve in several (constraints,
#: held plans, a preconditioner), divided by ``INNER_TOLERANCE_DECREASE`` at each outer
#: iteration down to ``gtol``: early multipliers and held plans are rough, so solving their
#: problem tightly is wasted work.
INITIAL_INNER_TOLERANCE = 1e-2
INNER_TOLERANCE_DECREASE = 10.0
#: Stop reasons that end the outer loop as well as an inner solve.
FINAL_REASONS = ("time budget", "interrupted", "non-finite cost", "diverged")


def _outer(problem: Problem) -> bool:
    """Whether ``problem`` is solved by :func:`_outer_solves`: constraints held by the augmented
    Lagrangian, transport plans held between re-solves, or a preconditioner whose slope is
    refreshed at each inner solve's start."""
    options = problem.scenario.optimiser
    return (options.plans == "held" or options.preconditioner != "none"
            or (options.constraints == "augmented-lagrangian"
                and bool(problem.constraint_terms())))


@dataclass
class _Fresh:
    """J, ``max |dJ/dtheta|`` and the plans used at a point where every plan was solved."""

    cost: float
    gradient_norm: float
    plans: dict


def _fresh(problem: Problem, theta: torch.Tensor, *, bound: float) -> _Fresh:
    """Evaluate J and its gradient at ``theta`` (S, N, d) with every plan solved afresh."""
    theta = theta.detach().requires_grad_(True)
    total, _, plans = problem.evaluate(_to_controls(theta, bound))
    (gradient,) = torch.autograd.grad(total, theta)
    return _Fresh(total.item(), gradient.abs().max().item(), plans)


def _outer_solves(problem: Problem, theta: torch.Tensor, *, options, cap: int, bar,
                  lines: _ProgressLines | None, started: float,
                  time_budget: float | None) -> Solution:
    """Inner solves of the scenario's method from ``theta`` (S, N, d), sharing the iteration cap,
    each with its multipliers (``constraints = "augmented-lagrangian"``,
    :mod:`mascot_mj.plan.constraints`), its preconditioner located at its start
    (:meth:`~mascot_mj.plan.precondition.Identity.at`) and, with ``plans = "held"``, its
    transport plans fixed.

    A held plan's cost bounds the EMD from above and equals it where the plan was solved, so an
    inner solve is a majorise-minimise step: the exact J never rises across one. After each inner
    solve the plans are solved afresh at its best iterate, and the solve ends when the relative
    gradient there passes ``gtol`` and every violation ``constraint_tolerance``; else the
    multipliers (and, where a violation did not fall enough, the penalty parameters) are
    updated and the next inner solve starts from that iterate with those plans. The stall test
    applies across inner solves at ``gtol`` (:func:`_stalled_across`), not within one.
    """
    bound, precondition = problem.scenario.agents.max_accel, make_preconditioner(problem)
    hold = options.plans == "held"
    constrained = options.constraints == "augmented-lagrangian" and problem.constraint_terms()
    if constrained:  # the initial rho = 2 w dt makes the first inner solve the penalty problem
        problem.multipliers = Multipliers({term.name: 2.0 * term.weight_value * problem.dt
                                           for term in constrained})
    history: dict[str, list[float]] = {}
    costs: list[float] = []  # J after each inner solve, for the stall test across them
    iterations = evaluations = outer = 0
    inner_tolerance, stalled, measured = INITIAL_INNER_TOLERANCE, False, {}
    try:
        fresh = _fresh(problem, theta, bound=bound) if hold else None
        while True:
            outer += 1
            objective = _Objective(
                problem, theta, bound=bound, scaled=options.method != "adam", started=started,
                time_budget=time_budget, lines=lines, plans=fresh.plans if hold else None,
                precondition=precondition.at(theta, bound=bound))
            objective.earlier = iterations
            inner = _inner_options(options, inner_tolerance)
            stop_reason = _run_method(objective, theta, options=inner,
                                      cap=_inner_cap(options, cap - iterations), bar=bar)
            _check_started(objective)
            _merge_history(history, objective.history, first=outer == 1)
            iterations += objective.iteration
            evaluations += objective.evaluations + hold
            before, theta = theta, objective.best["parameters"]
            fresh, measured, violation, stop_reason = _after_inner(
                problem, objective, fresh, hold=hold, constrained=bool(constrained),
                stop_reason=stop_reason)
            done = objective.best_passes(options.gtol) and violation <= (
                options.constraint_tolerance)
            costs.append(objective.best["cost"])
            if not done and stop_reason not in FINAL_REASONS and _stalled_across(
                    options, inner, costs, theta, before, bound=bound):
                stop_reason = "tolerance"
            still = objective.iteration == 0  # a second inner solve in a row without a step
            if (done or stop_reason in FINAL_REASONS + ("tolerance",) or iterations >= cap
                    or (stalled and still)):
                break
            stalled = still
            for name, families in measured.items():
                problem.multipliers.update(name, families, tolerance=options.constraint_tolerance)
            if stop_reason != "iterations":  # one cut short keeps its tolerance
                inner_tolerance = max(options.gtol, inner_tolerance / INNER_TOLERANCE_DECREASE)
        objective.history, objective.evaluations = history, evaluations
        return _solution(problem, objective, options=options, iterations=iterations,
                         stop_reason=stop_reason, started=started, outer=outer,
                         constraints=_constraint_report(outer, violation, measured, options)
                         if constrained else None)
    finally:
        problem.multipliers = None


def _merge_history(history: dict[str, list[float]], inner: dict[str, list[float]], *,
                   first: bool) -> None:
    """Append an inner solve's history to the solve's; after the first, without its start
    (the previous inner solve's end)."""
    for name, values in inner.items():
        history.setdefault(name, []).extend(values if first else values[1:])


def _inner_options(options, tolerance: float):
    """The options of an inner solve at relative-gradient ``tolerance``: no stall test inside
    it, since an inner solve ends at its tolerance, and a step that changes J by 1e-9 there is
    progress on the rougher problem of its multipliers."""
    return dataclasses.replace(options, gtol=max(options.gtol, tolerance), ftol=0.0, xtol=0.0)


def _inner_cap(options, remaining: int) -> int:
    """Iterations the next inner solve may take: the ``remaining`` of the solve's cap, at most
    ``options.inner_iterations`` when that is set."""
    return min(remaining, options.inner_iterations) if options.inner_iterations else remaining


def _stalled_across(options, inner, costs: list[float], theta: torch.Tensor,
                    before: torch.Tensor, *, bound: float) -> bool:
    """Whether the inner solve just ended (at ``inner``'s tolerance) stalled by ``options``'
    ``ftol`` and ``xtol``: J after each inner solve ``costs``, the parameters it ended at and
    those it started from (S, N, d). Only at the final tolerance: before it, a short inner
    solve that barely moves is the schedule tightening towards a point already close."""
    return (math.isclose(inner.gtol, options.gtol, rel_tol=1e-9)
            and _stalled(options, costs, _to_controls(theta, bound),
                         _to_controls(before, bound)))


def _constraint_report(outer: int, violation: float, measured: dict, options) -> dict:
    """The ``constraints`` entry of a constrained solve's Solution."""
    return {"outer_iterations": outer, "violation": violation,
            "tolerance": options.constraint_tolerance, "families": {
                family: vars(family_report) for families in measured.values()
                for family, (family_report, _, _) in families.items()}}


def _after_inner(problem: Problem, objective: _Objective, fresh: _Fresh | None, *, hold: bool,
                 constrained: bool, stop_reason: str
                 ) -> tuple[_Fresh | None, dict[str, dict], float, str]:
    """:func:`_assess` after an inner solve, with the largest violation it measured and the
    stop reason (``"interrupted"`` when an interrupt came during it: the point is then not
    measured, and nothing is claimed of it)."""
    try:
        fresh, measured = _assess(problem, objective, hold=hold, constrained=constrained)
    except KeyboardInterrupt:
        stop_reason, measured = "interrupted", {}
        objective.best["gradient_norm"] = math.inf
    violation = max((report.violation for families in measured.values()
                     for report, _, _ in families.values()),
                    default=math.inf if constrained and not measured else 0.0)
    return fresh, measured, violation, stop_reason


def _assess(problem: Problem, objective: _Objective, *, hold: bool, constrained: bool
            ) -> tuple[_Fresh | None, dict[str, dict]]:
    """After an inner solve: the fresh plans' J and gradient at its best iterate (with held
    plans; they replace the best iterate's, so the convergence test reads them) and every
    constraint family's report there (constrained)."""
    theta, bound = objective.best["parameters"], objective.bound
    fresh = None
    if hold:
        fresh = _fresh(problem, theta, bound=bound)
        objective.best.update(cost=fresh.cost, gradient_norm=fresh.gradient_norm)
    measured = _measure(problem, _to_controls(theta, bound)) if constrained else {}
    return fresh, measured


def _measure(problem: Problem, controls: torch.Tensor) -> dict[str, dict]:
    """Every constraint family's report and updated multipliers under ``controls`` (S, N, d),
    by term (:meth:`~mascot_mj.plan.constraints.Multipliers.measure`)."""
    values = problem.constraint_values(controls)
    return {name: problem.multipliers.measure(name, families)
            for name, families in values.items()}


def _initial_parameters(problem: Problem, initial_controls: np.ndarray | None, *,
                        bound: float) -> torch.Tensor:
    """The optimiser's parameters (S, N, d) of the warm start ``initial_controls`` (S, N, d),
    zero controls when None."""
    controls0 = (torch.zeros(problem.shape, dtype=problem.dtype, device=problem.device)
                 if initial_controls is None else problem.tensor(initial_controls))
    if tuple(controls0.shape) != problem.shape:
        raise ValueError(f"initial_controls must have shape {problem.shape}, "
                         f"got {tuple(controls0.shape)}")
    return _to_parameters(controls0, bound)


def _run_method(objective: _Objective, theta: torch.Tensor, *, options, cap: int, bar) -> str:
    """Run the scenario's method from ``theta`` (S, N, d) until it stops; return the stop reason.

    An interrupt (KeyboardInterrupt) stops it as ``"interrupted"``: the best iterate so far is
    kept in ``objective``.
    """
    method = _lbfgs if options.method == "lbfgs" else _torch_steps
    try:
        with intra_op_threads(objective.problem):
            return method(objective, objective.precondition.variables(theta), options=options,
                          cap=cap, bar=bar)
    except _Stop as stop:
        return stop.reason
    except KeyboardInterrupt:
        return "interrupted"


def _solution(problem: Problem, objective: _Objective, *, options, iterations: int,
              stop_reason: str, started: float, constraints: dict | None = None,
              outer: int = 1) -> Solution:
    """The Solution of the best iterate (its terms and rollout evaluated once more)."""
    best, history, bound = objective.best, objective.history, objective.bound
    with torch.no_grad():
        controls = _to_controls(best["parameters"], bound)
        total, terms, _ = problem.evaluate(controls)
        positions, velocities = problem.rollout(controls)
    for name, value in (("total", total), *terms.items()):
        history[name].append(value.item())
    gradient = relative_gradient(best["gradient_norm"], best["cost"], bound=bound,
                                 floor=objective.floor)
    return Solution(
        controls=controls.cpu().numpy(), positions=positions.cpu().numpy(),
        velocities=velocities.cpu().numpy(),
        history={name: np.asarray(values) for name, values in history.items()},
        costs={"total": total.item(), **{name: value.item() for name, value in terms.items()}},
        iterations=iterations, converged=bool(gradient <= options.gtol) and (
            constraints is None or constraints["violation"] <= options.constraint_tolerance),
        stop_reason=stop_reason, wall_seconds=time.perf_counter() - started,
        method=options.method, evaluations=objective.evaluations,
        gradient_norm=best["gradient_norm"], relative_gradient=gradient, gtol=options.gtol,
        diverged=stop_reason == "diverged", interrupted=stop_reason == "interrupted",
        constraints=constraints, outer_iterations=outer)
