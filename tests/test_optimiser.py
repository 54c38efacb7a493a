"""Optimiser tests against independent references: a hand-written integrator, finite
differences, POT's own EMD, and the analytic optimum of terminal-only problems."""

from __future__ import annotations

import os
import signal

import numpy as np
import ot
import pytest
import torch
from conftest import PAPER_SCALE, small_shipped_scenarios, tiered
from reference import semi_implicit_loop, terminal_only_optimum
from scipy.optimize import linear_sum_assignment, minimize

from mascot_mj import pipeline
from mascot_mj.plan import optimise
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.dynamics import rollout
from mascot_mj.plan.optimise import solve
from mascot_mj.plan.terms import COST_TERMS
from mascot_mj.scenario import resolve


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize("dim", [2, 3])
def test_rollout_equals_substep_loop(substeps, dim):
    rng = np.random.default_rng(substeps + dim)
    x0, v0 = rng.normal(size=(7, dim)), rng.normal(size=(7, dim))
    controls = rng.normal(size=(30, 7, dim))
    expected_x, expected_v = semi_implicit_loop(x0, v0, controls, dt=0.05, substeps=substeps)
    x, v = rollout(torch.tensor(x0), torch.tensor(v0), torch.tensor(controls), dt=0.05,
                   substeps=substeps)
    np.testing.assert_allclose(x.numpy(), expected_x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v.numpy(), expected_v, rtol=0, atol=1e-12)


def test_rollout_batches_over_leading_dimensions():
    rng = np.random.default_rng(0)
    x0, v0 = torch.tensor(rng.normal(size=(5, 2))), torch.zeros(5, 2, dtype=torch.float64)
    controls = torch.tensor(rng.normal(size=(3, 12, 5, 2)))
    batched, _ = rollout(x0, v0, controls, dt=0.1, substeps=2)
    for index in range(3):
        single, _ = rollout(x0, v0, controls[index], dt=0.1, substeps=2)
        torch.testing.assert_close(batched[index], single, rtol=0, atol=0)


FULL_COST = {
    "agents": {"count": 6, "start": {"layout": "grid", "rows": 2, "cols": 3, "spacing": 0.3}},
    "horizon": {"duration": 1.0, "steps": 8, "substeps": 2},
    "terminal": {"shape": {"kind": "points", "points": [[1.0, 0.5], [1.2, -0.4], [0.8, 0.0]],
                           "weights": [0.2, 0.5, 0.3]}},
    "running": {"normalise": "box",
                "shape": {"kind": "flying-v", "tip": [0.0, 0.0], "count": 5, "spacing": 0.2}},
    "costs": {"terminal_shape": 3.0, "terminal_velocity": 2.0, "effort": 0.5,
              "running_shape": 4.0, "congestion": 1.5, "obstacle": 50.0,
              "obstacle_margin": 0.3},
    "obstacles": [{"kind": "cylinder", "centre": [0.5, 0.0], "radius": 0.1},
                  {"kind": "box", "centre": [0.6, 0.9], "half_size": [0.2, 0.1]}],
}


@pytest.mark.parametrize("placement", ["absolute", "mean"])
def test_gradient_matches_central_differences(make_scenario, placement):
    changes = dict(FULL_COST)
    if placement == "mean":
        changes["terminal"] = {**FULL_COST["terminal"], "placement": "mean"}
        changes["costs"] = {**FULL_COST["costs"], "terminal_mean": 2.0}
    problem = Problem(make_scenario(changes))
    rng = np.random.default_rng(1)
    controls = torch.tensor(rng.normal(scale=0.8, size=problem.shape), requires_grad=True)
    total, terms, plans = problem.evaluate(controls)
    assert all(terms[name].item() > 0 for name in COST_TERMS.names() if name in changes["costs"])
    (gradient,) = torch.autograd.grad(total, controls)
    eps = 1e-6
    with torch.no_grad():
        for _ in range(6):
            direction = torch.tensor(rng.normal(size=problem.shape))
            up, _, _ = problem.evaluate(controls + eps * direction, plans=plans)
            down, _, _ = problem.evaluate(controls - eps * direction, plans=plans)
            numeric = ((up - down) / (2 * eps)).item()
            analytic = (gradient * direction).sum().item()
            assert numeric == pytest.approx(analytic, rel=1e-6)


