"""Limits as constraints (augmented Lagrangian), preconditioning and held plans, against
independent references: scipy's SLSQP on the same constrained problem written from the
equations, autograd Hessians, the analytic terminal-only optimum and fresh neighbour queries."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
import torch
from reference import semi_implicit_loop, terminal_only_optimum

from mascot_mj.plan import Problem, solve
from mascot_mj.plan.constraints import Constraint, Multipliers
from mascot_mj.plan.neighbours import NeighbourList, close_pairs
from mascot_mj.plan.precondition import DynamicsPreconditioner
from mascot_mj.scenario import resolve
from mascot_mj.show.baseline import baseline_controls

#: Two agents 0.6 m apart asked to end 0.3 m apart, with a 0.5 m minimum distance: the
#: separation constraint binds along the end of the path.
SQUEEZE = {
    "agents": {"count": 2, "radius": 0.05, "max_accel": 50.0,
               "start": {"layout": "points", "points": [[0.0, 0.3], [0.0, -0.3]]}},
    "horizon": {"duration": 2.0, "steps": 16, "substeps": 2},
    "terminal": {"shape": {"kind": "points", "points": [[1.0, 0.15], [1.0, -0.15]]}},
    "safety": {"min_distance": 0.5, "allow_dense_formations": True},
    "costs": {"terminal_shape": 10.0, "terminal_velocity": 1.0, "effort": 0.1,
              "separation": 1.0},
    "optimiser": {"iterations": 3000, "gtol": 1e-5, "constraint_tolerance": 1e-7},
}
LIMIT = 0.5 * 1.1  # min_distance inside the default 10 % margin


def _squeeze_reference(scenario):
    """SLSQP on the squeeze problem from the equations: controls (S, 2, 2) -> J (terminal
    shape under the evident assignment, terminal velocity, effort), separation >= LIMIT at
    x_1 .. x_S; returns the optimal J, positions (S + 1, 2, 2) and multiplier sum."""
    steps, dt, substeps = scenario.horizon.steps, scenario.horizon.dt, scenario.horizon.substeps
    start = scenario.agents.start
    targets = scenario.terminal.shape.points
    costs = scenario.costs

    def rollout(flat):
        return semi_implicit_loop(start, np.zeros_like(start), flat.reshape(steps, 2, 2),
                                  dt=dt, substeps=substeps)

    def objective(flat):
        positions, velocities = rollout(flat)
        return (costs.terminal_shape * 0.5 * ((positions[-1] - targets) ** 2).sum()
                + costs.terminal_velocity * 0.5 * (velocities[-1] ** 2).sum(axis=-1).mean()
                + costs.effort * dt * 0.5 * (flat ** 2).sum())

    def separation(flat):
        positions, _ = rollout(flat)
        return np.linalg.norm(positions[1:, 0] - positions[1:, 1], axis=-1) - LIMIT

    result = scipy.optimize.minimize(
        objective, np.zeros(steps * 4), method="SLSQP",
        constraints=[{"type": "ineq", "fun": separation}],
        options={"ftol": 1e-15, "maxiter": 1000})
    assert result.success, result.message
    return result.fun, rollout(result.x)[0], float(np.sum(result.multipliers))


def test_augmented_lagrangian_reaches_the_constrained_optimum_of_slsqp(make_scenario):
    scenario = make_scenario({**SQUEEZE, "optimiser": {
        **SQUEEZE["optimiser"], "constraints": "augmented-lagrangian"}})
    reference, positions, multiplier_sum = _squeeze_reference(scenario)
    solution = solve(Problem(scenario), progress=False)
    assert solution.converged
    report = solution.constraints
    assert report["violation"] <= 1e-7
    objective = sum(value for name, value in solution.costs.items()
                    if name not in ("total", "separation"))
    assert objective == pytest.approx(reference, rel=1e-6)
    np.testing.assert_allclose(solution.positions, positions, atol=1e-4)
    # The reported multipliers are the KKT multipliers of SLSQP (c = limit - d <= 0 enters
    # as +lambda c, SLSQP's d - limit >= 0 as -mu (d - limit): lambda = mu).
    assert report["families"]["separation"]["multiplier_sum"] == pytest.approx(
        multiplier_sum, rel=1e-3)
    # The reported violation is the plan's own, measured here.
    distances = np.linalg.norm(solution.positions[1:, 0] - solution.positions[1:, 1], axis=-1)
    assert report["families"]["separation"]["violation"] == pytest.approx(
        max(0.0, LIMIT - distances.min()) / 0.5, abs=1e-12)


def test_the_penalty_form_breaks_the_limit_the_constraint_holds(make_scenario):
    penalty = solve(Problem(make_scenario(SQUEEZE)), progress=False)
    distances = np.linalg.norm(penalty.positions[1:, 0] - penalty.positions[1:, 1], axis=-1)
    assert penalty.constraints is None
    assert distances.min() < LIMIT - 1e-2


def test_the_default_penalty_form_is_the_old_objective(make_scenario):
    """With constraints = penalty the limit terms are the weighted squared excess."""
    scenario = make_scenario(SQUEEZE)
    problem = Problem(scenario)
    controls = problem.tensor(np.random.default_rng(0).normal(size=problem.shape))
    _, terms, _ = problem.evaluate(controls)
    positions, _ = problem.rollout(controls)
    gaps = torch.linalg.vector_norm(positions[1:, 0] - positions[1:, 1], dim=-1)
    expected = scenario.costs.separation * scenario.horizon.dt * (
        (LIMIT - gaps).clamp(min=0) ** 2).sum()
    assert terms["separation"].item() == pytest.approx(expected.item(), rel=1e-12)


def test_a_solve_stopped_before_the_limits_hold_is_not_converged(make_scenario):
    scenario = make_scenario({**SQUEEZE, "optimiser": {
        **SQUEEZE["optimiser"], "constraints": "augmented-lagrangian", "iterations": 3}})
    solution = solve(Problem(scenario), progress=False)
    assert not solution.converged
    assert solution.stop_reason == "iterations"
    assert solution.constraints["violation"] > scenario.optimiser.constraint_tolerance


def test_multipliers_of_changing_pairs_follow_their_keys():
    multipliers = Multipliers({"separation": 2.0})
    first = Constraint(torch.tensor([0.5, -1.0, 0.25]), 1.0, np.array([3, 7, 11]))
    multipliers.update("separation", multipliers.measure("separation", {"separation": first}),
                       tolerance=1e-3)
    later = Constraint(torch.tensor([0.0, 0.0, 0.0]), 1.0, np.array([2, 11, 3]))
    # lambda = max(0, 0 + 2 c): key 3 -> 1.0, key 7 -> 0 (dropped), key 11 -> 0.5.
    assert multipliers.of("separation", later).tolist() == [0.0, 0.5, 1.0]
    assert multipliers.reach("separation", "separation") == pytest.approx(0.5)


@pytest.mark.parametrize("plans", ["fresh", "held"])
def test_preconditioned_lbfgs_reaches_the_terminal_only_optimum(make_scenario, plans):
    scenario = make_scenario({
        "agents": {"count": 6, "start": {"layout": "random", "low": [-1, -1],
                                          "high": [1, 1]}},
        "horizon": {"duration": 4.0, "steps": 80, "substeps": 2},
        "terminal": {"shape": {"kind": "ring", "centre": [2.0, 0.0], "radius": 0.5,
                               "count": 6}},
        "costs": {"terminal_shape": 1000.0, "terminal_velocity": 10.0, "effort": 0.01},
        "optimiser": {"preconditioner": "dynamics", "plans": plans}})
    costs = scenario.costs
    expected = terminal_only_optimum(
        start=scenario.agents.start, targets=scenario.terminal.shape.points,
        weights=scenario.terminal.shape.weights, duration=scenario.horizon.duration,
        steps=scenario.horizon.steps, substeps=scenario.horizon.substeps,
        shape_weight=costs.terminal_shape, velocity_weight=costs.terminal_velocity,
        effort_weight=costs.effort)
    solution = solve(Problem(scenario), progress=False)
    assert solution.converged
    assert solution.costs["total"] == pytest.approx(expected, rel=1e-8)


def _show_like(**optimiser):
    return resolve({
        "dimension": 3,
        "agents": {"count": 9, "radius": 0.1, "max_accel": 20.0,
                   "start": {"layout": "grid", "rows": 3, "cols": 3, "spacing": 1.0,
                             "centre": [0.0, 0.0, 0.1]}},
        "arena": {"ground": True},
        "horizon": {"duration": 8.0, "steps": 40, "substeps": 4},
        "safety": {"min_distance": 0.8, "max_altitude": 6.0},
        "keyframes": [
            {"time": 4.0, "hold": 0.6, "shape": {"kind": "ring", "centre": [0.0, 0.0, 3.0],
                                                   "radius": 1.4, "count": 9}},
            {"time": 8.0, "shape": {"kind": "grid", "rows": 3, "cols": 3, "spacing": 1.0,
                                    "centre": [0.0, 0.0, 0.1]}}],
        "costs": {"terminal_shape": 100.0, "terminal_velocity": 1.0, "effort": 0.01,
                  "keyframe_hold": 10.0, "separation": 1.0, "speed_limit": 1.0,
                  "accel_limit": 1.0, "altitude": 10.0},
        "optimiser": {"initial": "straight-lines", **optimiser}}, name="show-like")


def test_a_constrained_show_passes_the_default_gtol_with_inner_solves_run_to_tolerance():
    """The stall test (J changed by at most ftol |J| and u by xtol |u| in one iteration) does
    not end inner solves: near a constrained optimum an iteration changes J by less than
    1e-9, and cutting each inner solve there leaves about one step per outer iteration, which
    does not reach gtol = 1e-6 within a 400-iteration cap. Run to their tolerances, the inner
    solves do, every limit within its tolerance."""
    scenario = _show_like(constraints="augmented-lagrangian", preconditioner="dynamics",
                          plans="held", gtol=1e-6, iterations=400)
    solution = solve(Problem(scenario), initial_controls=baseline_controls(scenario),
                     progress=False)
    assert (solution.converged, solution.stop_reason) == (True, "gradient")
    assert solution.relative_gradient <= 1e-6
    assert solution.constraints["violation"] <= scenario.optimiser.constraint_tolerance


def test_inner_iterations_cut_inner_solves_short_and_keep_their_tolerance(monkeypatch):
    """With ``optimiser.inner_iterations`` no inner solve runs past it, the multipliers are
    updated after each (one outer iteration per inner solve), the cap is shared, and an inner
    solve cut short hands its tolerance on unchanged rather than tightened."""
    from mascot_mj.plan import optimise

    inner_solves = []
    run_method = optimise._run_method

    def recording(objective, theta, *, options, cap, bar):
        reason = run_method(objective, theta, options=options, cap=cap, bar=bar)
        inner_solves.append((cap, objective.iteration, options.gtol, reason))
        return reason

    monkeypatch.setattr(optimise, "_run_method", recording)
    scenario = _show_like(constraints="augmented-lagrangian", preconditioner="dynamics",
                          plans="held", gtol=1e-6, iterations=25, inner_iterations=10)
    solution = solve(Problem(scenario), initial_controls=baseline_controls(scenario),
                     progress=False)
    assert [cap for cap, _, _, _ in inner_solves] == [10, 10, 5]
    assert all(taken <= cap for cap, taken, _, _ in inner_solves)
    assert solution.iterations == sum(taken for _, taken, _, _ in inner_solves) == 25
    assert solution.constraints["outer_iterations"] == len(inner_solves)
    tolerances = [gtol for _, _, gtol, _ in inner_solves]
    for (_, _, gtol, reason), following in zip(inner_solves[:-1], tolerances[1:], strict=True):
        assert following == (gtol if reason == "iterations" else max(1e-6, gtol / 10))


def test_curvature_is_the_hessian_of_the_quadratic_terms():
    """H of the preconditioner is the exact Hessian of the shape (placed absolutely), velocity,
    hold and effort terms in one agent's controls along one axis, plans held fixed."""
    scenario = _show_like(preconditioner="dynamics")
    problem = Problem(scenario)
    rng = np.random.default_rng(1)
    base = problem.tensor(rng.normal(scale=0.3, size=problem.shape))
    _, _, plans = problem.evaluate(base)
    quadratic = {"terminal_shape", "terminal_velocity", "effort", "keyframe_hold"}

    def cost(column):
        controls = base.clone()
        controls[:, 4, 2] = column
        _, terms, _ = problem.evaluate(controls, plans=plans)
        return sum(value for name, value in terms.items() if name in quadratic)

    hessian = torch.autograd.functional.hessian(cost, base[:, 4, 2].clone())
    preconditioner = DynamicsPreconditioner(problem)
    factor = preconditioner.factor
    expected = hessian / hessian.diagonal().mean()
    np.testing.assert_allclose((factor @ factor.mT).numpy(), expected.numpy(),
                               atol=1e-8 * float(expected.abs().max()))


