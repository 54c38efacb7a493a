"""Transport engine: reused plans equal fresh exact solves, Sinkhorn bounds, chunked congestion."""

from __future__ import annotations

import numpy as np
import ot
import pytest
import tomli_w
import torch
from conftest import BASE, assert_refused, merged
from scipy.optimize import linear_sum_assignment

from mascot_mj.plan import Problem
from mascot_mj.plan.dynamics import rollout
from mascot_mj.plan.transport import (
    ExactTransport,
    References,
    SinkhornTransport,
    exact_plans,
    squared_distances,
    squared_norms,
    two_point_plans,
)
from mascot_mj.plan.transport import exact as exact_module
from mascot_mj.scenario import resolve


def _references(points: np.ndarray, weights: np.ndarray) -> References:
    tensor = torch.tensor(points)
    return References(tensor, weights, centre=False, normalise=False,
                      spread=float(weights @ (points ** 2).sum(axis=1)))


def _emd(positions: np.ndarray, points: np.ndarray, weights: np.ndarray) -> float:
    """Exact EMD by POT's network simplex, from scratch."""
    a = np.full(len(positions), 1.0 / len(positions))
    return ot.emd2(a, weights, ot.dist(positions, points), numItermax=10 ** 7)


def _reference_values(positions: np.ndarray, points: np.ndarray, weights: np.ndarray
                      ) -> np.ndarray:
    """Exact transport values (...) of positions (..., N, d), each solved from scratch here:
    scipy's ``linear_sum_assignment`` for assignments, POT's ``ot.emd2`` otherwise."""
    costs = ((positions[..., :, None, :] - points) ** 2).sum(axis=-1)
    flat = costs.reshape(-1, *costs.shape[-2:])
    count = costs.shape[-2]
    if count == len(weights) and np.all(weights == weights[0]):
        values = [cost[linear_sum_assignment(cost)].mean() for cost in flat]
    else:
        a = np.full(count, 1.0 / count)
        values = [ot.emd2(a, weights, cost, numItermax=10 ** 7) for cost in flat]
    return np.reshape(values, costs.shape[:-2])


@pytest.mark.parametrize("count, batch", [(1, 3), (25, 40), (200, 6), (333, 3)])
def test_batched_assignments_equal_scipy_assignments(count, batch):
    rng = np.random.default_rng(count)
    points = rng.normal(size=(count, 2))
    positions = rng.normal(size=(batch, count, 2))
    reference = _reference_values(positions, points, np.full(count, 1 / count))
    references = _references(points, np.full(count, 1 / count))
    for engine in (ExactTransport(), ExactTransport(reuse=False)):
        plan = engine.plan(torch.tensor(positions), references, key="k")
        np.testing.assert_allclose(plan.value, reference, rtol=1e-12, atol=0)
        assert np.array_equal(np.sort(plan.assigned, axis=-1), np.tile(np.arange(count),
                                                                        (batch, 1)))
        assigned_cost = ((positions - points[plan.assigned]) ** 2).sum(axis=-1).mean(axis=-1)
        np.testing.assert_allclose(assigned_cost, reference, rtol=1e-12, atol=0)
    costs = ((positions[..., :, None, :] - points) ** 2).sum(axis=-1)
    plans = exact_plans(costs, np.full(count, 1 / count), np.full(count, 1 / count))
    np.testing.assert_allclose((plans * costs).sum(axis=(-2, -1)), reference, rtol=1e-12, atol=0)


@pytest.mark.parametrize("layout", ["identical agents", "identical references", "lattice"])
def test_tied_assignments_are_valid_permutations_of_optimal_cost(layout):
    """Every permutation (or many) is optimal: the plan is still a permutation at the optimum."""
    rng = np.random.default_rng(11)
    count = 210
    lattice = np.stack(np.meshgrid(np.arange(15), np.arange(14)), axis=-1).reshape(-1, 2)
    points, positions = {
        "identical agents": (rng.normal(size=(count, 2)), np.zeros((2, count, 2))),
        "identical references": (np.ones((count, 2)), rng.normal(size=(2, count, 2))),
        "lattice": (lattice + 0.5, np.stack([lattice, lattice[::-1]]).astype(float)),
    }[layout]
    references = _references(points, np.full(count, 1 / count))
    plan = ExactTransport().plan(torch.tensor(positions), references, key="k")
    assert np.array_equal(np.sort(plan.assigned, axis=-1), np.tile(np.arange(count), (2, 1)))
    assert torch.allclose(plan.targets * count, torch.tensor(points[plan.assigned]))
    np.testing.assert_allclose(plan.value, _reference_values(positions, points,
                                                             np.full(count, 1 / count)),
                               rtol=1e-12, atol=1e-15)