@pytest.mark.parametrize("count, weights", [
    (5, None),                      # uniform, equal sizes: an assignment
    (3, None),                      # unequal sizes, uniform
    (2, [0.3, 0.7]),                # weighted split
    (4, [0.1, 0.2, 0.3, 0.4]),      # weighted, more points
])
def test_terminal_cost_equals_pot_emd2(make_scenario, count, weights):
    rng = np.random.default_rng(count)
    targets = rng.normal(size=(count, 2)).tolist()
    shape = {"kind": "points", "points": targets}
    if weights:
        shape["weights"] = weights
    scenario = make_scenario({"agents": {"count": 5, "start": {
        "layout": "random", "low": [-1.0, -1.0], "high": [1.0, 1.0]}},
        "terminal": {"shape": shape}, "costs": {"terminal_shape": 1.0}})
    problem = Problem(scenario)
    positions = rng.normal(size=(5, 2))
    cost = problem.terminal_match(problem.tensor(positions)).cost.item()
    expected = ot.emd2(np.full(5, 0.2), scenario.terminal.shape.weights,
                       ot.dist(positions, np.array(targets)))
    assert cost == pytest.approx(expected, rel=1e-12)


def _keyframe_show() -> dict:
    """20 keyframes of 6 agents, every 2 control steps, some held: uniform rings of 6 points
    (assignments, placed absolutely or by the mean), weighted pairs, weighted triples, 6 weighted
    points and 4 uniform points (network-simplex or closed-form problems)."""
    shapes = [
        lambda c: {"kind": "ring", "centre": c, "radius": 0.5, "count": 6},
        lambda c: {"kind": "points", "points": [c, [c[0] + 0.8, c[1]]], "weights": [0.3, 0.7]},
        lambda c: {"kind": "points", "points": [c, [c[0] + 0.7, c[1]], [c[0], c[1] + 0.6]],
                   "weights": [0.2, 0.5, 0.3]},
        lambda c: {"kind": "points", "points": [[c[0] + 0.6 * np.cos(a), c[1] + 0.6 * np.sin(a)]
                                                for a in np.arange(6) * np.pi / 3],
                   "weights": [0.1, 0.1, 0.2, 0.2, 0.2, 0.2]},
        lambda c: {"kind": "ring", "centre": c, "radius": 0.4, "count": 4},
    ]
    frames = []
    for k in range(20):
        centre = [0.3 * np.cos(k), 0.3 * np.sin(k)]
        frame = {"time": 0.2 * (k + 1), "hold": 0.1 if k % 3 == 0 and k < 19 else 0.0,
                 "shape": shapes[k % len(shapes)](centre)}
        if k % 4 == 1:
            frame.update(placement="mean", mean_target=[0.1 * k, -0.05 * k])
        frames.append(frame)
    return {"agents": {"count": 6, "radius": 0.02, "max_accel": 50.0,
                       "start": {"layout": "grid", "rows": 2, "cols": 3, "spacing": 0.3}},
            "horizon": {"duration": 4.0, "steps": 40, "substeps": 2},
            "costs": {"terminal_shape": 3.0, "terminal_mean": 2.0, "keyframe_hold": 1.5,
                      "effort": 0.5, "terminal_velocity": 0.7},
            "keyframes": frames}


def _keyframe_loop(scenario, problem, controls, plans=None):
    """The keyframe show's objective summed one keyframe at a time, each plan an ``ot.emd`` of
    its own (or ``plans[k]`` held fixed); returns the total and the plans used."""
    costs, dt = scenario.costs, scenario.horizon.dt
    positions, velocities = problem.rollout(controls)
    total = costs.effort * dt * 0.5 * (controls ** 2).sum() + costs.terminal_velocity * 0.5 * (
        velocities[-1] ** 2).sum(dim=-1).mean()
    used = []
    for k, keyframe in enumerate(scenario.keyframes):
        state = positions[keyframe.step]
        points, weights = torch.tensor(keyframe.shape.points), keyframe.shape.weights
        placed = state
        if keyframe.placement == "mean":
            placed = state - state.mean(dim=0)
            points = points - torch.tensor(weights @ keyframe.shape.points)
        matrix = ((placed[:, None, :] - points[None]) ** 2).sum(dim=-1)
        plan = plans[k] if plans is not None else ot.emd(
            np.full(len(state), 1 / len(state)), weights, matrix.detach().numpy(),
            numItermax=10 ** 7)
        used.append(plan)
        total = total + costs.terminal_shape * (torch.tensor(plan) * matrix).sum()
        total = total + costs.terminal_mean * (
            (state.mean(dim=0) - torch.tensor(keyframe.mean_target)) ** 2).sum()
        for step in range(keyframe.step, keyframe.step + keyframe.hold_steps + 1):
            if keyframe.hold_steps:
                total = total + costs.keyframe_hold * 0.5 * (
                    velocities[step] ** 2).sum(dim=-1).mean()
    return total, used


