"""Separation and obstacle clearance measured at every simulator substep, where contacts are.

References: a dense all-pairs computation (scipy's pdist) and the obstacle's analytic distance,
over substep states from an independent mj_step loop.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.distance import pdist

from mascot_mj import metrics
from mascot_mj.physics.scene import SceneIndex, compile_scene
from mascot_mj.physics.simulate import Simulator, replay, simulation_report
from mascot_mj.physics.track import track, tracking_report
from mascot_mj.scenario import resolve

RADIUS = 0.05
#: Closest approach of the crossing below: the agents' lines are 0.12 m apart (gap 0.02 m),
#: agent 0 passes 0.2 m from the cylinder's centre (gap 0.05 m); both happen at t = 0.6 s,
#: between the control instants 0.5 s and 0.75 s.
CROSSING_GAP, OBSTACLE_GAP = 0.02, 0.2 - 0.1 - RADIUS
TOLERANCE = 1e-12


@pytest.fixture
def crossing():
    """Two agents accelerating towards each other on parallel lines past a cylinder; controls
    (S, N, d) that make them meet at t = 0.6 s."""
    scenario = resolve({
        "agents": {"count": 2, "radius": RADIUS,
                   "start": {"layout": "points", "points": [[-1.0, 0.0], [1.0, 0.12]]}},
        "horizon": {"duration": 1.0, "steps": 4, "substeps": 100},
        "terminal": {"shape": {"kind": "points", "points": [[1.0, 0.0], [-1.0, 0.12]]}},
        "obstacles": [{"kind": "cylinder", "centre": [0.0, -0.2], "radius": 0.1}],
    })
    accel = 2.0 / 0.6 ** 2
    controls = np.zeros((4, 2, 2))
    controls[:, 0, 0], controls[:, 1, 0] = accel, -accel
    return scenario, controls


def substep_positions(scenario, controls):
    """Positions (S * substeps + 1, N, d) from a plain mj_step loop."""
    model = compile_scene(scenario)
    agents = SceneIndex.from_model(model, scenario).agents  # point masses: qpos is position
    data = mujoco.MjData(model)
    data.qpos[agents.qpos] = scenario.agents.start
    positions = [data.qpos[agents.qpos].copy()]
    for control in controls:
        data.ctrl[agents.actuators] = control
        for _ in range(scenario.horizon.substeps):
            mujoco.mj_step(model, data)
            positions.append(data.qpos[agents.qpos].copy())
    return np.array(positions)


def dense_references(scenario, positions):
    separation = min(pdist(instant).min() for instant in positions) - 2 * RADIUS
    obstacle = scenario.obstacles[0]
    clearance = (np.linalg.norm(positions - obstacle.centre, axis=-1).min()
                 - obstacle.size["radius"] - RADIUS)
    return separation, clearance


def test_replay_measures_between_control_steps(crossing):
    """Sampled at the 5 control instants the gaps read 0.52 m and 0.21 m; the old report did."""
    scenario, controls = crossing
    result = replay(scenario, controls)
    separation, clearance = dense_references(scenario, substep_positions(scenario, controls))
    assert separation == pytest.approx(CROSSING_GAP, abs=2e-3)
    assert clearance == pytest.approx(OBSTACLE_GAP, abs=2e-3)
    report = simulation_report(scenario, result.positions, result)
    assert report["min_separation"] == pytest.approx(separation, abs=TOLERANCE)
    assert report["obstacle_clearance"] == pytest.approx(clearance, abs=TOLERANCE)
    sampled = metrics.min_separation(result.positions, RADIUS)
    assert sampled > 0.5, "the control instants should miss the closest approach"
    assert not result.contacts.agent_pairs and not result.contacts.obstacle_pairs


def test_stepping_simulator_measures_every_substep(crossing):
    scenario, controls = crossing
    simulator = Simulator(scenario)
    for control in controls:
        simulator.step(control)
    separation, clearance = dense_references(scenario, substep_positions(scenario, controls))
    log = simulator.contacts.separation
    assert log.min_separation == pytest.approx(separation, abs=TOLERANCE)
    assert log.obstacle_clearance == pytest.approx(clearance, abs=TOLERANCE)
    simulator.reset()
    start = pdist(scenario.agents.start).min() - 2 * RADIUS
    assert simulator.contacts.separation.min_separation == pytest.approx(start, abs=TOLERANCE)


def test_tracking_report_measures_every_substep(crossing):
    scenario, controls = crossing
    positions = substep_positions(scenario, controls)[::scenario.horizon.substeps]
    velocities = np.gradient(positions, scenario.horizon.dt, axis=0)  # unused in open loop
    result = track(scenario, controls, positions, velocities, mode="open-loop", progress=False)
    report = tracking_report(scenario, result, open_loop_terminal_shape_emd=0.0)
    separation, clearance = dense_references(scenario, substep_positions(scenario, controls))
    assert report["min_separation"] == pytest.approx(separation, abs=TOLERANCE)
    assert report["obstacle_clearance"] == pytest.approx(clearance, abs=TOLERANCE)


@pytest.mark.parametrize("count, scale", [(2, 0.01), (60, 0.002), (400, 0.001), (400, 0.2)])
def test_min_centre_distance_is_exact_against_all_pairs(count, scale):
    """Random walks: slow ones keep one KD-tree per block, fast ones force the block splits."""
    rng = np.random.default_rng(count)
    walk = np.cumsum(rng.normal(scale=scale, size=(70, count, 3)), axis=0)
    positions = walk + rng.uniform(0.0, 4.0, size=(1, count, 3))
    reference = min(pdist(instant).min() for instant in positions)
    assert metrics.min_centre_distance(positions) == pytest.approx(reference, abs=TOLERANCE)


def test_min_centre_distance_checks_its_input():
    with pytest.raises(ValueError, match="positions"):
        metrics.min_centre_distance(np.zeros((3, 1, 2)))
