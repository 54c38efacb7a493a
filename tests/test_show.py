"""Shows: keyframes, text / sphere / points-file shapes, ground, safety limits, baseline, export."""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import ot
import pytest
import tomli_w
import torch
from conftest import BASE, assert_refused
from scipy.spatial.distance import pdist

from mascot_mj import pipeline
from mascot_mj.cli import main
from mascot_mj.errors import ScenarioError
from mascot_mj.physics import simulate
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.neighbours import close_pairs
from mascot_mj.plan.receding import RecedingProblem
from mascot_mj.scenario import feasibility, load, memory, resolve, shapes
from mascot_mj.show import baseline, export, safety

#: A small 3D show: takeoff grid on the floor, a ring held still, a sphere at T. Both formations
#: are spaced wider than safety.min_distance (ring 0.7 m, sphere 0.63 m).
SHOW = {
    "dimension": 3,
    "agents": {"count": 6, "radius": 0.1, "max_accel": 20.0,
               "start": {"layout": "grid", "rows": 2, "cols": 3, "spacing": 0.6,
                         "centre": [0.0, 0.0, 0.1]}},
    "arena": {"ground": True},
    "horizon": {"duration": 2.0, "steps": 10},
    "safety": {"min_distance": 0.6, "max_speed_xy": 0.5, "max_speed_z": 0.3, "max_accel": 0.8,
               "max_altitude": 1.0},
    "costs": {"separation": 50.0, "speed_limit": 5.0, "accel_limit": 3.0, "altitude": 40.0,
              "keyframe_hold": 2.0},
    "keyframes": [
        {"time": 0.8, "hold": 0.4,
         "shape": {"kind": "ring", "centre": [0.0, 0.0, 0.8], "radius": 0.7, "count": 6}},
        {"time": 2.0, "shape": {"kind": "sphere", "centre": [0.0, 0.0, 0.6], "radius": 0.5,
                                "count": 6}},
    ],
}


def _show(**changes) -> dict:
    document = copy.deepcopy(SHOW)
    document.update(changes)
    return document


def _semi_implicit(x0, controls, dt):
    """Hand-written MuJoCo Euler, one substep per control step: (S+1, N, d) x and v."""
    x, v = [x0], [np.zeros_like(x0)]
    for u in controls:
        v.append(v[-1] + dt * u)
        x.append(x[-1] + dt * v[-1])
    return np.array(x), np.array(v)


def _emd_by_permutation(points, targets):
    """Uniform EMD by brute force over assignments: min_pi mean_i |x_i - z_pi(i)|^2."""
    return min(((points - targets[list(order)]) ** 2).sum(axis=1).mean()
               for order in itertools.permutations(range(len(targets))))


# ---------------------------------------------------------------------------------------------
# Keyframes


def test_keyframe_costs_fall_on_their_time_indices():
    targets_a = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]
    targets_b = [[2.0, 2.0], [2.5, 2.0], [2.0, 2.5]]
    scenario = resolve({
        "agents": {"count": 3, "max_accel": 50.0,
                   "start": {"layout": "points", "points": [[0, 0], [0.5, 0], [0, 0.5]]}},
        "horizon": {"duration": 1.0, "steps": 5},
        "costs": {"terminal_shape": 3.0, "terminal_velocity": 0.7, "effort": 0.2,
                  "keyframe_hold": 5.0},
        "keyframes": [
            {"time": 0.4, "hold": 0.2, "shape": {"kind": "points", "points": targets_a}},
            {"time": 1.0, "shape": {"kind": "points", "points": targets_b}},
        ]})
    assert [k.step for k in scenario.keyframes] == [2, 5]
    assert [k.hold_steps for k in scenario.keyframes] == [1, 0]
    problem = Problem(scenario)
    controls = np.random.default_rng(3).normal(size=problem.shape)
    _, terms, _ = problem.evaluate(problem.tensor(controls))
    x, v = _semi_implicit(scenario.agents.start, controls, 0.2)
    shape = 3.0 * (_emd_by_permutation(x[2], np.array(targets_a))
                   + _emd_by_permutation(x[5], np.array(targets_b)))
    hold = 5.0 * 0.5 * ((v[2] ** 2).sum(axis=1).mean() + (v[3] ** 2).sum(axis=1).mean())
    np.testing.assert_allclose(terms["terminal_shape"].item(), shape, rtol=1e-12)
    np.testing.assert_allclose(terms["keyframe_hold"].item(), hold, rtol=1e-12)
    np.testing.assert_allclose(terms["terminal_velocity"].item(),
                               0.7 * 0.5 * (v[5] ** 2).sum(axis=1).mean(), rtol=1e-12)


@pytest.mark.parametrize("placement", ["absolute", "mean"])
def test_one_keyframe_show_is_the_terminal_problem_exactly(make_scenario, placement):
    shape = {"kind": "ring", "centre": [1.0, 0.2], "radius": 0.4, "count": 4}
    extra = {"mean_target": [0.8, 0.1]} if placement == "mean" else {}
    costs = {"terminal_mean": 2.0, "congestion": 0.5, "running_shape": 0.3}
    terminal = make_scenario({"terminal": {"placement": placement, "shape": shape, **extra},
                              "costs": costs})
    document = copy.deepcopy(terminal.config)
    del document["terminal"]
    document["keyframes"] = [{"time": 1.0, "placement": placement, "shape": shape, **extra}]
    show = resolve(document)
    controls = np.random.default_rng(0).normal(size=(10, 4, 2))
    results = []
    for scenario in (terminal, show):
        problem = Problem(scenario)
        parameters = problem.tensor(controls).requires_grad_(True)
        total, terms, _ = problem.evaluate(parameters)
        (gradient,) = torch.autograd.grad(total, parameters)
        results.append((total.item(), {k: t.item() for k, t in terms.items()}, gradient))
    assert results[0][0] == results[1][0]
    assert results[0][1] == results[1][1]
    assert torch.equal(results[0][2], results[1][2])