def test_batched_keyframes_equal_a_loop_of_pot_emds():
    """Keyframes matched in batches (one transport call per point count, weights kind and
    placement) cost and pull as the keyframes one at a time, each by POT, and plans returned for
    the batches hold them fixed as a loop holds each keyframe's plan."""
    scenario = resolve(_keyframe_show())
    problem = Problem(scenario)
    rng = np.random.default_rng(7)
    controls = torch.tensor(rng.normal(scale=0.5, size=problem.shape), requires_grad=True)
    total, _, plans = problem.evaluate(controls)
    expected, reference_plans = _keyframe_loop(scenario, problem, controls)
    assert len(plans) < len(scenario.keyframes)  # keyframes batched into fewer plans
    (gradient,) = torch.autograd.grad(total, controls)
    (expected_gradient,) = torch.autograd.grad(expected, controls)
    np.testing.assert_allclose(total.item(), expected.item(), rtol=1e-12)
    np.testing.assert_allclose(gradient.numpy(), expected_gradient.numpy(), rtol=1e-12,
                               atol=1e-12 * expected_gradient.abs().max().item())
    moved = controls.detach() + torch.tensor(rng.normal(scale=0.5, size=problem.shape))
    held, _, _ = problem.evaluate(moved, plans=plans)
    fresh, _ = _keyframe_loop(scenario, problem, moved)
    expected_held, _ = _keyframe_loop(scenario, problem, moved, plans=reference_plans)
    assert abs(fresh.item() - expected_held.item()) > 1e-6  # the held plans are not optimal
    np.testing.assert_allclose(held.item(), expected_held.item(), rtol=1e-12)


def _terminal_reference(scenario) -> float:
    costs = scenario.costs
    return terminal_only_optimum(
        start=scenario.agents.start, targets=scenario.terminal.shape.points,
        weights=scenario.terminal.shape.weights, duration=scenario.horizon.duration,
        steps=scenario.horizon.steps, substeps=scenario.horizon.substeps,
        shape_weight=costs.terminal_shape, velocity_weight=costs.terminal_velocity,
        effort_weight=costs.effort)


@pytest.mark.parametrize("name", ["split", "circle-in-circle"])
def test_lbfgs_reaches_terminal_only_optimum(name):
    scenario = pipeline.load(name, overrides={"optimiser.method": "lbfgs"})
    solution = solve(Problem(scenario), progress=False)
    assert solution.converged
    assert solution.costs["total"] == pytest.approx(_terminal_reference(scenario), rel=1e-6)


def test_lbfgs_reaches_optimum_in_3d(make_scenario):
    scenario = make_scenario({
        "dimension": 3,
        "agents": {"count": 6, "start": {"layout": "random", "low": [-1, -1, -1],
                                          "high": [1, 1, 1]}},
        "horizon": {"steps": 20, "substeps": 3},
        "terminal": {"shape": {"kind": "ring", "centre": [2.0, 0.0, 1.0], "radius": 0.5,
                               "count": 6}},
        "costs": {"terminal_shape": 50.0, "terminal_velocity": 5.0},
        "optimiser": {"method": "lbfgs", "iterations": 300}})
    solution = solve(Problem(scenario), progress=False)
    assert solution.costs["total"] == pytest.approx(_terminal_reference(scenario), rel=1e-6)


