"""The tracking loop and its disturbances, against the undisturbed plan and the open-loop run.

References: the undisturbed plan's own terminal EMD (its replay is contact-free, so it is what
the physics can reach), the disturbed open-loop run (same physics, no loop), closed-form
double-integrator velocities for the disturbances, and a cold solve of the same remaining
problem for the warm start.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
import tomli_w
from conftest import BASE, merged

from mascot_mj import metrics
from mascot_mj.cli import main
from mascot_mj.errors import ScenarioError
from mascot_mj.physics import track as track_module
from mascot_mj.physics.disturbances import Disturbances
from mascot_mj.physics.sensing import fit_obstacle
from mascot_mj.physics.simulate import Simulator, replay
from mascot_mj.physics.track import (
    TrackResult,
    latency_steps,
    planning_scenario,
    predict_state,
    track,
    track_arrays,
    tracking_report,
)
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import Solution, solve
from mascot_mj.plan.receding import RecedingProblem
from mascot_mj.scenario import Scenario, load_scenario, resolve
from mascot_mj.scenario.schema import schema_rows

#: The shipped disturbed scenarios; the slow tier runs the two dearer ones (a plan and three
#: tracked runs each).
DISTURBED = (pytest.param("split-push", marks=pytest.mark.slow), "flying-v-wind",
             pytest.param("pincer-hidden-obstacle", marks=pytest.mark.slow), "circle-heavy")

#: Agreement of an undisturbed tracked run with the replay: the plan and MuJoCo agree to
#: rounding, so the feedback only ever sees rounding errors.
STATE_TOLERANCE = 1e-9


def undisturbed(scenario: Scenario) -> Scenario:
    """``scenario`` without its disturbances and unmodelled obstacles."""
    config = {key: value for key, value in scenario.config.items() if key != "disturbances"}
    obstacles = [o for o in config.pop("obstacles", []) if o["modelled"]]
    if obstacles:
        config["obstacles"] = obstacles
    return resolve(config, name=scenario.name)


@dataclass(frozen=True)
class Runs:
    """A disturbed scenario's plan and its three disturbed runs."""

    scenario: Scenario
    plan: Solution
    open_loop: TrackResult
    tracked: TrackResult
    receding: TrackResult

    @property
    def plan_emd(self) -> float:
        return metrics.terminal_shape_emd(self.scenario, self.plan.positions[-1])


def run_plan(scenario: Scenario, plan: Solution, mode: str | None = None) -> TrackResult:
    return track(scenario, plan.controls, plan.positions, plan.velocities, mode=mode,
                 progress=False)


@functools.cache
def disturbed_runs(name: str) -> Runs:
    """Solved once per test session: the plan is the expensive part."""
    scenario = load_scenario(name)
    plan = solve(Problem(scenario), progress=False)
    assert plan.converged, plan.stop_reason
    return Runs(scenario, plan, open_loop=run_plan(scenario, plan, "open-loop"),
                tracked=run_plan(scenario, plan), receding=run_plan(scenario, plan, "receding"))


@pytest.fixture(params=DISTURBED)
def runs(request) -> Runs:
    return disturbed_runs(request.param)


def fractions(scenario: Scenario, positions: np.ndarray) -> list[float]:
    return metrics.split_fractions(positions[-1], scenario.terminal.placed_shape)


def test_scenarios_are_disturbed_and_plan_without_the_disturbances(runs):
    scenario = runs.scenario
    assert scenario.disturbances or len(scenario.modelled_obstacles) < len(scenario.obstacles)
    # The optimiser never sees a disturbance: the plan is that of the undisturbed scenario.
    problem, clean = Problem(scenario), Problem(undisturbed(scenario))
    controls = problem.tensor(runs.plan.controls)
    assert problem.evaluate(controls)[0].item() == clean.evaluate(controls)[0].item()


def test_undisturbed_plan_is_feasible_and_tracking_it_is_the_replay(runs):
    scenario = undisturbed(runs.scenario)
    plan = runs.plan
    reference = replay(scenario, plan.controls)
    # Physically feasible: no contact, and MuJoCo reaches the plan's own terminal EMD.
    assert not reference.contacts.agent_pairs and not reference.contacts.obstacle_pairs
    assert np.abs(reference.positions - plan.positions).max() <= STATE_TOLERANCE

    tracked = run_plan(scenario, plan)
    assert tracked.resolves == ()
    assert tracked.deviations.max() <= STATE_TOLERANCE
    np.testing.assert_allclose(tracked.positions, reference.positions, rtol=0,
                               atol=STATE_TOLERANCE)
    np.testing.assert_allclose(tracked.velocities, reference.velocities, rtol=0,
                               atol=STATE_TOLERANCE)
    np.testing.assert_allclose(tracked.controls, plan.controls, rtol=0, atol=STATE_TOLERANCE)
    # Without feedback the loop applies the plan as it is: exactly the replay.
    open_loop = run_plan(scenario, plan, "open-loop")
    assert np.array_equal(open_loop.positions, reference.positions)
    assert np.array_equal(open_loop.velocities, reference.velocities)
    assert open_loop.contacts == reference.contacts


def test_disturbance_breaks_open_loop_and_tracking_recovers_the_plan(runs):
    scenario, plan_emd = runs.scenario, runs.plan_emd
    open_loop = metrics.terminal_shape_emd(scenario, runs.open_loop.positions[-1])
    tracked = metrics.terminal_shape_emd(scenario, runs.tracked.positions[-1])
    assert open_loop >= 10 * plan_emd
    assert tracked <= 2 * plan_emd
    assert runs.tracked.contacts.agent_pairs == {}
    shape = scenario.terminal.shape
    if len(shape.points) < scenario.agents.count:
        # A split: each point must hold exactly its proportion of the agents.
        assert fractions(scenario, runs.plan.positions) == shape.weights.tolist()
        assert fractions(scenario, runs.tracked.positions) == shape.weights.tolist()