# An infinite cost makes POT report the problem infeasible and the value 0 x inf: the NaN value
# those warnings announce is what the test asserts.
@pytest.mark.filterwarnings("ignore:Problem infeasible:UserWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered in multiply:RuntimeWarning")
@pytest.mark.parametrize("count", [12, 200])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_position_gives_a_nan_value_and_leaves_the_batch_exact(count, bad):
    rng = np.random.default_rng(12)
    points = rng.normal(size=(count, 2))
    positions = rng.normal(size=(3, count, 2))
    positions[1, 4, 0] = bad
    references = _references(points, np.full(count, 1 / count))
    for engine in (ExactTransport(), ExactTransport(reuse=False),
                   ExactTransport(warm_assignment_agents=1)):
        value = engine.plan(torch.tensor(positions), references, key="k").value
        assert np.isnan(value[1])
        np.testing.assert_allclose(value[[0, 2]], _reference_values(positions[[0, 2]], points,
                                                                    np.full(count, 1 / count)),
                                   rtol=1e-12, atol=0)


ENGINES = {"reused": ExactTransport, "fresh": lambda: ExactTransport(reuse=False),
           "certified": lambda: ExactTransport(certify_assignments=True),
           "warm simplex": lambda: ExactTransport(warm_assignment_agents=2),
           "small chunks": lambda: ExactTransport(chunk_bytes=1)}


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("count, uniform", [(9, True), (2, False), (4, False), (9, False),
                                            (5, True)])
def test_stacked_references_match_each_problem_to_its_own_shape(engine, count, uniform):
    """K shapes stacked (as a show's keyframes are batched) give each problem the exact EMD to
    its own shape, solved from scratch here one problem at a time, on every solver path
    (assignments, closed form for two points, network simplex; reused across calls)."""
    rng = np.random.default_rng(count + 10 * uniform)
    batch, agents = 6, 9
    shapes = [_references(rng.normal(size=(count, 2)), np.full(count, 1 / count) if uniform
                          else rng.dirichlet(np.ones(count))) for _ in range(batch)]
    stacked = References(torch.stack([shape.points for shape in shapes]),
                         np.stack([shape.weights for shape in shapes]), centre=False,
                         normalise=False, spread=np.array([shape.spread for shape in shapes]))
    solver = ENGINES[engine]()
    for shift in (0.0, 0.05):  # the second call reuses the first's plans and duals
        positions = rng.normal(size=(batch, agents, 2)) + shift
        plan = solver.plan(torch.tensor(positions), stacked, key="keyframes")
        expected = [_reference_values(positions[k], shape.points.numpy(), shape.weights)
                    for k, shape in enumerate(shapes)]
        np.testing.assert_allclose(plan.value, expected, rtol=1e-12, atol=0)
        np.testing.assert_allclose(plan.cost(torch.tensor(positions)).numpy(), expected,
                                   rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="one shape per problem"):
        solver.plan(torch.tensor(positions[:-1]), stacked, key="other")


def test_assignment_threads_follow_torch(monkeypatch):
    """The sweep's workers run one torch thread each; the native assignment batch follows."""
    calls = []
    solver = exact_module.lap.lapjvr_batch

    def recording(costs, **options):
        calls.append(options["n_threads"])
        return solver(costs, **options)
    monkeypatch.setattr(exact_module.lap, "lapjvr_batch", recording)
    threads = torch.get_num_threads()
    try:
        for wanted in (1, 2):
            torch.set_num_threads(wanted)
            exact_module.solve_assignments(np.random.default_rng(0).random((4, 5, 5)))
    finally:
        torch.set_num_threads(threads)
    assert calls == [1, 2]


