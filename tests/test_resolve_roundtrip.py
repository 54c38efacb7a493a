"""A resolved scenario loads again: every run writes one (scenario.toml) for the next stage.

The reference is the loader itself: the resolved configuration, written as TOML and loaded
again, must be accepted and give the same configuration. Derived defaults are written out
explicitly there, so each must satisfy its own field's range.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import pytest
import tomli_w
from conftest import BASE, merged, small_shipped_scenarios
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mascot_mj.cli import main
from mascot_mj.errors import ScenarioError
from mascot_mj.resources import shipped_scenarios
from mascot_mj.scenario import Scenario, load_scenario, resolve

#: Overrides that zero the weights derived defaults are computed from.
ZEROED = {
    "as shipped": {},
    "no terminal shape": {"costs.terminal_shape": 0.0},
    "no formation term": {"costs.terminal_shape": 0.0, "costs.terminal_mean": 0.0,
                          "costs.running_shape": 0.0, "costs.obstacle": 0.0},
}


def reload(scenario: Scenario, directory: Path) -> Scenario:
    """``scenario``'s resolved configuration written as a run writes it, and loaded again."""
    path = Path(directory) / "scenario.toml"
    path.write_text(tomli_w.dumps(scenario.config), encoding="utf-8")
    return load_scenario(path)


def assert_round_trips(scenario: Scenario, directory: Path) -> None:
    again = reload(scenario, directory)
    assert again.config == scenario.config
    assert again.tracking == scenario.tracking
    assert again.costs == scenario.costs


@pytest.mark.parametrize("zeroed", sorted(ZEROED))
@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_every_shipped_scenario_round_trips_with_zero_weights(tmp_path, name, zeroed):
    overrides = dict(ZEROED[zeroed])
    if load_scenario(name).config.get("terminal", {}).get("placement") == "mean":
        overrides.pop("costs.terminal_mean", None)  # the mean term is then required (tested)
    scenario = load_scenario(name, overrides=overrides)
    assert scenario.tracking.discovered_obstacle_weight > 0
    assert_round_trips(scenario, tmp_path)


def test_discovered_obstacle_weight_follows_the_largest_formation_weight(make_scenario):
    def weight(costs: dict) -> float:
        return make_scenario({"costs": costs}).tracking.discovered_obstacle_weight

    assert weight({"terminal_shape": 1000.0}) == 10_000.0
    assert weight({"terminal_shape": 1000.0, "obstacle": 50.0}) == 50.0
    assert weight({"terminal_shape": 0.0, "running_shape": 20.0, "terminal_mean": 3.0}) == 200.0
    assert weight({"terminal_shape": 0.0}) == 10.0
    # Never beyond the largest number a scenario may hold, which the reload would refuse.
    assert weight({"terminal_shape": 5e8}) == 1e9


def test_a_derived_default_outside_its_range_is_refused_on_the_first_load(make_scenario):
    # dt = 5 us and a stiff agent: the default position gain omega^2 would be 2.5e9, beyond the
    # magnitudes a scenario may hold; refused now, not by the next stage reading scenario.toml.
    extreme = {"horizon": {"duration": 1e-3, "steps": 200, "substeps": 1},
               "agents": {"max_accel": 1e9, "radius": 1e-3}}
    with pytest.raises(ScenarioError) as error:
        make_scenario(extreme)
    assert error.value.field == "tracking.position_gain"
    assert "set tracking.position_gain explicitly" in str(error.value)
    assert len(str(error.value).splitlines()) == 1
    make_scenario(merged(extreme, {"tracking": {"position_gain": 1e6}}))


WEIGHTS = st.one_of(st.just(0.0), st.floats(1e-3, 1e4))