def test_receding_horizon_is_no_worse_than_open_loop(runs):
    scenario = runs.scenario
    options = scenario.tracking
    # Discoveries of hidden obstacles trigger re-solves of their own, out of schedule.
    reasons = [r.reason for r in runs.receding.resolves]
    scheduled = runs.receding.resolve_steps[np.array(reasons) == "schedule"]
    assert len(scheduled) == min(options.max_resolves - reasons.count("discovery"),
                                 (scenario.horizon.steps - 1) // options.every)
    assert np.all(scheduled % options.every == 0)
    assert (metrics.terminal_shape_emd(scenario, runs.receding.positions[-1])
            <= metrics.terminal_shape_emd(scenario, runs.open_loop.positions[-1]))


def test_divergence_resolves_respect_threshold_interval_and_cap(runs):
    tracked, options = runs.tracked, runs.scenario.tracking
    steps = tracked.resolve_steps
    assert len(steps) <= options.max_resolves
    diverged = np.array([r.reason == "divergence" for r in tracked.resolves], dtype=bool)
    assert np.all(np.diff(steps[diverged]) >= options.min_interval)
    assert np.all(tracked.deviations[steps[diverged]] > options.threshold)
    # Each re-solve starts from the simulated state it saw.
    for event in tracked.resolves:
        np.testing.assert_array_equal(event.positions[0], tracked.positions[event.step])
        np.testing.assert_array_equal(event.velocities[0], tracked.velocities[event.step])


@pytest.mark.slow
def test_split_push_keeps_ten_up_and_fifteen_down():
    runs = disturbed_runs("split-push")
    scenario, tracked, open_loop = runs.scenario, runs.tracked, runs.open_loop
    assert tracked.resolves
    assert fractions(scenario, tracked.positions) == [0.4, 0.6]
    # The push alone moves agents to the other point: the split is the loop's doing.
    assert fractions(scenario, open_loop.positions) != [0.4, 0.6]


@pytest.mark.slow
def test_resolves_keep_the_split_that_feedback_alone_loses():
    # A late push four times the actuator force: feedback drags every agent back to its own
    # planned point and one does not make it; a re-solve re-assigns the roles from where the
    # agents are, and the EMD plan keeps exactly 10 up and 15 down.
    runs = disturbed_runs("split-push")
    push = {**runs.scenario.config["disturbances"][0], "force": [0.0, 40.0], "start": 1.0}
    scenario = load_scenario("split-push", overrides={"disturbances": [push]})
    feedback_only = load_scenario("split-push", overrides={"disturbances": [push],
                                                            "tracking.max_resolves": 0})
    tracked = run_plan(scenario, runs.plan)
    assert tracked.resolves
    assert fractions(scenario, tracked.positions) == [0.4, 0.6]
    assert fractions(scenario, run_plan(feedback_only, runs.plan).positions) != [0.4, 0.6]


class _Started(Exception):
    """Raised in place of a re-solve, once its problem and warm start have been seen."""


def test_a_resolve_starts_from_the_plan_in_force_and_ends_as_good_as_a_cold_solve(monkeypatch):
    """The first re-solve is warm-started from the rest of the plan, which from the state it sees
    costs a fraction of a cold start from rest, and it ends as good as a cold solve. (Not that it
    takes fewer iterations: how many either takes is the optimiser's path, not behaviour.)"""
    runs = disturbed_runs("split-push")
    scenario, first = runs.scenario, runs.tracked.resolves[0]
    seen = []

    def started(problem, *, initial_controls, **_):
        seen.append((problem, initial_controls))
        raise _Started
    monkeypatch.setattr(track_module, "solve", started)
    with pytest.raises(_Started):
        run_plan(scenario, runs.plan)
    monkeypatch.undo()
    (problem, warm), = seen
    np.testing.assert_array_equal(problem.x0.numpy(), first.positions[0])
    np.testing.assert_array_equal(warm, runs.plan.controls[first.step:])

    remaining = Problem(scenario, positions=first.positions[0], velocities=first.velocities[0],
                        steps=scenario.horizon.steps - first.step)
    start_cost = remaining.evaluate(remaining.tensor(warm))[0].item()
    rest_cost = remaining.evaluate(remaining.tensor(np.zeros_like(warm)))[0].item()
    assert start_cost < 0.25 * rest_cost  # 0.13 here
    cold = solve(remaining, progress=False)
    assert first.converged and cold.converged
    # Same problem, every cost term included: the warm re-solve is as good as the cold one.
    warm_cost = remaining.evaluate(remaining.tensor(first.controls))[0].item()
    assert warm_cost <= cold.costs["total"] * (1 + 1e-4)


@pytest.mark.slow
def test_unmodelled_obstacle_is_left_behind():
    runs = disturbed_runs("pincer-hidden-obstacle")
    scenario, tracked = runs.scenario, runs.tracked
    hidden = tuple(o for o in scenario.obstacles if not o.modelled)
    index = scenario.obstacles.index(hidden[0])
    radius = scenario.agents.radius
    # The plan runs straight through it; open loop the agents hit it and miss the ring.
    assert metrics.obstacle_clearance(runs.plan.positions, hidden, radius) < 0
    assert any(k == index for _, k in runs.open_loop.contacts.obstacle_pairs)
    assert metrics.terminal_shape_emd(scenario, runs.open_loop.positions[-1]) >= 10 * runs.plan_emd

    assert tracked.resolves
    assert metrics.obstacle_clearance(tracked.positions[-1:], hidden, radius) > 0
    # MuJoCo's contacts are soft: an agent pressed on the disc at full thrust overlaps it by a
    # centimetre or two, but no agent's centre ever crossed its surface.
    assert metrics.obstacle_clearance(tracked.positions, hidden, radius) > -radius
    assert metrics.terminal_shape_emd(scenario, tracked.positions[-1]) <= 2 * runs.plan_emd


def test_report_and_arrays(runs):
    scenario, result = runs.scenario, runs.receding
    open_loop = metrics.terminal_shape_emd(scenario, runs.open_loop.positions[-1])
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=open_loop)
    assert json.loads(json.dumps(report, allow_nan=False)) == report
    count = len(result.resolves)
    assert report["resolves"] == count == len(report["solve_seconds"]["per_resolve"])
    assert report["solve_seconds"]["total"] == pytest.approx(result.resolve_seconds.sum())
    assert report["open_loop_terminal_shape_emd"] == open_loop
    assert report["terminal_shape_emd"] == metrics.terminal_shape_emd(scenario,
                                                                      result.positions[-1])
    assert report["max_deviation"] == result.deviations.max()
    in_force = np.array(report["resolve_in_force_seconds"])
    assert in_force.sum() == pytest.approx(scenario.horizon.duration - result.resolve_times[0])
    assert report["max_resolve_seconds_per_simulated_second"] == pytest.approx(
        (result.resolve_seconds / in_force).max())
    for key in ("agent_contacts", "obstacle_contacts", "split_fractions", "min_separation"):
        assert key in report

    arrays = track_arrays(result)
    steps, n, d = result.controls.shape
    assert arrays["states"].shape == (steps + 1, n, 2 * d)
    assert arrays["resolve_plan_states"].shape == (count, steps + 1, n, 2 * d)
    for k, step in enumerate(arrays["resolve_steps"]):
        assert np.isnan(arrays["resolve_plan_states"][k, :step]).all()
        np.testing.assert_array_equal(arrays["resolve_plan_states"][k, step:, :, :d],
                                      result.resolves[k].positions)
        np.testing.assert_array_equal(arrays["resolve_plan_controls"][k, step:],
                                      result.resolves[k].controls)
    np.testing.assert_array_equal(arrays["resolve_times"], arrays["resolve_steps"] * result.dt)