def test_two_point_closed_form_equals_network_simplex():
    rng = np.random.default_rng(3)
    positions = rng.normal(size=(20, 17, 2))
    points = rng.normal(size=(2, 2))
    weights = np.array([0.37, 0.63])
    costs = torch.tensor(ot.dist(positions.reshape(-1, 2), points).reshape(20, 17, 2))
    plans = two_point_plans(costs, torch.full((17,), 1 / 17, dtype=torch.float64), weights)
    assert torch.allclose(plans.sum(dim=-1), torch.tensor(1 / 17, dtype=torch.float64))
    assert torch.allclose(plans.sum(dim=-2), torch.tensor(weights))
    ours = (plans * costs).sum(dim=(-2, -1)).numpy()
    reference = [_emd(x, points, weights) for x in positions]
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-13)


def test_a_carried_assignment_that_stopped_being_optimal_is_resolved():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(30, 2))
    weights = np.full(30, 1 / 30)
    references = _references(points, weights)
    engine = ExactTransport(certify_assignments=True)
    positions = points[rng.permutation(30)] + 0.01 * rng.normal(size=(30, 2))
    engine.plan(torch.tensor(positions[None]), references, key="k")
    moved = positions.copy()
    moved[[0, 1]] = moved[[1, 0]]  # two agents trade places: the old plan is now far off
    plan = engine.plan(torch.tensor(moved[None]), references, key="k")
    assert engine.statistics.resolved == 2
    assert plan.value[0] == pytest.approx(_emd(moved, points, weights), abs=1e-13)


class _Checked:
    """A transport engine that checks every plan against scipy / POT solves from scratch: the
    value it reports and the cost of the plan it returns (what the gradient is taken through)."""

    def __init__(self, engine):
        self.engine = engine
        self.worst, self.calls, self.changes, self.previous = 0.0, 0, 0, None

    def plan(self, positions, references, *, key):
        plan = self.engine.plan(positions, references, key=key)
        reference = _reference_values(positions.detach().numpy(), references.points.numpy(),
                                      references.weights)
        cost = plan.cost(positions.detach()).numpy()
        self.worst = max(self.worst, float(np.abs(plan.value - reference).max()),
                         float(np.abs(cost - reference).max()))
        if self.previous is not None and self.previous.shape == plan.assigned.shape:
            self.changes += int((self.previous != plan.assigned).any(axis=-1).sum())
        self.previous, self.calls = plan.assigned, self.calls + 1
        return plan


RANDOM_SHAPES = {
    "assignment": {"kind": "points", "points": np.random.default_rng(5).uniform(
        -1, 1, size=(12, 2)).tolist()},
    "weighted": {"kind": "points", "points": np.random.default_rng(6).uniform(
        -1, 1, size=(5, 2)).tolist(), "weights": [0.1, 0.3, 0.2, 0.25, 0.15]},
    "two points": {"kind": "points", "points": [[0.0, 0.6], [0.0, -0.6]],
                   "weights": [0.4, 0.6]},
}


def _controls_along(problem: Problem, path: np.ndarray) -> torch.Tensor:
    """Controls (S, N, d) whose rollout from the problem's start passes through ``path``
    (S, N, d) at x_1 .. x_S: each x_s - x_0 is the same lower-triangular, invertible linear map
    of the controls, read off the rollout of unit controls and solved for."""
    steps = problem.steps
    units = torch.eye(steps, dtype=problem.dtype)[:, :, None, None]  # (S, S, 1, 1)
    still = problem.x0.new_zeros((1, 1))
    gains = rollout(still, still, units, dt=problem.dt, substeps=problem.substeps,
                    integrator=problem.integrator)[0][:, 1:, 0, 0].T  # (S states, S controls)
    moves = problem.tensor(path) - problem.x0
    controls = torch.linalg.solve(gains, moves.reshape(steps, -1)).reshape(moves.shape)
    positions, _ = problem.rollout(controls)
    np.testing.assert_allclose(positions[1:].numpy(), path, rtol=0, atol=1e-9)
    return controls


@pytest.mark.parametrize("kind, certify", [("assignment", True), ("assignment", False),
                                           ("weighted", False), ("two points", False)])
