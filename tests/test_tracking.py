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

import numpy as np
import pytest
import tomli_w

from mascot_mj import metrics
from mascot_mj.errors import ScenarioError
from mascot_mj.physics.disturbances import Disturbances
from mascot_mj.physics.simulate import replay
from mascot_mj.physics.track import (
    TrackResult,
    track,
    track_arrays,
    tracking_report,
)
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import Solution, solve
from mascot_mj.scenario import Scenario, load_scenario, resolve
from mascot_mj.scenario.schema import schema_rows

DISTURBED = ("split-push", "flying-v-wind", "pincer-hidden-obstacle", "circle-heavy")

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
    assert len(runs.receding.resolves) == min(options.max_resolves,
                                              (scenario.horizon.steps - 1) // options.every)
    assert np.all(runs.receding.resolve_steps % options.every == 0)
    assert (metrics.terminal_shape_emd(scenario, runs.receding.positions[-1])
            <= metrics.terminal_shape_emd(scenario, runs.open_loop.positions[-1]))


def test_divergence_resolves_respect_threshold_interval_and_cap(runs):
    tracked, options = runs.tracked, runs.scenario.tracking
    steps = tracked.resolve_steps
    assert len(steps) <= options.max_resolves
    assert np.all(np.diff(steps) >= options.min_interval)
    assert np.all(tracked.deviations[steps] > options.threshold)
    # Each re-solve starts from the simulated state it saw.
    for event in tracked.resolves:
        np.testing.assert_array_equal(event.positions[0], tracked.positions[event.step])
        np.testing.assert_array_equal(event.velocities[0], tracked.velocities[event.step])


def test_split_push_keeps_ten_up_and_fifteen_down():
    runs = disturbed_runs("split-push")
    scenario, tracked, open_loop = runs.scenario, runs.tracked, runs.open_loop
    assert tracked.resolves
    assert fractions(scenario, tracked.positions) == [0.4, 0.6]
    # The push alone moves agents to the other point: the split is the loop's doing.
    assert fractions(scenario, open_loop.positions) != [0.4, 0.6]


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


def test_warm_started_resolve_beats_a_cold_solve():
    runs = disturbed_runs("split-push")
    scenario, first = runs.scenario, runs.tracked.resolves[0]
    remaining = Problem(scenario, positions=first.positions[0], velocities=first.velocities[0],
                        steps=scenario.horizon.steps - first.step)
    cold = solve(remaining, progress=False)
    assert first.converged and cold.converged
    assert first.iterations < cold.iterations
    # Same problem, every cost term included: the warm re-solve is as good as the cold one.
    warm_cost = remaining.evaluate(remaining.tensor(first.controls))[0].item()
    assert warm_cost <= cold.costs["total"] * (1 + 1e-4)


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
    assert rows["[[disturbances]].kind"][4] == "one of push, wind, mass, actuator_noise"
    for field in ("[[disturbances]].agents", "[[disturbances]].[push] force",
                  "[[disturbances]].[push] start", "[[disturbances]].[mass] factor",
                  "[[disturbances]].[actuator_noise] std", "tracking.threshold",
                  "tracking.every", "tracking.max_resolves", "tracking.min_interval"):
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