def test_tracking_without_resolves_reports_zero_solve_time(make_scenario):
    scenario = make_scenario({"tracking": {"max_resolves": 0}})
    plan = solve(Problem(scenario), iterations=5, progress=False)
    result = run_plan(scenario, plan, "receding")
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=1.0)
    assert report["resolves"] == 0 and report["solve_seconds"]["total"] == 0.0
    assert report["max_resolve_seconds_per_simulated_second"] == 0.0
    assert track_arrays(result)["resolve_plan_states"].shape == (0, 11, 4, 4)


# ---------------------------------------------------------------------------------------------
# Disturbances


ONE_AGENT = {
    "agents": {"count": 1, "mass": 0.5, "max_accel": 50.0,
               "start": {"layout": "points", "points": [[0.0, 0.0]]}},
    "horizon": {"duration": 1.0, "steps": 10, "substeps": 3},
    "terminal": {"shape": {"kind": "points", "points": [[1.0, 0.0]]}},
}


def test_disturbances_reach_the_physics_exactly(make_scenario):
    scenario = make_scenario({**ONE_AGENT, "disturbances": [
        {"kind": "push", "force": [2.0, -1.0], "start": 0.13, "duration": 0.21},
        {"kind": "wind", "force": [0.0, 0.4]},
        {"kind": "mass", "factor": 2.0},
        {"kind": "mass", "factor": 1.5},
        {"kind": "actuator_noise", "std": 0.3},
    ]})
    disturbances = Disturbances.of(scenario)
    dt = scenario.horizon.dt
    assert disturbances.mass_scale.tolist() == [3.0]
    # The push's impulse is exact although it starts and ends inside control steps.
    impulse = (disturbances.forces - [0.0, 0.4]).sum(axis=0) * dt
    np.testing.assert_allclose(impulse, [[0.42, -0.21]], rtol=1e-12)
    assert np.all(disturbances.forces[:1] == [0.0, 0.4])
    assert np.all(disturbances.forces[4:] == [0.0, 0.4])

    controls = np.random.default_rng(3).uniform(-1.0, 1.0, (10, 1, 2))
    positions = np.zeros((11, 1, 2))
    result = track(scenario, controls, positions, positions, mode="open-loop", progress=False)
    # Motors apply the nominal force: accelerations are divided by the true mass scale.
    accelerations = (controls + disturbances.noise + disturbances.forces / 0.5) / 3.0
    np.testing.assert_allclose(result.velocities[1:], dt * np.cumsum(accelerations, axis=0),
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(result.controls, controls)


def test_noise_is_seeded_and_only_on_the_listed_agents(make_scenario):
    noisy = {"disturbances": [{"kind": "actuator_noise", "std": 0.5, "agents": [1, 3]}],
             "horizon": {"steps": 400}}
    first, again = make_scenario(noisy), make_scenario(noisy)
    other = make_scenario({**noisy, "seed": 1})
    noise = Disturbances.of(first).noise
    assert np.array_equal(noise, Disturbances.of(again).noise)
    assert not np.array_equal(noise, Disturbances.of(other).noise)
    assert np.all(noise[:, [0, 2]] == 0)
    assert noise[:, [1, 3]].std() == pytest.approx(0.5, rel=0.05)


def test_default_gains_are_critically_damped_and_bounded(make_scenario):
    options = make_scenario().tracking
    omega = np.sqrt(options.position_gain)
    assert options.velocity_gain == pytest.approx(2 * omega)
    dt, bound = make_scenario().horizon.dt, 50.0
    assert omega * dt <= 0.25 + 1e-12
    assert options.position_gain * options.threshold <= bound / 2 + 1e-9
    explicit = make_scenario({"tracking": {"position_gain": 4.0, "velocity_gain": 1.0}}).tracking
    assert (explicit.position_gain, explicit.velocity_gain) == (4.0, 1.0)


# ---------------------------------------------------------------------------------------------
# Schema


BAD_DISTURBANCES = {
    "unknown kind": ({"disturbances": [{"kind": "gust"}]}, "disturbances[0].kind"),
    "not a list": ({"disturbances": {"kind": "wind", "force": [1.0, 0.0]}}, "disturbances"),
    "missing duration": ({"disturbances": [{"kind": "push", "force": [1.0, 0.0],
                                            "start": 0.1}]}, "disturbances[0].duration"),
    "wrong dimension": ({"disturbances": [{"kind": "wind", "force": [1.0, 0.0, 0.0]}]},
                        "disturbances[0].force"),
    "no such agent": ({"disturbances": [{"kind": "wind", "force": [1.0, 0.0],
                                         "agents": [0, 4]}]}, "disturbances[0].agents[1]"),
    "agent twice": ({"disturbances": [{"kind": "mass", "factor": 2.0, "agents": [1, 1]}]},
                    "disturbances[0].agents[1]"),
    "negative agent": ({"disturbances": [{"kind": "mass", "factor": 2.0, "agents": [-1]}]},
                       "disturbances[0].agents[0]"),
    "zero mass": ({"disturbances": [{"kind": "mass", "factor": 0.0}]},
                  "disturbances[0].factor"),
    "push after the end": ({"disturbances": [{"kind": "wind", "force": [1.0, 0.0]},
                                             {"kind": "push", "force": [1.0, 0.0], "start": 1.0,
                                              "duration": 0.1}]}, "disturbances[1].start"),
    "unknown field": ({"disturbances": [{"kind": "mass", "factor": 2.0, "force": [1.0, 0.0]}]},
                      "disturbances[0].force"),
    "bad mode": ({"tracking": {"mode": "closed"}}, "tracking.mode"),
    "zero threshold": ({"tracking": {"threshold": 0.0}}, "tracking.threshold"),
    "negative gain": ({"tracking": {"position_gain": -1.0}}, "tracking.position_gain"),
    "unknown tracking": ({"tracking": {"gain": 1.0}}, "tracking.gain"),
}


@pytest.mark.parametrize("case", sorted(BAD_DISTURBANCES))
def test_bad_disturbance_and_tracking_fields_are_named(make_scenario, case):
    changes, field = BAD_DISTURBANCES[case]
    with pytest.raises(ScenarioError) as error:
        make_scenario(changes)
    assert error.value.field == field
    assert len(str(error.value).splitlines()) == 1


def test_disturbances_and_tracking_round_trip(tmp_path, make_scenario):
    scenario = make_scenario({
        "disturbances": [{"kind": "push", "force": [1.0, 0.0], "start": 0.2, "duration": 0.1,
                          "agents": [2]},
                         {"kind": "actuator_noise", "std": 0.1}],
        "tracking": {"mode": "receding", "every": 3}})
    path = tmp_path / "resolved.toml"
    path.write_text(tomli_w.dumps(scenario.config))
    again = load_scenario(path)
    assert again.config == scenario.config
    assert again.tracking == scenario.tracking
    first, second = Disturbances.of(scenario), Disturbances.of(again)
    assert np.array_equal(first.forces, second.forces)
    assert np.array_equal(first.noise, second.noise)


def test_schema_documents_disturbances_and_tracking():
    rows = {row[0]: row for row in schema_rows()}
    assert rows["[[disturbances]].kind"][4] == "one of push, wind, mass, actuator_noise, gusts"
    for field in ("[[disturbances]].agents", "[[disturbances]].[push] force",
                  "[[disturbances]].[push] start", "[[disturbances]].[mass] factor",
                  "[[disturbances]].[actuator_noise] std", "tracking.threshold",
                  "tracking.every", "tracking.max_resolves", "tracking.min_interval",
                  "[[disturbances]].[gusts] count", "[[disturbances]].[gusts] strength",
                  "tracking.latency", "tracking.solve_budget", "tracking.horizon",
                  "tracking.sense_obstacles", "tracking.sensing_range"):
        assert field in rows, field
    assert rows["[[disturbances]].[push] force"][2] == "N"
    assert "omega" in rows["tracking.position_gain"][3]
    assert "[[obstacles]].modelled" in rows


def test_bad_mode_names_the_argument(make_scenario):
    scenario = make_scenario()
    zeros = np.zeros((11, 4, 2))
    with pytest.raises(ValueError, match="mode"):
        track(scenario, zeros[:10], zeros, zeros, mode="closed", progress=False)
    with pytest.raises(ValueError, match="plan_positions"):
        track(scenario, zeros[:10], zeros[:5], zeros, progress=False)


# ---------------------------------------------------------------------------------------------
# Real time: latency, prediction, budget, receding horizon


def reference_loop(scenario: Scenario, plan: Solution) -> tuple[np.ndarray, list[int]]:
    """The loop before latency and sensing existed, written out: the simulation waits for each
    divergence re-solve, which plans from the measured state over all that remains."""
    options, steps = scenario.tracking, scenario.horizon.steps
    controls, plan_x, plan_v = (plan.controls.copy(), plan.positions.copy(),
                                plan.velocities.copy())
    disturbances = Disturbances.of(scenario)
    simulator = Simulator(scenario, model=disturbances.model(scenario))
    positions, starts = [simulator.positions.copy()], []
    for step in range(steps):
        x, v = simulator.positions.copy(), simulator.velocities.copy()
        deviation = np.linalg.norm(x - plan_x[step], axis=-1).max()
        last = starts[-1] if starts else -options.min_interval
        if (0 < step and len(starts) < options.max_resolves and deviation > options.threshold
                and step - last >= options.min_interval):
            problem = Problem(scenario, positions=x, velocities=v, steps=steps - step)
            new = solve(problem, initial_controls=controls[step:],
                        iterations=options.iterations, progress=False)
            controls[step:], plan_x[step:], plan_v[step:] = (new.controls, new.positions,
                                                             new.velocities)
            starts.append(step)
        command = (controls[step] + options.position_gain * (plan_x[step] - x)
                   + options.velocity_gain * (plan_v[step] - v))
        simulator.step(np.clip(command, -scenario.agents.max_accel, scenario.agents.max_accel)
                       + disturbances.noise[step], forces=disturbances.forces[step])
        positions.append(simulator.positions.copy())
    return np.array(positions), starts


@pytest.mark.slow
@pytest.mark.parametrize("name", ["split-push", "pincer-hidden-obstacle"])
def test_no_latency_and_no_sensing_is_the_loop_of_before(name):
    runs = disturbed_runs(name)
    scenario = load_scenario(name, overrides={"tracking.sense_obstacles": False,
                                              "tracking.latency": "none"})
    tracked = run_plan(scenario, runs.plan) if name != "split-push" else runs.tracked
    reference, starts = reference_loop(scenario, runs.plan)
    assert starts and tracked.resolve_steps.tolist() == starts
    assert np.array_equal(tracked.positions, reference)
    assert all(r.applied == r.started == r.step for r in tracked.resolves)


def test_latency_is_rounded_up_to_control_steps():
    assert [latency_steps(t, 0.1) for t in (0.0, 0.05, 0.1, 0.3, 0.7, 0.71)] == [0, 1, 1, 3, 7, 8]
    assert latency_steps(0.6, 0.2) == 3 and latency_steps(0.06, 0.02) == 3


def test_predicted_state_is_the_plan_in_force_rolled_forward_with_feedback():
    rng = np.random.default_rng(7)
    steps, count, dt, substeps, kp, kv, bound = 6, 3, 0.05, 4, 40.0, 9.0, 2.0
    x0, v0 = rng.normal(size=(count, 2)), rng.normal(size=(count, 2))
    controls = rng.uniform(-2.5, 2.5, (steps, count, 2))
    plan_x, plan_v = rng.normal(size=(steps, count, 2)), rng.normal(size=(steps, count, 2))
    # Hand-written: feedback command clipped to the bound, then MuJoCo's Euler substeps.
    x, v, h = x0.copy(), v0.copy(), dt / substeps
    for s in range(steps):
        u = np.clip(controls[s] + kp * (plan_x[s] - x) + kv * (plan_v[s] - v), -bound, bound)
        for _ in range(substeps):
            v = v + h * u
            x = x + h * v
    predicted = predict_state(x0, v0, controls, plan_x, plan_v, gains=(kp, kv), bound=bound,
                              dt=dt, substeps=substeps, integrator="semi-implicit")
    np.testing.assert_allclose(predicted[0], x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(predicted[1], v, rtol=0, atol=1e-12)


PUSHED = {**ONE_AGENT, "disturbances": [{"kind": "push", "force": [0.0, 4.0], "start": 0.1,
                                          "duration": 0.2}]}


def test_resolve_plans_from_the_prediction_at_its_take_over(make_scenario):
    scenario = make_scenario({**PUSHED, "tracking": {"latency": 0.25, "threshold": 0.01}})
    plan = solve(Problem(scenario), progress=False)
    result = run_plan(scenario, plan)
    first = result.resolves[0]
    options, dt = scenario.tracking, scenario.horizon.dt
    assert first.step == first.started + 3 == first.applied
    # The plan in force until then is the original plan; roll it forward by hand.
    x, v = result.positions[first.started].copy(), result.velocities[first.started].copy()
    h = dt / scenario.horizon.substeps
    for s in range(first.started, first.step):
        u = np.clip(plan.controls[s] + options.position_gain * (plan.positions[s] - x)
                    + options.velocity_gain * (plan.velocities[s] - v), -50.0, 50.0)
        for _ in range(scenario.horizon.substeps):
            v = v + h * u
            x = x + h * v
    np.testing.assert_allclose(first.positions[0], x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(first.velocities[0], v, rtol=0, atol=1e-12)
    # Neither the state when it started nor where the push really took the agent.
    assert np.abs(first.positions[0] - result.positions[first.started]).max() > 1e-3
    assert np.abs(first.positions[0] - result.positions[first.step]).max() > 1e-4
    assert len(first.controls) == scenario.horizon.steps - first.step


def test_commands_switch_to_the_new_plan_exactly_at_its_take_over(make_scenario):
    # Hand-made: the plan in force is "stay at rest", no feedback, a re-solve every 4 steps with
    # 0.25 s of latency at dt = 0.1 s: started at step 4, in force from step 7.
    scenario = make_scenario({**ONE_AGENT, "tracking": {
        "mode": "receding", "every": 4, "max_resolves": 1, "latency": 0.25, "iterations": 30,
        "position_gain": 0.0, "velocity_gain": 0.0}})
    rest = np.zeros((11, 1, 2))
    result = track(scenario, rest[:10], rest, rest, progress=False)
    (event,) = result.resolves
    assert (event.started, event.step, event.applied, event.latency_steps) == (4, 7, 7, 3)
    assert np.all(result.controls[:7] == 0.0)
    assert np.abs(event.controls[..., 0]).min() > 0.05
    np.testing.assert_array_equal(result.controls[7:], event.controls)
    # The re-solve is the 3-step problem from the predicted state (rest at the start).
    reference = solve(Problem(scenario, positions=rest[0], velocities=rest[0], steps=3),
                      initial_controls=rest[:3], iterations=30, progress=False)
    np.testing.assert_array_equal(event.controls, reference.controls)
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=1.0)
    assert report["max_latency_steps"] == 3 and report["all_applied_in_time"]
    assert report["resolve_events"][0]["applied_step"] == 7


def test_a_resolve_that_cannot_arrive_in_time_is_not_started(make_scenario):
    scenario = make_scenario({**ONE_AGENT, "tracking": {
        "mode": "receding", "every": 8, "latency": 0.25}})
    rest = np.zeros((11, 1, 2))
    # Started at step 8, it would take over at step 11 > S = 10.
    assert track(scenario, rest[:10], rest, rest, progress=False).resolves == ()


def test_fixed_latency_runs_are_bitwise_identical(make_scenario):
    scenario = make_scenario({"disturbances": [{"kind": "push", "force": [0.0, 30.0],
                                                "start": 0.1, "duration": 0.2}],
                              "tracking": {"mode": "receding", "every": 3, "latency": 0.15}})
    plan = solve(Problem(scenario), iterations=40, progress=False)
    first, second = (track_arrays(run_plan(scenario, plan)) for _ in range(2))
    assert first["resolve_steps"].tolist() == [3, 6]
    assert first.keys() == second.keys()
    for key in first:
        assert first[key].dtype == second[key].dtype
        assert first[key].tobytes() == second[key].tobytes(), key


def test_wall_latency_applies_late_resolves_with_their_start_adjusted(make_scenario):
    # A budget far below one iteration's time: every re-solve runs past its predicted take-over
    # and takes over at the first step after its measured wall time, from the matching index.
    scenario = make_scenario({**PUSHED, "tracking": {
        "latency": "wall", "solve_budget": 1e-9, "threshold": 0.01, "min_interval": 1}})
    plan = solve(Problem(scenario), progress=False)
    result = run_plan(scenario, plan)
    dt = scenario.horizon.dt
    for event in result.resolves:
        assert event.stop_reason == "time budget"
        wall = event.started + latency_steps(event.seconds, dt)
        expected = max(event.step, wall)
        assert event.arrived == expected
        taken = expected < event.end and not event.rejected
        assert event.applied == (expected if taken else None)
        if event.applied is not None:
            skip = event.applied - event.step
            np.testing.assert_array_equal(result.plan_positions[event.applied],
                                          event.positions[skip])


def continued_by_hand(scenario: Scenario, x: np.ndarray, v: np.ndarray, controls: np.ndarray,
                      plan_x: np.ndarray, plan_v: np.ndarray) -> np.ndarray:
    """The commands (K, N, d) the loop sends following a plan (controls and states (K, N, d))
    from state (x, v) when nothing disturbs it, written out: the feedback law, clipped, then
    MuJoCo's semi-implicit Euler substeps."""
    options, horizon, bound = scenario.tracking, scenario.horizon, scenario.agents.max_accel
    h, commands = horizon.dt / horizon.substeps, []
    for u, xp, vp in zip(controls, plan_x, plan_v, strict=True):
        command = np.clip(u + options.position_gain * (xp - x) + options.velocity_gain * (vp - v),
                          -bound, bound)
        for _ in range(horizon.substeps):
            v = v + h * command
            x = x + h * v
        commands.append(command)
    return np.array(commands)


@pytest.mark.parametrize("horizon", [None, 0.4])
@pytest.mark.parametrize("budget", [1e-9, None])
def test_a_resolve_takes_over_only_if_it_improves_on_the_plan_in_force(make_scenario, budget,
                                                                        horizon):
    tracking = {"threshold": 0.01, "max_resolves": 1}
    tracking.update({} if budget is None else {"solve_budget": budget})
    tracking.update({} if horizon is None else {"horizon": horizon})
    # The terminal shape weighed as in the shipped scenarios, well above the effort.
    changes = {**PUSHED, "costs": {"terminal_shape": 100.0}}
    scenario = make_scenario({**changes, "tracking": tracking})
    plan = solve(Problem(scenario), progress=False)
    result = run_plan(scenario, plan)
    (event,) = result.resolves
    start, end, steps = event.step, event.end, scenario.horizon.steps
    # The same objective from the same (measured) state: the re-solve's plan against the plan
    # in force continued by the loop.
    state = {"positions": result.positions[start], "velocities": result.velocities[start],
             "steps": end - start}
    problem = (Problem(scenario, **state) if end == steps else
               RecedingProblem(scenario, tail=plan.controls[end:], **state))
    continued = continued_by_hand(scenario, result.positions[start], result.velocities[start],
                                  plan.controls[start:end], plan.positions[start:end],
                                  plan.velocities[start:end])
    kept = problem.evaluate(problem.tensor(continued))[0].item()
    new = problem.evaluate(problem.tensor(event.controls))[0].item()
    assert event.in_force_cost == pytest.approx(kept, rel=1e-9)
    assert event.cost == pytest.approx(new, rel=1e-9)
    assert event.rejected == (not new < kept)
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=1.0)
    assert report["rejected_resolves"] == int(event.rejected)
    assert report["resolve_events"][0]["rejected"] == event.rejected
    feedback_only = run_plan(make_scenario({**changes, "tracking": {"max_resolves": 0}}), plan)
    if budget is None:
        # A full solve of this convex one-agent problem beats any other controls.
        assert not event.rejected and event.applied == start
        np.testing.assert_array_equal(result.plan_positions[start:end + 1], event.positions)
    else:
        # Stopped after its first evaluation: the plan in force's raw controls from the pushed
        # state, which keep the push's offset that the feedback removes, at a terminal cost
        # far above the feedback's effort. Kept out.
        assert event.iterations == 0 and event.rejected and event.applied is None
        assert np.array_equal(result.plan_positions, plan.positions)
        assert np.array_equal(result.positions, feedback_only.positions)


def test_a_budget_that_buys_no_iteration_leaves_the_tracked_run_unharmed():
    runs = disturbed_runs("split-push")
    starved = load_scenario("split-push", overrides={"tracking.solve_budget": 1e-9})
    feedback_only = load_scenario("split-push", overrides={"tracking.max_resolves": 0})
    tracked = run_plan(starved, runs.plan)
    assert tracked.resolves and all(r.iterations == 0 for r in tracked.resolves)
    emd = metrics.terminal_shape_emd(starved, tracked.positions[-1])
    alone = run_plan(feedback_only, runs.plan)
    reference = metrics.terminal_shape_emd(starved, alone.positions[-1])
    assert emd <= reference * (1 + 1e-9)


@pytest.mark.parametrize("mode", ["divergence", "receding"])
def test_wall_latency_without_a_budget_allots_the_time_until_the_next_resolve(
        make_scenario, monkeypatch, mode):
    budgets, real_solve = [], track_module.solve

    def recording(problem, **options):
        budgets.append(options["time_budget"])
        return real_solve(problem, **options)
    monkeypatch.setattr(track_module, "solve", recording)
    scenario = make_scenario({**PUSHED, "tracking": {
        "mode": mode, "latency": "wall", "threshold": 0.01, "min_interval": 3, "every": 2}})
    plan = solve(Problem(scenario), progress=False)
    result = run_plan(scenario, plan)
    assert result.resolves and len(budgets) == len(result.resolves)
    dt, steps = scenario.horizon.dt, scenario.horizon.steps
    interval = 2 if mode == "receding" else 3
    previous = 0.0
    for event, budget in zip(result.resolves, budgets, strict=True):
        # The steps until the next re-solve may start, at most half of what remains.
        allotted = max(1, min(interval, (steps - event.started) // 2))
        assert event.budget == budget
        assert budget == pytest.approx(track_module.WALL_BUDGET_SHARE * allotted * dt)
        assert 0 < track_module.WALL_BUDGET_SHARE < 1
        assert event.step == event.started + max(allotted, latency_steps(previous, dt))
        previous = event.seconds


def test_a_late_resolve_is_reported_and_takes_over_when_it_arrives(make_scenario, monkeypatch):
    scenario = make_scenario({**PUSHED, "tracking": {
        "latency": "wall", "threshold": 0.01, "min_interval": 1, "max_resolves": 2}})
    plan = solve(Problem(scenario), progress=False)
    # Every re-solve "takes" 0.25 s of the loop's clock (the optimiser keeps the real one):
    # 2.5 control steps, against the 1-step allotment of the first re-solve.
    ticks = iter(np.arange(1000) * 0.25)
    monkeypatch.setattr(track_module, "time", SimpleNamespace(perf_counter=lambda: next(ticks)))
    result = run_plan(scenario, plan)
    first, second = result.resolves
    assert first.seconds == second.seconds == 0.25
    assert (first.step - first.started, first.arrived - first.started) == (1, 3)
    # The next one plans for the wall time the last one took, and arrives on time.
    assert second.step - second.started == second.arrived - second.started == 3
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=1.0)
    events = report["resolve_events"]
    assert [e["late"] for e in events] == [True, False]
    assert [e["late_steps"] for e in events] == [2, 0]
    assert report["late_resolves"] == 1
    if first.applied is not None:
        assert first.applied == first.arrived
        np.testing.assert_array_equal(result.plan_positions[first.applied], first.positions[2])


def test_a_latency_below_one_physics_step_is_refused(make_scenario):
    # BASE: dt = 0.1 s, 2 substeps, so a physics step of 0.05 s.
    with pytest.raises(ScenarioError) as error:
        make_scenario({"tracking": {"latency": 0.01}})
    assert error.value.field == "tracking.latency"
    assert "physics step" in str(error.value) and "0.05 s" in str(error.value)
    assert len(str(error.value).splitlines()) == 1
    for latency in (0.0, 0.05, 0.07, "none", "wall"):
        assert make_scenario({"tracking": {"latency": latency}}).tracking.latency == latency


@pytest.mark.slow
def test_wall_latency_without_a_budget_keeps_up_on_the_hidden_disc():
    runs = disturbed_runs("pincer-hidden-obstacle")
    scenario = load_scenario("pincer-hidden-obstacle", overrides={"tracking.latency": "wall"})
    assert scenario.tracking.solve_budget is None
    result = run_plan(scenario, runs.plan)
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=1.0)
    assert report["resolves"] and all(e["budget"] for e in report["resolve_events"])
    assert report["max_resolve_seconds_per_simulated_second"] <= 1.0
    hidden = {k for k, o in enumerate(scenario.obstacles) if not o.modelled}
    assert len({agent for agent, k in result.contacts.obstacle_pairs if k in hidden}) <= 1


@pytest.mark.parametrize("placement", ["absolute", "mean"])
def test_receding_horizon_charges_the_terminal_costs_at_the_end_state_it_leads_to(
        make_scenario, placement):
    changes = {} if placement == "absolute" else {
        "terminal": {"placement": "mean", "mean_target": [1.2, 0.1]},
        "costs": {"terminal_mean": 50.0}}
    scenario = make_scenario(changes)
    rng = np.random.default_rng(2)
    x0, v0 = scenario.agents.start, rng.normal(size=(4, 2))
    controls = rng.normal(size=(10, 4, 2))
    full = Problem(scenario, positions=x0, velocities=v0)
    short = RecedingProblem(scenario, tail=controls[6:], positions=x0, velocities=v0, steps=6)
    _, full_terms, _ = full.evaluate(full.tensor(controls))
    _, short_terms, _ = short.evaluate(short.tensor(controls[:6]))
    for name in ("terminal_shape", "terminal_velocity", "terminal_mean"):
        assert short_terms[name].item() == pytest.approx(full_terms[name].item(), rel=1e-12)
    assert short_terms["effort"].item() < full_terms["effort"].item()


def test_receding_horizon_in_the_loop(make_scenario):
    scenario = make_scenario({**PUSHED, "tracking": {"latency": 0.1, "horizon": 0.4,
                                                     "threshold": 0.01}})
    plan = solve(Problem(scenario), progress=False)
    result = run_plan(scenario, plan)
    assert result.resolves
    for event in result.resolves:
        assert len(event.controls) == min(4, scenario.horizon.steps - event.step)
    # After a short horizon the plan in force is the old controls from the new end state.
    event = result.resolves[0]
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=1.0)
    assert report["resolve_horizon_seconds"][0] == pytest.approx(0.4)
    assert event.end < scenario.horizon.steps
    arrays = track_arrays(result)
    assert np.isnan(arrays["resolve_plan_controls"][0, event.end:]).all()