@pytest.mark.slow
def test_adam_reaches_terminal_only_optimum(make_scenario):
    # J(u) is a minimum over assignments, so it has local optima: on circle-in-circle Adam can
    # settle on a neighbouring assignment ~1e-4 above the optimum. This problem has one clear
    # assignment, so the test measures Adam's convergence, not luck.
    scenario = make_scenario({
        "agents": {"count": 9, "start": {"layout": "grid", "rows": 3, "cols": 3,
                                          "spacing": 0.3}},
        "horizon": {"duration": 2.0, "steps": 40},
        "terminal": {"shape": {"kind": "grid", "centre": [2.0, 0.5], "rows": 3, "cols": 3,
                               "spacing": 0.4}},
        "costs": {"terminal_shape": 100.0, "terminal_velocity": 100.0},
        "optimiser": {"method": "adam", "iterations": 3000, "decay": 0.999}})
    solution = solve(Problem(scenario), progress=False)
    assert solution.costs["total"] == pytest.approx(_terminal_reference(scenario), rel=1e-4)


def test_reference_optimum_separates_good_from_bad_solutions():
    """The optimum comparison can fail: an unfinished solve is measurably above it, and no
    solve goes below it."""
    scenario = pipeline.load("circle-in-circle")
    optimum = _terminal_reference(scenario)
    early = solve(Problem(scenario), iterations=3, progress=False)
    assert early.costs["total"] > optimum * (1 + 1e-3)
    assert min(early.history["total"]) >= optimum


def test_split_sends_exactly_ten_up_and_fifteen_down(tmp_path):
    scenario = pipeline.load("split")
    pipeline.optimise(scenario, tmp_path, progress=False)
    plan = np.load(tmp_path / "plan.npz")
    final = plan["states"][-1, :, :2]
    up = np.linalg.norm(final - [2.0, 1.5], axis=1) < 0.25
    down = np.linalg.norm(final - [2.0, -1.5], axis=1) < 0.25
    assert (up.sum(), down.sum()) == (10, 15)
    assert np.bincount(plan["assignment"][-1], minlength=2).tolist() == [10, 15]
    report = pipeline.io.read_report(tmp_path)["plan"]
    assert report["split_fractions"] == [0.4, 0.6]


@pytest.mark.parametrize("name", tiered(small_shipped_scenarios(most_agents=PAPER_SCALE)))
def test_shipped_scenario_converges(name, tmp_path):
    scenario = pipeline.load(name)
    solution = pipeline.optimise(scenario, tmp_path, progress=False)
    assert solution.converged, solution.stop_reason
    measured = measured_relative_gradient(scenario, solution.controls)
    assert measured == pytest.approx(solution.relative_gradient, rel=1e-6)
    assert measured <= scenario.optimiser.gtol
    history = solution.history["total"]
    # A show starts from the straight-line baseline, already near its keyframes: it must improve
    # on it; from zero controls the cost must at least halve.
    target = history[0] if scenario.optimiser.initial == "straight-lines" else 0.5 * history[0]
    assert np.all(np.isfinite(history)) and history[-1] < target
    assert solution.costs["total"] == pytest.approx(history[-1], rel=1e-12)
    assert np.abs(solution.controls).max() < scenario.agents.max_accel
    plan = np.load(tmp_path / "plan.npz")
    steps, count, dim = scenario.horizon.steps, scenario.agents.count, scenario.dimension
    assert plan["controls"].shape == (steps, count, dim)
    assert plan["states"].shape == (steps + 1, count, 2 * dim)
    assert plan["times"].shape == (steps + 1,)
    assert plan["assignment"].shape == (steps + 1, count)
    assert plan["cost_history"].shape == (len(history), len(COST_TERMS) + 1)
    reloaded = pipeline.load(tmp_path / "scenario.toml")
    assert reloaded.config == scenario.config
    report = pipeline.io.read_report(tmp_path)["plan"]
    assert report["converged"] and not report["diverged"] and not report["interrupted"]
    assert report["relative_gradient"] == pytest.approx(measured, rel=1e-6)
    assert report["gtol"] == scenario.optimiser.gtol
    assert report["gradient_norm"] == pytest.approx(solution.gradient_norm, rel=1e-12)


def test_float32_and_float64_agree(make_scenario):
    controls = np.random.default_rng(2).normal(size=(10, 4, 2))
    values = []
    for dtype in ("float32", "float64"):
        problem = Problem(make_scenario({"optimiser": {"dtype": dtype},
                                         "costs": {"congestion": 1.0}}))
        total, _, _ = problem.evaluate(problem.tensor(controls))
        values.append(total.item())
    assert values[0] == pytest.approx(values[1], rel=1e-5)