def test_a_show_assignment_is_each_agents_place_in_the_next_formation():
    """Each state's role is the agent's place in the next keyframe's formation, matched at that
    keyframe's state: brute force over assignments, independently of the package."""
    scenario = resolve(_show())
    problem = Problem(scenario)
    controls = np.random.default_rng(4).normal(scale=0.4, size=problem.shape)
    positions, _ = problem.rollout(problem.tensor(controls))
    roles = problem.assignment(positions)
    path = positions.numpy()
    expected = np.empty_like(roles)
    previous = -1
    for keyframe in scenario.keyframes:
        targets = keyframe.shape.points
        state = path[keyframe.step]
        order = min(itertools.permutations(range(len(targets))),
                    key=lambda order: ((state - targets[list(order)]) ** 2).sum())
        expected[previous + 1:keyframe.step + 1] = order
        previous = keyframe.step
    np.testing.assert_array_equal(roles, expected)


def test_resolve_drops_keyframes_already_passed():
    scenario = resolve(_show())
    full = Problem(scenario)
    later = Problem(scenario, positions=scenario.agents.start, steps=5)  # from t = 1.0 s
    assert [term.index for term in full._keyframes] == [4, 10]
    # The ring keyframe (step 4, held to step 6) is passed but for one state of its hold.
    assert [(term.index, term.hold) for term in later._keyframes] == [
        (None, slice(1, 2)), (5, slice(0, 0))]
    controls = later.tensor(np.random.default_rng(4).normal(size=later.shape))
    _, terms, plans = later.evaluate(controls)
    assert set(plans) == {"terminal"}  # only the sphere's shape is still to be reached
    _, velocities = later.rollout(controls)
    np.testing.assert_allclose(terms["keyframe_hold"].item(),
                               2.0 * 0.5 * (velocities[1] ** 2).sum(-1).mean().item())


def test_a_show_round_trips_through_its_resolved_config():
    show = resolve(_show())
    again = resolve(show.config)
    assert "terminal" not in show.config and len(show.config["keyframes"]) == 2
    for first, second in zip(show.keyframes, again.keyframes, strict=True):
        assert (first.time, first.hold, first.step) == (second.time, second.hold, second.step)
        np.testing.assert_array_equal(first.shape.points, second.shape.points)
    assert again.safety == show.safety and again.ground


def test_limit_terms_have_exact_gradients():
    problem = Problem(resolve(_show()))
    rng = np.random.default_rng(1)
    controls = torch.tensor(rng.normal(scale=0.8, size=problem.shape), requires_grad=True)
    total, terms, plans = problem.evaluate(controls)
    for name in ("separation", "speed_limit", "accel_limit", "altitude", "keyframe_hold"):
        assert terms[name].item() > 0, name
    (gradient,) = torch.autograd.grad(total, controls)
    eps = 1e-6
    for _ in range(15):
        index = tuple(int(rng.integers(0, n)) for n in problem.shape)
        shifted = [controls.detach().clone() for _ in range(2)]
        shifted[0][index] += eps
        shifted[1][index] -= eps
        values = [problem.evaluate(c, plans=plans)[0].item() for c in shifted]
        np.testing.assert_allclose((values[0] - values[1]) / (2 * eps), gradient[index].item(),
                                   rtol=1e-6, atol=1e-6)


def test_close_pairs_match_all_pairs():
    positions = np.random.default_rng(2).uniform(0, 3, size=(7, 40, 3))
    found = {tuple(row) for row in close_pairs(positions, 0.5)}
    expected = {(s, i, j) for s in range(7) for i in range(40) for j in range(i + 1, 40)
                if np.linalg.norm(positions[s, i] - positions[s, j]) < 0.5}
    assert found == expected and expected


# ---------------------------------------------------------------------------------------------
# Shapes


def test_text_points_are_inside_the_glyphs_and_spaced():
    outline = shapes.glyph_outline("MASCOT")
    points, pitch = shapes.glyph_grid(outline, 120)
    assert points.shape == (120, 2)
    assert shapes.inside_glyphs(outline, points).all()
    assert pdist(points).min() >= pitch * (1 - 1e-12)
    # The spacing is that of an even spread: at least half of sqrt(glyph area / count).
    fine = np.stack(np.meshgrid(np.linspace(-4, 4, 1600), np.linspace(-0.5, 0.5, 200)),
                    axis=-1).reshape(-1, 2)
    area = shapes.inside_glyphs(outline, fine).mean() * 8.0
    assert pitch >= 0.5 * math.sqrt(area / 120)
    # An O has a hole: no point in its middle.
    ring, _ = shapes.glyph_grid(shapes.glyph_outline("O"), 40)
    assert np.linalg.norm(ring, axis=1).min() > 0.15


def test_text_shape_is_oriented_and_sized():
    centre = np.array([1.0, 2.0, 20.0])
    points = shapes.text(text="MASCOT", count=80, height=12.0, centre=centre,
                         normal=np.array([0.0, -1.0, 0.0]))
    np.testing.assert_allclose(points[:, 1], 2.0, atol=1e-12)  # in the plane y = 2
    assert 9.0 < np.ptp(points[:, 2]) <= 12.0
    # Seen from -y the text reads left to right (+x) and upright (+z): mapped back to the
    # glyphs' own coordinates every point is inside them (mirrored, most would not be).
    planar = (points - centre)[:, [0, 2]] / 12.0
    assert shapes.inside_glyphs(shapes.glyph_outline("MASCOT"), planar).all()
    assert not shapes.inside_glyphs(shapes.glyph_outline("MASCOT"),
                                    planar * [-1.0, 1.0]).all()


def test_sphere_points_lie_on_the_shell_evenly():
    centre = np.array([0.0, 1.0, 5.0])
    points = shapes.sphere(centre=centre, radius=8.0, count=200)
    np.testing.assert_allclose(np.linalg.norm(points - centre, axis=1), 8.0, rtol=1e-12)
    assert pdist(points).min() > 0.7 * math.sqrt(4 * math.pi * 64 / 200)
    np.testing.assert_allclose(points.mean(axis=0), centre, atol=0.1)