def test_reused_plans_equal_fresh_solves_along_a_prescribed_path(kind, certify):
    """Evaluations along a fixed sequence of controls, not an optimisation (whose length would
    depend on where its line search gives up): every plan carried from the previous evaluation
    equals a fresh exact solve, and the sequence forces the plans to change many times."""
    scenario = resolve(merged(BASE, {
        "seed": 4,
        "agents": {"count": 12, "radius": 0.02, "start": {
            "layout": "random", "low": [-1.0, -1.0], "high": [1.0, 1.0]}},
        "horizon": {"duration": 1.0, "steps": 30, "substeps": 1},
        "terminal": {"shape": {"kind": "points", "points": np.random.default_rng(7).uniform(
            1, 3, size=(12, 2)).tolist()}},
        "running": {"shape": RANDOM_SHAPES[kind]},
        "costs": {"terminal_shape": 100.0, "terminal_velocity": 10.0, "running_shape": 20.0,
                  "congestion": 0.5, "congestion_sigma": 0.2},
    }))
    checked = Problem(scenario)
    # certify: assignments certified by duals rather than solved afresh (the default).
    checked.terminal_transport = _Checked(ExactTransport(certify_assignments=certify))
    checked.running_transport = _Checked(ExactTransport(certify_assignments=certify))
    fresh = Problem(scenario)
    fresh.terminal_transport = ExactTransport(reuse=False)
    fresh.running_transport = ExactTransport(reuse=False)

    # From seeded controls to those of the same paths with agent i in agent i + 1's place at
    # every step (the agents cross each other), and back. This relabelling has no fixed point
    # and relabels the rows of the (generically unique) optimal plans, so at the two ends every
    # step's plan and the terminal plan assign some agent differently: every agent of an
    # assignment, and with fewer references an agent next to one of another reference (an
    # exact, vertex plan uses more than one). Each sweep passes through every such change, on
    # any machine: at least 2 S running and 2 terminal plan changes in the two sweeps.
    rng = np.random.default_rng(8)
    start, _ = checked.rollout(checked.tensor(rng.normal(scale=3.0, size=checked.shape)))
    start = start[1:].numpy()
    shifted = np.roll(np.arange(scenario.agents.count), -1)
    ends = _controls_along(checked, start), _controls_along(checked, start[:, shifted])
    sweep = np.concatenate([np.linspace(0, 1, 41), np.linspace(1, 0, 41)[1:]])
    for t in sweep:
        # Seeded perturbations as an optimiser's trial points make, none at the two ends.
        noise = 4 * t * (1 - t) * rng.normal(scale=0.05, size=checked.shape)
        controls = (1 - t) * ends[0] + t * ends[1] + checked.tensor(noise)
        results = []
        for problem in (checked, fresh):
            u = controls.clone().requires_grad_(True)
            total, terms, _ = problem.evaluate(u)
            results.append((terms, torch.autograd.grad(total, u)[0]))
        (terms, gradient), (fresh_terms, fresh_gradient) = results
        for name in ("terminal_shape", "running_shape"):
            assert terms[name].item() == pytest.approx(fresh_terms[name].item(), rel=1e-12)
        torch.testing.assert_close(gradient, fresh_gradient, rtol=1e-9,
                                   atol=1e-9 * fresh_gradient.abs().max().item())

    running, terminal = checked.running_transport, checked.terminal_transport
    assert running.worst <= 1e-12 and terminal.worst <= 1e-12
    assert running.calls == terminal.calls == len(sweep)
    assert running.changes >= 2 * scenario.horizon.steps, running.changes
    assert terminal.changes >= 2, terminal.changes
    if certify:
        statistics = running.engine.statistics
        assert statistics.certified > statistics.resolved  # the reuse is real


@pytest.mark.slow
def test_sinkhorn_emd_is_within_its_bound_of_the_exact_emd():
    rng = np.random.default_rng(2)
    positions = rng.normal(size=(3, 200, 2))
    points = rng.uniform(-1, 1, size=(200, 2))
    weights = rng.uniform(0.5, 1.5, size=200)
    weights /= weights.sum()
    solver = SinkhornTransport(blur=0.05, scaling=0.9)
    upper, lower = solver.bounds(torch.tensor(positions), _references(points, weights))
    exact = np.array([_emd(x, points, weights) for x in positions])
    assert np.all(lower <= exact + 1e-12) and np.all(exact <= upper + 1e-12)
    assert np.all(upper - lower <= 0.05 * exact)  # a useful bound, not a vacuous one
    plan = solver.plan(torch.tensor(positions), _references(points, weights), key="k")
    assert plan.row_mass.sum(dim=-1).numpy() == pytest.approx(1.0, abs=1e-6)