def test_controls_never_exceed_the_bound(make_scenario):
    scenario = make_scenario({"agents": {"max_accel": 0.5},
                              "costs": {"terminal_shape": 1000.0},
                              "optimiser": {"method": "adam", "iterations": 200,
                                            "learning_rate": 0.5}})
    solution = solve(Problem(scenario), progress=False)
    assert np.abs(solution.controls).max() < 0.5
    assert np.abs(solution.controls).max() > 0.45  # the bound is active, not trivially met


@pytest.mark.slow
def test_flying_v_roles_are_exact_assignments_from_the_paper_tip(tmp_path):
    """The paper's observation where exact OT decides it: the exact assignment of the start grid
    to the V puts the middle agent of the right-most column at the tip (any other tip costs at
    least 0.05 m^2 more), and the plan's roles are an exact assignment of its positions at every
    state, that first one included.

    Which agent leads later, and whether and how often the roles switch around the obstacle,
    depends on the local optimum the solve reaches (which side of the disc the V parts), so
    those are the scenarios' report, not asserted here."""
    middle_of_right_column = 2 * 5 + 4  # grid rows are y, row-major from the lower left
    for name in ("flying-v", "flying-v-obstacle"):
        scenario = pipeline.load(name)
        pipeline.optimise(scenario, tmp_path / name, progress=False)
        plan = np.load(tmp_path / name / "plan.npz")
        shape = scenario.running.shape  # matched mean-centred, as the terminal V is
        points = shape.points - shape.weights @ shape.points
        start = scenario.agents.start - scenario.agents.start.mean(axis=0)
        costs = ((start[:, None] - points) ** 2).sum(axis=-1)
        rows, columns = linear_sum_assignment(costs)
        assert list(columns).index(0) == middle_of_right_column
        others = costs.copy()
        others[middle_of_right_column, 0] = np.inf  # the best assignment with another tip
        assert costs[linear_sum_assignment(others)].sum() > costs[rows, columns].sum() + 0.05
        assignment = plan["assignment"]
        assert list(assignment[0]).index(0) == middle_of_right_column, name
        for positions, roles in zip(plan["states"][:, :, :2], assignment, strict=True):
            centred = positions - positions.mean(axis=0)
            costs = ((centred[:, None] - points) ** 2).sum(axis=-1)
            exact = costs[linear_sum_assignment(costs)].sum()
            assert costs[np.arange(len(roles)), roles].sum() == pytest.approx(exact, rel=1e-12)
        report = pipeline.io.read_report(tmp_path / name)["plan"]
        assert report["role_switches"] == int((assignment[1:] != assignment[:-1]).sum())


def measured_relative_gradient(scenario, controls: np.ndarray, problem=None) -> float:
    """max |dJ/dtheta| * max_accel / J at ``controls``, from dJ/du and the chain rule of
    u = a tanh(theta / a) (dJ/dtheta = dJ/du (1 - (u / a)^2)), independently of the solver."""
    problem = problem or Problem(scenario)
    bound = scenario.agents.max_accel
    u = problem.tensor(controls).requires_grad_(True)
    total, _, _ = problem.evaluate(u)
    (gradient,) = torch.autograd.grad(total, u)
    chain = gradient * (1 - (u.detach() / bound) ** 2)
    return chain.abs().max().item() * bound / total.item()


def scipy_optimum(problem: Problem, bound: float) -> float:
    """J at the optimum that scipy's L-BFGS-B finds on the same parameterisation: an optimiser
    independent of torch.optim, run to a tight tolerance."""
    def objective(theta: np.ndarray):
        parameters = problem.tensor(theta.reshape(problem.shape)).requires_grad_(True)
        total, _, _ = problem.evaluate(bound * torch.tanh(parameters / bound))
        (gradient,) = torch.autograd.grad(total, parameters)
        return total.item(), gradient.numpy().ravel()
    result = minimize(objective, np.zeros(int(np.prod(problem.shape))), jac=True,
                      method="L-BFGS-B", options={"maxiter": 5000, "ftol": 1e-15, "gtol": 1e-11})
    return float(result.fun)


#: Issue 8's case: agents start on their targets with congestion on, so every step first moves
#: them apart; steep terminal weights make the first full L-BFGS step overshoot.
ON_TARGET = {
    "agents": {"count": 2, "max_accel": 10.0,
               "start": {"layout": "points", "points": [[0.0, 0.0], [0.12, 0.0]]}},
    "horizon": {"duration": 2.0, "steps": 20, "substeps": 1},
    "terminal": {"shape": {"kind": "points", "points": [[0.0, 0.0], [0.12, 0.0]]}},
    "costs": {"congestion": 1.0, "congestion_sigma": 0.15, "terminal_shape": 1000.0,
              "terminal_velocity": 1000.0},
    # Stiff enough that progress per iteration falls below the default stall tolerances before
    # the gradient test passes: only the gradient test ends these solves.
    "optimiser": {"ftol": 0.0, "xtol": 0.0},
}