def test_preconditioned_variables_map_back_and_carry_the_chain_rule():
    scenario = _show_like(preconditioner="dynamics")
    problem = Problem(scenario)
    rng = np.random.default_rng(2)
    theta = problem.tensor(rng.normal(size=problem.shape))
    located = DynamicsPreconditioner(problem).at(theta, bound=scenario.agents.max_accel)
    variables = located.variables(theta)
    torch.testing.assert_close(located.parameters(variables), theta, rtol=1e-10, atol=1e-10)
    weights = problem.tensor(rng.normal(size=problem.shape))
    probe = variables.clone().requires_grad_(True)
    (expected,) = torch.autograd.grad((located.parameters(probe) * weights).sum(), probe)
    torch.testing.assert_close(located.gradient(weights), expected, rtol=1e-10, atol=1e-12)


def test_reused_neighbour_pairs_equal_fresh_queries_along_an_optimisation(monkeypatch):
    scenario = _show_like(constraints="augmented-lagrangian",
                          preconditioner="dynamics", iterations=60)
    problem = Problem(scenario)
    compared = []
    reused = NeighbourList.pairs

    def checked(self, positions, cutoff):
        pairs = reused(self, positions, cutoff)
        np.testing.assert_array_equal(pairs, close_pairs(positions, cutoff))
        compared.append(len(pairs))
        return pairs

    monkeypatch.setattr(NeighbourList, "pairs", checked)
    initial = baseline_controls(scenario)
    solve(problem, initial_controls=initial, progress=False)
    assert len(compared) > 50 and sum(compared) > 0
    assert problem.neighbours.builds < problem.neighbours.calls / 2