def test_sinkhorn_cost_gradient_is_the_envelope_gradient():
    """Value and gradient agree (the line search sees one function): central differences
    of the entropic value, re-solved at each point, match the envelope gradient."""
    rng = np.random.default_rng(8)
    positions = torch.tensor(rng.normal(size=(40, 2)), requires_grad=True)
    references = _references(rng.normal(size=(30, 2)), np.full(30, 1 / 30))
    solver = SinkhornTransport(blur=0.3, scaling=0.9)
    cost = solver.plan(positions, references, key="k").cost(positions)
    (gradient,) = torch.autograd.grad(cost, positions)
    direction = torch.tensor(rng.normal(size=(40, 2)))
    step = 1e-5

    def value(x):
        return solver.plan(x, references, key="k").cost(x).item()
    numeric = (value(positions + step * direction) - value(positions - step * direction)) / (
        2 * step)
    assert (gradient * direction).sum().item() == pytest.approx(numeric, rel=1e-5)


def _dense_congestion(positions: torch.Tensor, sigma: float) -> torch.Tensor:
    """The kernel sum written out with broadcasting, differentiated by autograd."""
    gaps = ((positions[..., :, None, :] - positions[..., None, :, :]) ** 2).sum(dim=-1)
    return torch.exp(-gaps / (2 * sigma ** 2)).sum(dim=(-2, -1)) - positions.shape[-2]


@pytest.mark.parametrize("dimension", [1, 2, 3, 4])
def test_squared_norms_are_the_summed_squares_bitwise_with_their_gradient(dimension):
    vectors = torch.tensor(np.random.default_rng(dimension).normal(size=(7, 5, dimension)),
                           requires_grad=True)
    norms = squared_norms(vectors)
    assert torch.equal(norms, (vectors ** 2).sum(dim=-1))
    (gradient,) = torch.autograd.grad((norms * torch.arange(5.0)).sum(), vectors)
    assert torch.equal(gradient, 2 * vectors.detach() * torch.arange(5.0)[:, None])


@pytest.mark.parametrize("batched", [False, True], ids=["one shape", "stacked shapes"])
def test_squared_distances_equal_pairwise_differences(batched):
    """Against the (..., N, M, d) differences squared and summed, with the same points met
    twice (a distance that rounds below zero in the expansion is clamped to zero)."""
    rng = np.random.default_rng(1)
    points = torch.tensor(rng.normal(scale=3.0, size=(4, 6, 3)))
    references = torch.tensor(rng.normal(scale=3.0, size=(4, 5, 3) if batched else (5, 3)))
    references[..., 0, :] = points[..., 0, :] if batched else points[0, 0]
    distances = squared_distances(points, references)
    expected = ((points[..., :, None, :] - references[..., None, :, :]) ** 2).sum(dim=-1)
    assert distances.shape == (4, 6, 5)
    assert torch.allclose(distances, expected, rtol=1e-12, atol=1e-12)
    assert (distances >= 0).all()


@pytest.mark.parametrize("neighbours", [False, True], ids=["chunked", "neighbours"])
def test_bounded_memory_congestion_equals_the_dense_form(make_scenario, neighbours):
    problem = Problem(make_scenario({"costs": {"congestion": 1.0, "congestion_sigma": 0.3}}))
    rng = np.random.default_rng(0)
    # Spread wide enough that the neighbour cut-off (8.6 sigma) drops most pairs.
    positions = torch.tensor(rng.uniform(-8, 8, size=(9, 60, 2)), requires_grad=True)
    weights = torch.tensor(rng.uniform(size=9))
    reference = (weights * _dense_congestion(positions, 0.3)).sum()
    (expected,) = torch.autograd.grad(reference, positions)
    problem.congestion_budget = 2 * 8 * 60 * 60  # two steps a chunk: five chunks
    problem.congestion_neighbours = neighbours
    value = (weights * problem.congestion(positions)).sum()
    (gradient,) = torch.autograd.grad(value, positions)
    assert value.item() == pytest.approx(reference.item(), rel=1e-10)
    assert torch.allclose(gradient, expected, rtol=1e-10, atol=1e-12 * expected.abs().max())