def test_lbfgs_line_search_leaves_a_rejected_first_step(make_scenario):
    """Without trial steps (torch's max_eval = 1) L-BFGS stopped at the initial guess and called
    it converged; with its line search it reaches the optimum scipy finds."""
    scenario = make_scenario(ON_TARGET)
    problem = Problem(scenario)
    solution = solve(problem, progress=False)
    reference = scipy_optimum(problem, scenario.agents.max_accel)
    assert solution.history["total"][0] > 1.7 * reference
    assert solution.converged, solution.stop_reason
    assert solution.costs["total"] == pytest.approx(reference, rel=1e-6)
    assert measured_relative_gradient(scenario, solution.controls) <= scenario.optimiser.gtol


def test_a_stall_with_a_large_gradient_is_not_converged(make_scenario, monkeypatch):
    monkeypatch.setattr(optimise, "LINE_SEARCH_EVALUATIONS", 1)  # the old, search-free L-BFGS
    scenario = make_scenario(ON_TARGET)
    solution = solve(Problem(scenario), progress=False)
    assert solution.stop_reason == "no descent"
    assert not solution.converged
    measured = measured_relative_gradient(scenario, solution.controls)
    assert measured == pytest.approx(solution.relative_gradient, rel=1e-6)
    assert measured > 100 * scenario.optimiser.gtol


def test_default_optimiser_is_lbfgs_with_its_line_search(make_scenario):
    options = make_scenario().optimiser
    assert (options.method, options.line_search) == ("lbfgs", "strong-wolfe")
    assert options.gtol > 0


@pytest.mark.slow
def test_gd_with_defaults_reaches_the_exact_optimum():
    """The paper's method works out of the box: backtracking steps, no tuned learning rate.
    Within the scenario's 600 iterations its gradient is a few times gtol (it converges linearly),
    and it says so."""
    scenario = pipeline.load("circle-in-circle", overrides={"optimiser.method": "gd"})
    solution = solve(Problem(scenario), progress=False)
    assert solution.costs["total"] == pytest.approx(_terminal_reference(scenario), rel=1e-6)
    assert np.all(np.diff(solution.history["total"]) <= 0)  # backtracking never goes up
    measured = measured_relative_gradient(scenario, solution.controls)
    assert measured == pytest.approx(solution.relative_gradient, rel=1e-6)
    assert measured < 10 * scenario.optimiser.gtol
    assert solution.converged == (measured <= scenario.optimiser.gtol)


def test_adam_with_defaults_gets_near_the_optimum_and_says_how_near():
    scenario = pipeline.load("circle-in-circle", overrides={"optimiser.method": "adam"})
    solution = solve(Problem(scenario), progress=False)
    optimum = _terminal_reference(scenario)
    assert optimum < solution.costs["total"] < 1.05 * optimum
    measured = measured_relative_gradient(scenario, solution.controls)
    assert measured == pytest.approx(solution.relative_gradient, rel=1e-6)
    assert solution.converged == (measured <= scenario.optimiser.gtol)


@pytest.mark.parametrize("overrides", [
    {"optimiser.method": "adam", "optimiser.learning_rate": 100.0},
    {"optimiser.method": "gd", "optimiser.line_search": "none",
     "optimiser.learning_rate": 100.0},
])
def test_a_huge_step_is_flagged_diverged_and_returns_the_best_iterate(overrides):
    scenario = pipeline.load("circle-in-circle", overrides=overrides)
    solution = solve(Problem(scenario), progress=False)
    history = solution.history["total"]
    assert solution.stop_reason == "diverged" and solution.diverged
    assert not solution.converged
    assert max(history) > optimise.DIVERGENCE_FACTOR * history[0]
    assert solution.costs["total"] == history[-1] == min(history)
    positions, _ = Problem(scenario).rollout(torch.tensor(solution.controls))
    np.testing.assert_allclose(solution.positions, positions.numpy(), rtol=0, atol=1e-12)