# ---------------------------------------------------------------------------------------------
# Obstacle discovery


DISC_CASE = {
    "agents": {"count": 1, "radius": 0.05, "mass": 1.0, "max_accel": 20.0,
               "start": {"layout": "points", "points": [[0.0, 0.0]]}},
    "horizon": {"duration": 2.0, "steps": 40, "substeps": 2},
    "terminal": {"shape": {"kind": "points", "points": [[2.0, 0.0]]}},
    "costs": {"terminal_shape": 1000.0, "terminal_velocity": 1000.0},
    "optimiser": {"method": "lbfgs", "iterations": 300},
    "obstacles": [{"kind": "cylinder", "centre": [1.0, 0.03], "radius": 0.2,
                   "modelled": False}],
    "tracking": {"sensing_range": 0.6},
}


def test_an_agent_driven_at_a_hidden_disc_discovers_it_and_goes_around(make_scenario):
    scenario = make_scenario(DISC_CASE)
    assert scenario.tracking.sense_obstacles
    plan = solve(Problem(scenario), progress=False)
    hidden = scenario.obstacles
    assert metrics.obstacle_clearance(plan.positions, hidden, 0.05) < -0.1
    blind = run_plan(make_scenario({**DISC_CASE, "tracking": {"sense_obstacles": False}}), plan)
    assert blind.contacts.obstacle_pairs

    result = run_plan(scenario, plan)
    (discovery,) = result.discoveries
    estimate, truth = discovery.estimate, hidden[0]
    assert estimate.kind == "cylinder"
    assert np.linalg.norm(estimate.centre - truth.centre) <= 0.02
    assert abs(estimate.size["radius"] - truth.size["radius"]) <= 0.02
    first = result.resolves[0]
    assert first.reason == "discovery" and first.started == discovery.step
    assert first.obstacles_known == 1 and first.obstacle_weight == 10 * 1000.0
    # The re-solve's problem has the obstacle term on: the old plan pays it, the new one less.
    problem = Problem(planning_scenario(scenario, (estimate,)), positions=first.positions[0],
                      velocities=first.velocities[0], steps=len(first.controls))
    old = problem.evaluate(problem.tensor(plan.controls[first.step:]))[1]["obstacle"].item()
    new = problem.evaluate(problem.tensor(first.controls))[1]["obstacle"].item()
    assert old > 0 and new < old / 10
    assert not result.contacts.obstacle_pairs
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=1.0)
    (entry,) = report["discoveries"]
    assert entry["truth"]["radius"] == 0.2 and entry["centre_error"] <= 0.02