@pytest.mark.parametrize("table, field", [
    ({"solver": "hungarian"}, "transport.solver"),
    ({"solver": "sinkhorn", "blur": 0.0}, "transport.blur"),
    ({"solver": "sinkhorn", "blur": -0.1}, "transport.blur"),
    ({"solver": "sinkhorn", "scaling": 1.0}, "transport.scaling"),
    ({"blur": 0.05}, "transport.blur"),
    ({"solver": "exact", "scaling": 0.5}, "transport.scaling"),
])
def test_bad_transport_options_give_one_line_naming_the_field(table, field, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(merged(BASE, {"transport": table})))
    assert_refused(path, field, tmp_path, capsys)


def test_sinkhorn_run_reports_its_gap_to_the_exact_emd(make_scenario, tmp_path):
    from mascot_mj import io, pipeline
    scenario = make_scenario({
        "agents": {"count": 9, "start": {"layout": "grid", "rows": 3, "cols": 3,
                                         "spacing": 0.3}},
        "terminal": {"shape": {"kind": "ring", "centre": [1.0, 0.0], "radius": 0.4,
                               "count": 9}},
        "costs": {"running_shape": 5.0},
        "transport": {"solver": "sinkhorn", "blur": 0.05},
        "optimiser": {"method": "lbfgs", "iterations": 5}})
    pipeline.optimise(scenario, tmp_path, progress=False)
    transport = io.read_report(tmp_path)["plan"]["transport"]
    assert transport["solver"] == "sinkhorn" and transport["reg"] == pytest.approx(0.005)
    for part in ("terminal", "running"):
        assert 0 <= transport[part]["error"] <= transport[part]["bound"]


def test_large_assignments_by_the_warm_simplex_equal_scipy_assignments():
    rng = np.random.default_rng(9)
    points = rng.normal(size=(200, 2))
    weights = np.full(200, 1 / 200)
    references = _references(points, weights)
    engine = ExactTransport(warm_assignment_agents=200)
    positions = rng.normal(size=(2, 200, 2))
    for _ in range(3):  # cold, then warm-started from the previous duals
        positions = positions + 0.05 * rng.normal(size=positions.shape)
        plan = engine.plan(torch.tensor(positions), references, key="k")
        np.testing.assert_allclose(plan.value, _reference_values(positions, points, weights),
                                   rtol=1e-12, atol=0)
        assert np.array_equal(np.sort(plan.assigned, axis=-1), np.tile(np.arange(200), (2, 1)))
    assert engine.statistics.resolved == 6


@pytest.mark.parametrize("name", ["pincer-1000", "circle-in-circle-1000"])
def test_thousand_agent_scenarios_start_apart_with_feasible_targets(name):
    from scipy.spatial import cKDTree

    from mascot_mj import pipeline
    scenario = pipeline.load(name)
    assert scenario.agents.count == 1000
    diameter = 2 * scenario.agents.radius
    for points in (scenario.agents.start, scenario.terminal.shape.points):
        nearest, _ = cKDTree(points).query(points, k=2)
        assert nearest[:, 1].min() > diameter  # no overlap at the start or between targets
    assert len(scenario.terminal.shape.points) == 1000


def test_sinkhorn_refuses_a_stack_of_shapes():
    from mascot_mj.plan.transport.sinkhorn import SinkhornTransport

    rng = np.random.default_rng(4)
    shapes = [_references(rng.normal(size=(5, 2)), np.full(5, 0.2)) for _ in range(3)]
    stacked = References(torch.stack([shape.points for shape in shapes]),
                         np.stack([shape.weights for shape in shapes]), centre=False,
                         normalise=False, spread=np.array([shape.spread for shape in shapes]))
    with pytest.raises(ValueError, match="one shape"):
        SinkhornTransport(blur=0.05, scaling=0.5).plan(torch.tensor(rng.normal(size=(3, 5, 2))),
                                                       stacked, key="k")