def test_the_best_iterate_is_returned_not_the_last(make_scenario):
    """Adam with a constant step oscillates about the optimum, so its last iterate is worse than
    an earlier one; the solution is the earlier one."""
    scenario = make_scenario({"optimiser": {"method": "adam", "learning_rate": 0.5,
                                            "decay": 1.0, "iterations": 150}})
    solution = solve(Problem(scenario), progress=False)
    starts = solution.history["total"][:-1]
    assert starts[-1] > starts.min()  # the run did end above its best
    assert solution.costs["total"] <= starts.min()


class _Clock:
    """A stand-in for the time module whose clock advances one second per reading, so a time
    budget ends a solve after a fixed number of evaluations however loaded the machine is."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self) -> float:
        self.now += 1.0
        return self.now


def test_time_budget_returns_the_best_iterate_so_far(monkeypatch):
    scenario = pipeline.load("pincer-congestion")
    monkeypatch.setattr(optimise, "time", _Clock())
    solution = solve(Problem(scenario), time_budget=20.0, progress=False)
    assert solution.stop_reason == "time budget"
    assert solution.evaluations == 21  # the start reads 1 s, evaluation k reads k + 1 s
    assert not solution.converged
    history = solution.history["total"]
    assert solution.costs["total"] == history[-1] == min(history) < history[0]
    with pytest.raises(ValueError, match="time_budget"):
        solve(Problem(scenario), time_budget=0.0, progress=False)


def _interrupt_at(monkeypatch, evaluation: int) -> None:
    """Send this process SIGINT (as Ctrl-C does) during the given objective evaluation."""
    evaluate = Problem.evaluate
    calls = {"count": 0}

    def evaluate_then_interrupt(self, *args, **kwargs):
        calls["count"] += 1
        if calls["count"] == evaluation:
            os.kill(os.getpid(), signal.SIGINT)
        return evaluate(self, *args, **kwargs)
    monkeypatch.setattr(Problem, "evaluate", evaluate_then_interrupt)


def test_sigint_returns_the_best_iterate_marked_interrupted(monkeypatch):
    scenario = pipeline.load("split")
    _interrupt_at(monkeypatch, 12)
    solution = solve(Problem(scenario), progress=False)
    assert solution.stop_reason == "interrupted" and solution.interrupted
    assert not solution.converged
    history = solution.history["total"]
    assert solution.costs["total"] == history[-1] == min(history) < history[0]


def test_interrupted_optimise_writes_the_best_plan_then_stops(monkeypatch, tmp_path):
    scenario = pipeline.load("split")
    _interrupt_at(monkeypatch, 12)
    with pytest.raises(KeyboardInterrupt):
        pipeline.optimise(scenario, tmp_path, progress=False)
    monkeypatch.undo()
    report = pipeline.io.read_report(tmp_path)["plan"]
    assert report["stop_reason"] == "interrupted" and report["interrupted"]
    assert not report["converged"]
    plan = np.load(tmp_path / "plan.npz")
    assert plan["cost_history"][-1, 0] == pytest.approx(report["costs"]["total"], rel=1e-12)
    assert plan["controls"].shape == (scenario.horizon.steps, scenario.agents.count, 2)


def test_progress_lines_when_stderr_is_not_a_terminal(make_scenario, monkeypatch, capsys):
    monkeypatch.setattr(optimise, "PROGRESS_INTERVAL", 0.0)
    solution = solve(Problem(make_scenario()), progress=True, description="optimise test")
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == solution.evaluations
    assert lines[0].startswith("optimise test: iteration 1/600, J ")
    assert lines[-1].endswith(" it/s")


@pytest.mark.parametrize("requested, agents, expected", [(0, 25, 1), (3, 25, 3), (0, 200, None)])
def test_a_solve_sets_its_thread_count_and_restores_it(make_scenario, requested, agents,
                                                       expected):
    """Small problems run on one torch thread (``optimiser.threads = 0``), an explicit count is
    obeyed, large ones keep torch's setting; the caller's setting is restored either way."""
    scenario = make_scenario({"optimiser": {"threads": requested}})
    problem = Problem(scenario)
    problem.x0 = problem.x0.new_zeros((agents, 2))  # only the agent count matters here
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with optimise.intra_op_threads(problem):
            inside = torch.get_num_threads()
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert inside == (2 if expected is None else expected)