def test_obstacle_model_selection():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-1.0, 1.2, 30)
    arc = np.stack([0.5 + 0.3 * np.cos(angles), -0.2 + 0.3 * np.sin(angles)], axis=1)
    disc, _ = fit_obstacle(arc)
    assert disc.kind == "cylinder"
    np.testing.assert_allclose([*disc.centre, disc.size["radius"]], [0.5, -0.2, 0.3], atol=1e-9)
    # Two faces of a box [0, 0.4] x [1, 1.2] seen from below-left.
    faces = np.concatenate([np.stack([rng.uniform(0, 0.4, 20), np.full(20, 1.0)], axis=1),
                            np.stack([np.zeros(15), rng.uniform(1.0, 1.2, 15)], axis=1)])
    box, _ = fit_obstacle(faces)
    assert box.kind == "box"
    np.testing.assert_allclose(box.centre, [0.2, 1.1], atol=0.02)
    # 3D: points on a sphere are a sphere, not a cylinder.
    directions = rng.normal(size=(40, 3))
    ball, _ = fit_obstacle([1.0, 2.0, 0.5] + 0.25 * directions / np.linalg.norm(
        directions, axis=1, keepdims=True))
    assert ball.kind == "sphere" and ball.size["radius"] == pytest.approx(0.25, abs=1e-9)