def test_a_neighbour_list_queries_only_the_instants_that_moved(monkeypatch):
    """Agents that moved beyond half the skin at some instants only: those instants are
    queried again, the others keep their candidates, and every call equals a fresh query."""
    from mascot_mj.plan import neighbours as module

    rng = np.random.default_rng(5)
    path = rng.uniform(0, 4, size=(6, 40, 3))
    queried = []
    query = module.close_pairs

    def counted(positions, cutoff):
        queried.append(len(positions))
        return query(positions, cutoff)

    monkeypatch.setattr(module, "close_pairs", counted)
    kept = NeighbourList()
    moved = path.copy()
    moved[4:] += rng.normal(scale=0.6, size=moved[4:].shape)  # beyond half the 0.5 m skin
    for positions in (path, path + 0.01, moved):
        np.testing.assert_array_equal(kept.pairs(positions, 1.0), query(positions, 1.0))
    assert queried == [6, 2]


def test_held_plans_report_the_exact_cost_at_the_returned_controls():
    scenario = _show_like(constraints="augmented-lagrangian",
                          preconditioner="dynamics", plans="held", gtol=1e-4)
    solution = solve(Problem(scenario), progress=False,
                     initial_controls=baseline_controls(scenario))
    fresh = Problem(scenario)  # new solvers: every plan solved from scratch
    fresh.multipliers = None
    theta_controls = fresh.tensor(solution.controls)
    _, terms, _ = fresh.evaluate(theta_controls)
    for name in ("terminal_shape", "terminal_velocity", "effort", "keyframe_hold"):
        assert solution.costs[name] == pytest.approx(terms[name].item(), rel=1e-12), name
    assert solution.converged
    low = scenario.agents.radius
    assert solution.positions[..., 2].min() >= low * (1 - 1e-3)