def test_points_file_is_read_relative_to_the_scenario(tmp_path):
    (tmp_path / "shapes").mkdir()
    (tmp_path / "shapes" / "star.csv").write_text("# x, y, weight\n1,0,0.25\n0,1,0.75\n")
    document = {
        "agents": {"count": 4, "start": {"layout": "grid", "rows": 2, "cols": 2,
                                         "spacing": 0.5}},
        "horizon": {"duration": 1.0, "steps": 10},
        "terminal": {"shape": {"kind": "points-file", "points_file": "shapes/star.csv"}}}
    path = tmp_path / "show.toml"
    path.write_text(tomli_w.dumps(document))
    scenario = pipeline.load(path)
    np.testing.assert_array_equal(scenario.terminal.shape.points, [[1, 0], [0, 1]])
    np.testing.assert_array_equal(scenario.terminal.shape.weights, [0.25, 0.75])
    # The resolved scenario holds the points, so a run directory reloads without the file.
    assert resolve(scenario.config).terminal.shape.points.tolist() == [[1, 0], [0, 1]]


# ---------------------------------------------------------------------------------------------
# Bad input

BAD_SHOWS = {
    "out of order": (lambda d: d["keyframes"].reverse(), "keyframes[1].time"),
    "overlapping hold": (lambda d: d["keyframes"][0].update(hold=1.2), "keyframes[1].time"),
    "beyond horizon": (lambda d: d["keyframes"][1].update(time=2.4), "keyframes[1].time"),
    "hold beyond horizon": (lambda d: d["keyframes"][1].update(hold=0.2), "keyframes[1].hold"),
    "off the control grid": (lambda d: d["keyframes"][0].update(time=0.75),
                             "keyframes[0].time"),
    "empty text": (lambda d: d["keyframes"][0].update(
        shape={"kind": "text", "text": " ", "count": 6}), "keyframes[0].shape.text"),
    "missing points file": (lambda d: d["keyframes"][0].update(
        shape={"kind": "points-file", "points_file": "nowhere.csv"}),
        "keyframes[0].shape.points_file"),
    "negative min distance": (lambda d: d["safety"].update(min_distance=-1.0),
                              "safety.min_distance"),
    "negative speed": (lambda d: d["safety"].update(max_speed_z=-2.0), "safety.max_speed_z"),
    "negative accel": (lambda d: d["safety"].update(max_accel=-4.0), "safety.max_accel"),
    "terminal and keyframes": (lambda d: d.update(terminal={"shape": SHOW["keyframes"][1][
        "shape"]}), "terminal"),
    "formation below the floor": (lambda d: d["keyframes"][1]["shape"].update(
        centre=[0.0, 0.0, 0.2]), "keyframes[1].shape"),
    "ground in 2D": (lambda d: d.update(dimension=2, agents={
        **d["agents"], "start": {"layout": "grid", "rows": 2, "cols": 3, "spacing": 0.5}},
        keyframes=[{"time": 2.0, "shape": {"kind": "ring", "radius": 0.5, "count": 6}}],
        safety={}), "arena.ground"),
    "sphere in 2D": (lambda d: d.update(dimension=2, arena={}, agents={
        **d["agents"], "start": {"layout": "grid", "rows": 2, "cols": 3, "spacing": 0.5}},
        keyframes=[{"time": 2.0, "shape": {"kind": "sphere", "radius": 0.5, "count": 6}}],
        safety={}), "keyframes[0].shape.kind"),
    # Issue 17: each of these loaded silently or ended in a traceback.
    "zero-width text": (lambda d: d["keyframes"][0].update(
        shape={"kind": "text", "text": "\u200b\u200b", "count": 6}), "keyframes[0].shape.text"),
    "text with a newline": (lambda d: d["keyframes"][0].update(
        shape={"kind": "text", "text": "MA\nSCOT", "count": 6}), "keyframes[0].shape.text"),
    "text the font lacks": (lambda d: d["keyframes"][0].update(
        shape={"kind": "text", "text": "中文", "count": 6}), "keyframes[0].shape.text"),
    "text too small for its agents": (lambda d: d["keyframes"][0].update(shape={
        "kind": "text", "text": "I", "count": 6, "height": 0.3, "centre": [0.0, 0.0, 0.8]}),
        "keyframes[0].shape"),
    "formation denser than min_distance": (lambda d: d["safety"].update(min_distance=0.8),
                                           "keyframes[0].shape"),
    "take-off grid denser than min_distance": (lambda d: d["agents"]["start"].update(
        spacing=0.55), "agents.start"),
    "formation out of reach": (lambda d: d["keyframes"][0]["shape"].update(radius=1e6),
                               "keyframes[0].shape"),
    "random start thinner than an agent": (lambda d: d["agents"].update(start={
        "layout": "random", "low": [-1.0, -1.0, 0.0], "high": [1.0, 1.0, 0.15]}),
        "agents.start.high"),
    # Seed 1 happens to draw every agent above the floor; seed 0 does not. Both are refused.
    "random start below the floor (seed 0)": (lambda d: d["agents"].update(start={
        "layout": "random", "low": [-1.5, -1.5, -0.02], "high": [1.5, 1.5, 0.6]}),
        "agents.start.low"),
    "random start below the floor (seed 1)": (lambda d: (d.update(seed=1), d["agents"].update(
        start={"layout": "random", "low": [-1.5, -1.5, -0.02], "high": [1.5, 1.5, 0.6]})),
        "agents.start.low"),
    "points file is a directory": (lambda d: d["keyframes"][0].update(
        shape={"kind": "points-file", "points_file": "."}), "keyframes[0].shape.points_file"),
}


@pytest.mark.parametrize("case", sorted(BAD_SHOWS))
def test_bad_show_input_gives_one_line_naming_the_field(case, tmp_path, capsys):
    change, field = BAD_SHOWS[case]
    document = _show()
    change(document)
    path = tmp_path / "show.toml"
    path.write_text(tomli_w.dumps(document))
    assert_refused(path, field, tmp_path, capsys)


# ---------------------------------------------------------------------------------------------
# Ground


def _landing(ground: bool) -> dict:
    """One agent dives to a floor-level target by t = 0.5 s, then coasts to T = 1 s."""
    return {"dimension": 3,
            "agents": {"count": 1, "radius": 0.1, "max_accel": 50.0,
                       "start": {"layout": "points", "points": [[0.0, 0.0, 2.0]]}},
            "arena": {"ground": ground},
            "horizon": {"duration": 1.0, "steps": 20},
            "costs": {"terminal_shape": 100.0, "terminal_velocity": 0.0, "effort": 0.01,
                      "altitude": 1e4},
            "optimiser": {"method": "adam", "iterations": 1500, "learning_rate": 0.5},
            "keyframes": [{"time": 0.5, "shape": {"kind": "points",
                                                  "points": [[0.0, 0.0, 0.1]]}}]}