@st.composite
def scenarios(draw) -> dict:
    """Small valid scenarios: the base problem with drawn agents, horizon, cost weights (zeros
    included), optimiser, tracking options and perhaps a hidden obstacle."""
    tracking = {key: draw(value) for key, value in {
        "mode": st.sampled_from(["divergence", "receding", "open-loop"]),
        "min_interval": st.integers(1, 20), "every": st.integers(1, 20),
        "latency": st.one_of(st.sampled_from(["none", "wall"]), st.just(0.0),
                             st.floats(0.2, 2.0)),
        "solve_budget": st.floats(1e-3, 1.0), "horizon": st.floats(0.05, 2.0),
        "threshold": st.floats(1e-3, 1.0), "discovered_obstacle_weight": st.floats(1e-3, 1e4),
    }.items() if draw(st.booleans())}
    raw = merged(BASE, {
        "agents": {"radius": draw(st.floats(0.01, 0.1)), "mass": draw(st.floats(0.1, 10.0)),
                   "max_accel": draw(st.floats(0.5, 100.0))},
        "horizon": {"duration": draw(st.floats(0.5, 5.0)), "steps": draw(st.integers(2, 40)),
                    "substeps": draw(st.integers(1, 4))},
        "costs": {key: draw(WEIGHTS) for key in ("terminal_shape", "terminal_mean",
                                                  "running_shape", "obstacle", "effort",
                                                  "congestion")},
        "optimiser": {"method": draw(st.sampled_from(["lbfgs", "gd", "adam"]))},
        "tracking": tracking,
    })
    if draw(st.booleans()):
        raw["obstacles"] = [{"kind": "cylinder", "centre": [5.0, 5.0], "radius": 0.2,
                             "modelled": draw(st.booleans())}]
    return raw


@settings(max_examples=60, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(raw=scenarios())
def test_random_resolved_scenarios_load_again(raw):
    try:
        scenario = resolve(raw, name="drawn")
    except ScenarioError as error:  # refused at once, naming a field, is fine
        assert error.field and len(str(error).splitlines()) == 1
        return
    with tempfile.TemporaryDirectory() as directory:
        assert_round_trips(scenario, Path(directory))


@pytest.mark.slow
@pytest.mark.parametrize("name", small_shipped_scenarios())
def test_run_completes_without_a_terminal_shape_weight(tmp_path, capsys, name):
    # Few iterations: the stages must accept each other's resolved files, whatever the plan.
    scenario = load_scenario(name, overrides={"costs.terminal_shape": 0.0,
                                              "tracking.iterations": 3,
                                              "tracking.max_resolves": 1})
    path = tmp_path / f"{name}.toml"
    path.write_text(tomli_w.dumps(scenario.config), encoding="utf-8")
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--no-video", "--quiet",
                 "--iterations", "3"]) == 0
    for stage_file in ("plan.npz", "sim.npz", "track.npz", "report.json"):
        assert (out / stage_file).is_file()
    assert_round_trips(load_scenario(out / "scenario.toml"), tmp_path)


def test_a_scenario_changed_with_replace_writes_what_it_plans(tmp_path):
    """The run's scenario.toml is the typed scenario's own document: a change made with
    ``dataclasses.replace`` (not through the loader) is what the next stage reads."""
    from mascot_mj import pipeline

    scenario = load_scenario("split")
    changed = dataclasses.replace(
        scenario, costs=scenario.costs.replace(effort=7.0),
        optimiser=dataclasses.replace(scenario.optimiser, iterations=3),
        tracking=dataclasses.replace(scenario.tracking, solve_budget=0.5))
    pipeline.optimise(changed, tmp_path / "run", progress=False)
    again, _ = pipeline.load_run(tmp_path / "run")
    assert (again.costs, again.optimiser, again.tracking) == (
        changed.costs, changed.optimiser, changed.tracking)
    assert again.costs.effort == 7.0 and again.tracking.solve_budget == 0.5


@pytest.mark.parametrize("name", ["show-100", "split"])
def test_every_typed_table_changed_with_replace_is_in_the_document(name, tmp_path):
    scenario = load_scenario(name)
    changed = dataclasses.replace(
        scenario, agents=dataclasses.replace(scenario.agents, radius=0.1, mass=1.5),
        video=dataclasses.replace(scenario.video, fps=24.0),
        ground=not scenario.ground if scenario.dimension == 3 else scenario.ground,
        safety=None if scenario.safety is None else dataclasses.replace(scenario.safety,
                                                                        min_distance=1.6))
    path = tmp_path / "scenario.toml"
    path.write_text(tomli_w.dumps(changed.document()), encoding="utf-8")
    again = load_scenario(path)
    assert (again.agents.radius, again.agents.mass, again.video, again.ground, again.safety) == (
        0.1, 1.5, changed.video, changed.ground, changed.safety)