def test_sensing_defaults_follow_the_obstacles(make_scenario):
    assert not make_scenario().tracking.sense_obstacles
    assert make_scenario(DISC_CASE).tracking.sense_obstacles
    assert load_scenario("pincer-hidden-obstacle").tracking.sense_obstacles


# ---------------------------------------------------------------------------------------------
# Gusts


def test_gusts_are_seeded_and_their_impulses_exact(make_scenario):
    gusts = {"disturbances": [{"kind": "gusts", "count": 5, "strength": 2.0, "duration": 0.3,
                               "agents": [0, 1, 3]}]}
    first, again = (Disturbances.of(make_scenario(gusts)) for _ in range(2))
    other = Disturbances.of(make_scenario({**gusts, "seed": 4}))
    assert np.array_equal(first.forces, again.forces)
    assert not np.array_equal(first.forces, other.forces)
    assert len(first.gusts) == 5 and np.all(first.forces[:, 2] == 0)
    impulse = np.zeros((4, 2))
    for gust in first.gusts:
        assert 1.0 <= np.linalg.norm(gust.force) <= 2.0 and gust.duration <= 0.3
        assert 1 <= len(gust.agents) <= 2 and set(gust.agents) <= {0, 1, 3}
        impulse[gust.agents] += gust.force * gust.duration
    np.testing.assert_allclose(first.forces.sum(axis=0) * 0.1, impulse, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(("field", "value"), [
    ("latency", -0.1), ("latency", "fast"), ("solve_budget", 0.0), ("sensing_range", -0.5),
    ("horizon", 0.0), ("sensing_rays", 0), ("latency", 0.01)])
def test_bad_realtime_fields_exit_two_naming_the_field(tmp_path, capsys, field, value):
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(merged(BASE, {"tracking": {field: value}})))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--no-video", "--quiet"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and f"tracking.{field}" in error
    assert not out.exists()