@pytest.mark.slow
def test_plan_stays_above_the_floor_with_ground():
    from mascot_mj.plan.optimise import solve

    heights = {}
    for ground in (False, True):
        solution = solve(Problem(resolve(_landing(ground))), progress=False)
        heights[ground] = solution.positions[..., 2].min()
        assert abs(solution.positions[10, 0, 2] - 0.1) < 0.1  # the dive reaches the floor
    assert heights[False] < 0.0  # without a floor the dive carries on below it
    assert heights[True] >= 0.1 * (1 - 0.05)


def test_a_plan_pushed_into_the_floor_makes_counted_contacts():
    document = _show(horizon={"duration": 1.0, "steps": 10, "substeps": 5})
    document["agents"]["start"]["centre"] = [0.0, 0.0, 0.3]
    document["keyframes"] = [{"time": 1.0, "shape": SHOW["keyframes"][1]["shape"]}]
    counts = {}
    for ground in (False, True):
        document["arena"] = {"ground": ground}
        scenario = resolve(document)
        down = np.zeros((10, 6, 3))
        down[..., 2] = -3.0
        result = simulate.replay(scenario, down)
        report = simulate.simulation_report(scenario, result.positions, result)
        counts[ground] = report["ground_contacts"]
        if ground:
            assert report["ground_contact_agents"] == list(range(6))
            assert result.positions[..., 2].min() > 0.1 - 0.05  # stopped by the floor
        else:
            assert result.positions[..., 2].min() < 0.0  # fell through the visual floor
    assert counts == {False: 0, True: 6}
    assert simulate.replay(resolve(document), np.zeros((10, 6, 3))).contacts.ground_agents == {}


# ---------------------------------------------------------------------------------------------
# Safety


def _trajectory(positions: np.ndarray, dt: float) -> baseline.Trajectory:
    velocities = np.gradient(positions, dt, axis=0)
    return baseline.Trajectory(np.arange(len(positions)) * dt, positions, velocities,
                               np.diff(velocities, axis=0) / dt)


def _safe_positions() -> np.ndarray:
    """Three agents 5 m apart drifting slowly up, 101 instants 0.1 s apart."""
    times = np.arange(101) * 0.1
    base = np.array([[0.0, 0.0, 5.0], [5.0, 0.0, 5.0], [0.0, 5.0, 5.0]])
    return base + 0.5 * times[:, None, None] * np.array([0.0, 0.0, 1.0])


#: Limits for three agents 5 m apart (_safe_positions), which fly no formation of the show.
SPREAD_OUT = {"min_distance": 3.0, "max_altitude": 50.0, "allow_dense_formations": True,
              "max_formation_error": 1e3}


def test_a_safe_plan_passes():
    scenario = resolve(_show(safety=SPREAD_OUT))
    results = safety.check(scenario, _trajectory(_safe_positions(), 0.1))
    assert safety.passed(results)
    assert set(results) == {"min_distance", "max_speed_xy", "max_speed_z", "max_accel",
                            "min_altitude", "max_altitude", "keyframes[0].max_formation_error",
                            "keyframes[1].max_formation_error"}


def test_too_fast_and_too_close_plans_are_flagged_with_agents_and_times():
    scenario = resolve(_show(safety=SPREAD_OUT))
    positions = _safe_positions()
    # Agent 2 dashes along x at 20 m/s from t = 4.0 s to 4.5 s; agent 1 climbs at 3 m/s
    # from 7.0 s to 7.5 s.
    positions[41:46, 2, 0] += 2.0 * np.arange(1, 6)
    positions[46:, 2, 0] += 10.0
    positions[71:76, 1, 2] += 0.3 * np.arange(1, 6)
    positions[76:, 1, 2] += 1.5
    # Agents 0 and 1 pass 1 m apart at t = 6.0 s.
    positions[60, 1, 0] = 1.0
    results = safety.check(scenario, _trajectory(positions, 0.1))
    assert results["max_speed_xy"]["agents"] == [2] and not results["max_speed_xy"]["pass"]
    assert 4.0 <= results["max_speed_xy"]["time"] <= 4.6
    np.testing.assert_allclose(results["max_speed_xy"]["worst"], 20.0)
    assert results["max_speed_z"]["agents"] == [1] and not results["max_speed_z"]["pass"]
    assert 7.0 <= results["max_speed_z"]["time"] <= 7.6
    assert results["min_distance"]["agents"] == [0, 1] and not results["min_distance"]["pass"]
    np.testing.assert_allclose([results["min_distance"]["worst"],
                                results["min_distance"]["time"]], [1.0, 6.0])
    assert not results["max_accel"]["pass"]
    report = safety.safety_report(scenario, {"plan": _trajectory(positions, 0.1)},
                                  baseline.straight_line_baseline(scenario),
                                  baseline_profile="smooth")
    assert not report["pass"] and "plan.min_distance" in report["failures"]


def test_baseline_is_the_least_squares_assignment_on_straight_lines():
    scenario = resolve(_show())
    trajectory = baseline.straight_line_baseline(scenario)
    start = scenario.agents.start
    for keyframe in scenario.keyframes:
        reached = trajectory.positions[keyframe.step]
        targets = keyframe.placed_shape.points
        np.testing.assert_allclose(_emd_by_permutation(reached, targets),
                                   _emd_by_permutation(start, targets) * 0 +
                                   ((reached - targets[np.argmin(
                                       ((reached[:, None] - targets) ** 2).sum(-1), axis=1)])
                                    ** 2).sum(1).mean(), atol=1e-12)
        np.testing.assert_allclose(trajectory.velocities[keyframe.step], 0.0, atol=1e-12)
        start = reached
    # The first leg is the summed-squared-distance assignment, on a straight line.
    first = scenario.keyframes[0]
    best = min(itertools.permutations(range(6)), key=lambda order: (
        (scenario.agents.start - first.placed_shape.points[list(order)]) ** 2).sum())
    np.testing.assert_allclose(trajectory.positions[first.step],
                               first.placed_shape.points[list(best)], atol=1e-12)
    leg = trajectory.positions[:first.step + 1] - scenario.agents.start
    direction = leg[-1] / np.linalg.norm(leg[-1], axis=-1, keepdims=True)
    np.testing.assert_allclose(np.cross(leg, direction), 0.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Pipeline: check and export


@pytest.fixture(scope="module")
def show_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("show") / "run"
    scenario = resolve(_show(optimiser={"method": "adam", "iterations": 5}), name="mini-show")
    pipeline.optimise(scenario, out, progress=False)
    pipeline.replay_plan(out)
    return out


def test_check_prints_the_table_and_exits_1_on_a_failed_limit(show_run, capsys):
    status = main(["check", str(show_run)])
    output = capsys.readouterr().out
    report = json.loads((show_run / "report.json").read_text())["safety"]
    assert status == (0 if report["pass"] else 1)
    assert not report["pass"]  # five iterations leave the ring far too fast to fly
    for limit in ("min_distance", "max_speed_xy", "max_speed_z", "max_accel"):
        assert limit in output
    assert "FAIL" in output and "baseline" in output
    assert set(report) >= {"limits", "plan", "simulation", "comparison", "pass"}
    assert {"min_distance", "max_accel", "effort"} <= set(report["comparison"]["baseline"])


def test_check_passes_with_generous_limits(tmp_path, capsys):
    generous = {"min_distance": 0.05, "max_speed_xy": 1e3, "max_speed_z": 1e3,
                "max_accel": 1e3, "max_formation_error": 1e3}
    out = tmp_path / "run"
    scenario = resolve(_show(safety=generous, optimiser={"method": "adam", "iterations": 3}))
    pipeline.optimise(scenario, out, progress=False)
    assert main(["check", str(out)]) == 0
    assert "all limits pass" in capsys.readouterr().out


def test_csv_export_reads_back_as_the_simulated_states(show_run, capsys):
    assert main(["export", str(show_run), "--format", "csv"]) == 0
    table = np.loadtxt(show_run / "trajectories.csv", delimiter=",", skiprows=1)
    header = (show_run / "trajectories.csv").read_text().splitlines()[0]
    assert header == "t,agent,x,y,z,vx,vy,vz"
    sim = np.load(show_run / "sim.npz")
    steps, count, _ = sim["states"].shape
    assert table.shape == (steps * count, 8)
    np.testing.assert_array_equal(table[:, 0], np.repeat(sim["times"], count))
    np.testing.assert_array_equal(table[:, 1], np.tile(np.arange(count), steps))
    np.testing.assert_array_equal(table[:, 2:].reshape(steps, count, 6), sim["states"])


def test_skybrush_export_is_one_parsable_file_per_drone(show_run, capsys):
    out = show_run / "sky"
    assert main(["export", str(show_run), "--format", "skybrush-json", "--source", "plan",
                 "--rate", "10", "--out", str(out)]) == 0
    files = sorted(out.iterdir())
    assert [f.name for f in files] == [f"drone_{k:03d}.json" for k in range(6)]
    plan = np.load(show_run / "plan.npz")
    for agent, path in enumerate(files):
        document = json.loads(path.read_text())
        assert document["version"] == 1
        times = [point[0] for point in document["points"]]
        np.testing.assert_allclose(times, np.arange(21) * 0.1, atol=1e-12)
        # The 10 Hz grid contains every plan instant (dt = 0.2 s): those samples are exact.
        np.testing.assert_allclose([point[1] for point in document["points"]][::2],
                                   plan["states"][:, agent, :3], atol=1e-12)
        assert all(point[2] == [] for point in document["points"])


def test_hermite_resampling_is_exact_on_cubics():
    times = np.linspace(0.0, 2.0, 5)
    positions = (times ** 3 - times)[:, None, None] * np.ones((1, 2, 3))
    velocities = (3 * times ** 2 - 1)[:, None, None] * np.ones((1, 2, 3))
    grid, x, v = export.resample(times, positions, velocities, 7.0)
    np.testing.assert_allclose(grid, np.arange(15) / 7.0)
    np.testing.assert_allclose(x[:, 0, 0], grid ** 3 - grid, atol=1e-12)
    np.testing.assert_allclose(v[:, 1, 2], 3 * grid ** 2 - 1, atol=1e-12)


@pytest.mark.parametrize("duration, rate", [(2.1, 2.0), (2.0, 0.3), (1.0, 0.5)])
def test_resampled_export_ends_on_the_final_state(duration, rate):
    """A rate whose grid misses the last instant (2.1 s at 2 Hz), or a rate below 1 / T, still
    exports the run's final state: a show's last formation is never dropped."""
    times = np.linspace(0.0, duration, 8)
    positions = np.sin(times)[:, None, None] * np.ones((1, 3, 2))
    velocities = np.cos(times)[:, None, None] * np.ones((1, 3, 2))
    grid, x, _ = export.resample(times, positions, velocities, rate)
    assert grid[-1] == times[-1] and np.all(np.diff(grid) > 0)
    np.testing.assert_array_equal(x[-1], positions[-1])
    assert export.sample_count(times, rate) == len(grid)


def test_export_of_a_missing_stage_is_a_one_line_error(tmp_path, capsys):
    out = tmp_path / "run"
    pipeline.optimise(resolve(_show(optimiser={"iterations": 1})), out, progress=False)
    assert main(["export", str(out), "--source", "simulation"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "sim.npz" in error
    assert not (out / "trajectories.csv").exists()


def _spoil_sim(path, change) -> None:
    arrays = dict(np.load(path))
    change(arrays)
    np.savez(path, **arrays)


SIM_DAMAGE = {
    "NaN": (lambda arrays: arrays["states"].__setitem__((3, 1, 0), np.nan), "states holds NaN"),
    "no times": (lambda arrays: arrays.pop("times"), "lacks times"),
    "another plan": (lambda arrays: arrays.update(plan_sha256=np.array("0" * 64)),
                     "another plan"),
    "fewer agents": (lambda arrays: arrays.update(states=arrays["states"][:, :5]), "has shape"),
}


@pytest.mark.parametrize("damage", SIM_DAMAGE, ids=list(SIM_DAMAGE))
def test_check_refuses_a_damaged_simulation_in_one_line(damage, show_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(show_run, run)
    change, problem = SIM_DAMAGE[damage]
    _spoil_sim(run / "sim.npz", change)
    report = (run / "report.json").read_bytes()
    assert main(["check", str(run)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "sim.npz" in error and problem in error, error
    assert f"re-run mascot-mj simulate {run}" in error
    assert (run / "report.json").read_bytes() == report  # no safety section written


def test_formation_index_changes_when_each_formation_is_released():
    from mascot_mj.show.phases import formation_index

    scenario = resolve(_show())
    index = formation_index(scenario.keyframes, scenario.horizon.times)
    # Ring reached at 0.8 s, held to 1.2 s; the sphere from then on.
    assert index.tolist() == [0] * 7 + [1] * 4


def test_keyframe_strip_has_one_3d_panel_per_keyframe():
    from mascot_mj.media import figures

    scenario = resolve(_show())
    positions = baseline.straight_line_baseline(scenario).positions
    figure = figures.keyframe_strip_figure(scenario, positions)
    panels = figure.get_axes()
    assert len(panels) == 2 and all(axes.name == "3d" for axes in panels)
    assert [axes.get_zlabel() for axes in panels] == ["z (m)"] * 2
    assert "t = 0.8 s, hold 0.4 s" in panels[0].get_title()
    miss = float(panels[1].get_title().split("worst miss ")[1].split(" m")[0])
    assert miss < 1e-12  # the baseline lands on the sphere exactly


# ---------------------------------------------------------------------------------------------
# Issue 17: formations denser than the safety distance, formation errors, shapes and start
# layouts refused in one line, bounded inputs


def _dense_show(*, text: bool = True, allow: bool | None = None) -> dict:
    """The 64-drone show of issue 17: safety.min_distance = 1.8 m, "OT" 10 m high (points
    1.24 m apart), a ring of radius 12 m (1.18 m apart), landing on the takeoff grid."""
    formations = [
        {"time": 18.0, "hold": 3.0, "shape": {"kind": "text", "text": "OT", "count": 64,
                                              "height": 10.0, "centre": [0.0, 0.0, 20.0],
                                              "normal": [0.0, -1.0, 0.0]}},
        {"time": 36.0, "hold": 3.0, "shape": {"kind": "ring", "centre": [0.0, 0.0, 20.0],
                                              "radius": 12.0, "count": 64}},
        {"time": 60.0, "shape": {"kind": "grid", "rows": 8, "cols": 8, "spacing": 2.0,
                                 "centre": [0.0, 0.0, 0.25]}}]
    safety = {"min_distance": 1.8, "max_altitude": 40.0}
    if allow is not None:
        safety["allow_dense_formations"] = allow
    return {"dimension": 3,
            "agents": {"count": 64, "radius": 0.25, "max_accel": 6.0,
                       "start": {"layout": "grid", "rows": 8, "cols": 8, "spacing": 2.0,
                                 "centre": [0.0, 0.0, 0.25]}},
            "arena": {"ground": True}, "horizon": {"duration": 60.0, "steps": 300},
            "safety": safety,
            "costs": {"terminal_shape": 1000.0, "terminal_velocity": 10.0, "effort": 0.01,
                      "keyframe_hold": 100.0, "separation": 100.0, "speed_limit": 100.0,
                      "accel_limit": 100.0, "altitude": 1000.0},
            "optimiser": {"method": "lbfgs", "iterations": 300, "initial": "straight-lines"},
            "keyframes": formations if text else formations[1:]}


@pytest.mark.parametrize("text, field, spacing", [(True, "keyframes[0].shape", "1.24 m"),
                                                  (False, "keyframes[0].shape", "1.18 m")])
def test_a_formation_denser_than_min_distance_is_refused_naming_it(text, field, spacing):
    with pytest.raises(ScenarioError) as caught:
        resolve(_dense_show(text=text))
    assert caught.value.field == field
    message = caught.value.problem
    assert f"{spacing} apart" in message and "safety.min_distance = 1.8 m" in message
    assert "safety.allow_dense_formations = true" in message
    assert len(str(caught.value).splitlines()) == 1


def test_allowed_dense_formations_load_with_a_warning_naming_each():
    scenario = resolve(_dense_show(allow=True))
    report = feasibility.formations(scenario)
    for name, keyframe in (("keyframes[0]", 0), ("keyframes[1]", 1)):
        points = scenario.keyframes[keyframe].shape.points
        assert pdist(points).min() < 1.8  # the independent fact the warning states
        assert report[name]["warning"].startswith(f"keyframes[{keyframe}].shape: points ")
        assert "safety.min_distance = 1.8 m" in report[name]["warning"]
    assert report["terminal"]["warning"] is None  # the 2 m landing grid is not dense
    assert resolve(scenario.config).safety.allow_dense_formations  # kept in scenario.toml


def _brute_force_misses(scenario, positions, times) -> list[float]:
    """Worst distance from an agent to its point, over each keyframe's instant and hold, with
    the assignment of least summed squared distance at the keyframe (all permutations)."""
    misses = []
    for keyframe in scenario.keyframes:
        first = int(np.argmin(np.abs(times - keyframe.time)))
        last = int(np.argmin(np.abs(times - keyframe.time - keyframe.hold)))
        targets = keyframe.placed_shape.points
        best = min(itertools.permutations(range(len(targets))), key=lambda order: (
            (positions[first] - targets[list(order)]) ** 2).sum())
        misses.append(max(np.linalg.norm(positions[t] - targets[list(best)], axis=1).max()
                          for t in range(first, last + 1)))
    return misses


def test_formation_errors_match_a_brute_force_assignment_and_can_fail():
    scenario = resolve(_show())
    flown = baseline.straight_line_baseline(scenario)
    positions = flown.positions + np.random.default_rng(5).normal(
        scale=0.05, size=flown.positions.shape)
    positions[5, 3] += [0.2, 0.0, 0.0]  # inside the ring's hold (0.8 s to 1.2 s), not at 0.8 s
    run = baseline.Trajectory(flown.times, positions, flown.velocities, flown.accelerations)
    expected = _brute_force_misses(scenario, positions, flown.times)
    errors = safety.formation_errors(scenario, run)
    assert [error["keyframe"] for error in errors] == ["keyframes[0]", "keyframes[1]"]
    np.testing.assert_allclose([error["worst"] for error in errors], expected, rtol=1e-12)
    assert errors[0]["agent"] == 3 and errors[0]["at"] == pytest.approx(1.0)
    between = (expected[0] + expected[1]) / 2
    limits = {**SHOW["safety"], "max_formation_error": between}
    results = safety.check(resolve(_show(safety=limits)), run)
    first, second = (results[f"keyframes[{k}].max_formation_error"] for k in (0, 1))
    assert (first["pass"], second["pass"]) == (expected[0] <= between, expected[1] <= between)
    assert {first["pass"], second["pass"]} == {True, False}
    assert first["limit"] == between


def test_the_default_formation_error_limit_is_half_the_minimum_distance():
    assert resolve(_show()).safety.max_formation_error == SHOW["safety"]["min_distance"] / 2


def test_check_prints_each_keyframes_worst_miss(show_run, capsys):
    main(["check", str(show_run)])
    output = capsys.readouterr().out
    report = json.loads((show_run / "report.json").read_text())["safety"]
    scenario, plan = pipeline.load_run(show_run)
    flown = safety.from_states(plan["times"], plan["states"], scenario.horizon.dt)
    expected = _brute_force_misses(scenario, flown.positions, flown.times)
    for k, miss in enumerate(expected):
        entry = report["plan"][f"keyframes[{k}].max_formation_error"]
        assert entry["worst"] == pytest.approx(miss, rel=1e-9)
        row = next(line for line in output.splitlines()
                   if line.startswith("plan") and f"keyframes[{k}].max_formation_error" in line)
        assert f"{miss:.4g}" in row and ("pass" if entry["pass"] else "FAIL") in row
        if not entry["pass"]:
            assert f"plan.keyframes[{k}].max_formation_error" in report["failures"]
    assert report["limits"]["max_formation_error"] == scenario.safety.max_formation_error


@pytest.mark.slow
def test_the_issue_show_plan_misses_its_dense_formations_and_check_fails(tmp_path, capsys):
    out = tmp_path / "run"
    document = _dense_show(allow=True)
    document["optimiser"]["iterations"] = 60
    pipeline.optimise(resolve(document), out, progress=False)
    assert main(["check", str(out)]) == 1
    output = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())["safety"]
    for k in (0, 1):  # a ring 1.18 m apart cannot be flown 1.8 m apart without missing it
        assert not report["plan"][f"keyframes[{k}].max_formation_error"]["pass"]
        assert f"plan.keyframes[{k}].max_formation_error" in output


def test_a_formation_out_of_reach_warns_without_safety_limits(make_scenario):
    scenario = make_scenario({"terminal": {"shape": {"kind": "ring", "centre": [1e6, 0.0],
                                                     "radius": 0.4, "count": 4}}})
    warning = feasibility.formations(scenario)["terminal"]["warning"]
    assert warning.startswith("terminal.shape: unreachable formation: point ")
    # max_accel 50 m/s^2, T = 1 s, dt = 0.1 s: at most 50 * 1 * 1.1 / 2 m along any axis.
    assert "27.5 m by t = 1 s" in warning


def test_text_dollars_are_drawn_literally_not_as_mathtext():
    def contours(text):
        return len(shapes.glyph_outline(text).to_polygons(closed_only=True))
    # Two dollar signs and an x, not mathtext's italic x alone.
    assert contours("$x$") == 2 * contours("$") + contours("x")
    resolve(_show(keyframes=[SHOW["keyframes"][0], {"time": 2.0, "shape": {
        "kind": "text", "text": "$\\frac$", "count": 6, "height": 2.0, "centre": [0, 0, 1.0]}}],
        safety={**SHOW["safety"], "max_altitude": 3.0}))


def _points_file_show(tmp_path, content: str | None) -> Path:
    if content is not None:
        (tmp_path / "points.csv").write_text(content)
    document = _show()
    document["keyframes"][0]["shape"] = {"kind": "points-file", "points_file": "points.csv"}
    path = tmp_path / "show.toml"
    path.write_text(tomli_w.dumps(document))
    return path


@pytest.mark.filterwarnings("error")  # numpy's "input contained no data" must not escape
@pytest.mark.parametrize("content", ["", "# x, y, z\n\n# nothing else\n"])
def test_an_empty_points_file_is_one_line(content, tmp_path, capsys):
    assert_refused(_points_file_show(tmp_path, content), "keyframes[0].shape.points_file",
                   tmp_path, capsys)


def test_an_unreadable_points_file_is_one_line(tmp_path, capsys, monkeypatch):
    # Tests may run as root, whom mode 000 does not stop: the read itself is made to fail.
    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(np, "loadtxt", denied)
    path = _points_file_show(tmp_path, "0,0,1\n")
    assert_refused(path, "keyframes[0].shape.points_file", tmp_path, capsys)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root reads files of mode 000")
def test_a_points_file_of_mode_000_is_one_line(tmp_path, capsys):
    path = _points_file_show(tmp_path, "0,0,1\n")
    (tmp_path / "points.csv").chmod(0)
    assert_refused(path, "keyframes[0].shape.points_file", tmp_path, capsys)
    (tmp_path / "points.csv").chmod(0o644)


def test_a_points_file_beyond_the_point_limit_is_refused_unread(tmp_path, capsys):
    rows = np.random.default_rng(0).uniform(0.2, 0.9, size=(load.MAX_POINTS + 1, 3))
    path = _points_file_show(tmp_path, None)
    np.savetxt(tmp_path / "points.csv", rows, delimiter=",", fmt="%.6f")
    assert_refused(path, "keyframes[0].shape.points_file", tmp_path, capsys)


def test_shapes_declaring_too_many_points_are_refused_before_building(monkeypatch):
    monkeypatch.setattr(load, "MAX_POINTS", 10)
    ring = {"kind": "ring", "centre": [0.0, 0.0, 0.8], "radius": 0.7, "count": 11}
    with pytest.raises(ScenarioError) as caught:
        resolve(_show(keyframes=[{"time": 0.8, "shape": ring}, SHOW["keyframes"][1]]))
    assert caught.value.field == "keyframes[0].shape.count"
    # Six points each, twelve in all: the second keyframe brings the show beyond ten.
    with pytest.raises(ScenarioError) as caught:
        resolve(_show())
    assert caught.value.field == "keyframes[1].shape" and "12" in caught.value.problem


def test_text_beyond_its_point_limit_is_refused(monkeypatch):
    monkeypatch.setattr(shapes, "TEXT_MAX_POINTS", 5)
    text = {"kind": "text", "text": "MASCOT", "count": 6, "height": 2.0, "centre": [0, 0, 1.0]}
    with pytest.raises(ScenarioError) as caught:
        resolve(_show(keyframes=[SHOW["keyframes"][0], {"time": 2.0, "shape": text}],
                      safety={**SHOW["safety"], "max_altitude": 3.0}))
    assert caught.value.field == "keyframes[1].shape.count"


def test_the_memory_estimate_counts_the_largest_keyframe(monkeypatch):
    def show(points: int) -> dict:
        frames = [{"time": 0.5, "shape": {"kind": "ring", "radius": 2000.0, "count": points}},
                  {"time": 1.0, "shape": {"kind": "ring", "radius": 100.0, "count": 2000}}]
        # 2000 agents: the keyframes' (N, M) matrices then outweigh the interpreter's allowance.
        return {**{k: v for k, v in copy.deepcopy(BASE).items() if k != "terminal"},
                "agents": {"count": 2000, "start": {"layout": "grid", "rows": 40, "cols": 50}},
                "keyframes": frames}
    estimates = []
    peak = memory.peak_bytes
    monkeypatch.setattr(memory, "peak_bytes", lambda size: estimates.append(peak(size))
                        or estimates[-1])
    resolve(show(4))
    small = estimates[-1]
    resolve(show(50_000))
    # At least one (N, M) float64 matrix more for the first keyframe's 50 000 points.
    assert estimates[-1]["terminal"] - small["terminal"] >= 2000 * 49_996 * 8
    monkeypatch.setattr(memory, "available_bytes", lambda device="cpu": small["total"] + 1000)
    with pytest.raises(ScenarioError, match="needs about") as caught:
        resolve(show(50_000))
    assert caught.value.field == "keyframes"


def test_the_keyframe_strip_draws_a_bounded_number_of_panels():
    from mascot_mj.media import figures

    frames = [{"time": 0.05 * (k + 1), "shape": {"kind": "ring", "centre": [0.1 * k, 0.0],
                                                  "radius": 0.4, "count": 4}}
              for k in range(3 * figures.KEYFRAME_PANELS)]
    scenario = resolve({**{k: v for k, v in copy.deepcopy(BASE).items() if k != "terminal"},
                        "horizon": {"duration": 0.05 * len(frames), "steps": len(frames)},
                        "keyframes": frames})
    positions = baseline.straight_line_baseline(scenario).positions
    figure = figures.keyframe_strip_figure(scenario, positions, title="many")
    panels = figure.get_axes()
    assert len(panels) == figures.KEYFRAME_PANELS
    assert panels[0].get_title().startswith("t = 0.05 s")
    assert panels[-1].get_title().startswith(f"t = {frames[-1]['time']:g} s")
    assert f"{figures.KEYFRAME_PANELS} of {len(frames)} keyframes" in figure.get_suptitle()


def test_formation_warnings_are_capped_and_the_rest_counted(capsys):
    """A show of thousands of crowded keyframes prints a bounded warning, not thousands of lines."""
    from mascot_mj import cli
    feasibility = {f"keyframes[{k}]": {"status": "overlap", "warning": f"keyframe {k} overlaps"}
                   for k in range(cli.MAX_FEASIBILITY_WARNINGS + 5)}
    feasibility["terminal"] = {"status": "clear"}
    cli._warn_feasibility({"feasibility": feasibility})
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[:2] == ["mascot-mj: warning: keyframe 0 overlaps",
                         "mascot-mj: warning: keyframe 1 overlaps"]
    assert len(lines) == cli.MAX_FEASIBILITY_WARNINGS + 1
    assert lines[-1] == "mascot-mj: warning: 5 more formation warnings in report.json " \
                        "(plan.feasibility)"


def test_a_take_off_grid_denser_than_min_distance_loads_only_when_allowed():
    """The start is the show's first formation: agents 0.55 m apart break min_distance = 0.6 m
    before anything moves, so the loader names the start and the limit, unless allowed."""
    document = _show()
    document["agents"]["start"]["spacing"] = 0.55
    with pytest.raises(ScenarioError) as error:
        resolve(document)
    assert error.value.field == "agents.start"
    assert "0.55 m apart" in str(error.value) and "safety.min_distance = 0.6 m" in str(error.value)
    document["safety"]["allow_dense_formations"] = True
    scenario = resolve(document)
    start = scenario.agents.start
    gaps = np.linalg.norm(start[:, None] - start[None], axis=-1)[np.triu_indices(len(start), 1)]
    assert gaps.min() == pytest.approx(0.55)


def test_a_keyframe_at_the_end_of_a_receding_horizon_is_costed_at_that_state():
    """The ring keyframe (step 4) ends a 4-step receding horizon followed by a 6-step fixed
    tail: it is matched at the horizon's last state, the sphere (the last keyframe) at T.
    Reference: ``ot.emd2`` of each state to its shape."""
    scenario = resolve(_show())
    rng = np.random.default_rng(7)
    controls = rng.normal(scale=0.5, size=(10, 6, 3))
    problem = RecedingProblem(scenario, tail=controls[4:], positions=scenario.agents.start,
                              velocities=np.zeros((6, 3)), steps=4)
    head = problem.tensor(controls[:4])
    _, terms, _ = problem.evaluate(head)
    positions, velocities = problem.rollout(head)
    final, _ = problem.final_state(positions[-1], velocities[-1])

    def emd(state, keyframe):
        points = keyframe.shape.points
        return ot.emd2(np.full(6, 1 / 6), keyframe.shape.weights,
                       ot.dist(state.numpy(), points))

    ring, sphere = scenario.keyframes
    expected = scenario.costs.terminal_shape * (emd(positions[4], ring) + emd(final, sphere))
    assert terms["terminal_shape"].item() == pytest.approx(expected, rel=1e-10)
