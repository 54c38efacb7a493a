"""MuJoCo scene, replay and stepping simulator against independent references.

Soft-contact tolerance used below: agent.xml's contacts are critically damped with time
constant tc = geom_solref[0] (0.02 s), and a critically damped spring-damper hit at speed v
overlaps by at most v tc / e. Measured overlaps are about 0.6 of that bound.
"""

from __future__ import annotations

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest
import torch

from mascot_mj.physics.agent_models import (
    AGENT_MODELS,
    MODEL_TEXT,
    PointMass,
    agent_prefix,
    recorded_agent_model,
)
from mascot_mj.physics.scene import (
    SceneIndex,
    build_spec,
    compile_scene,
    obstacle_name,
    write_scene_xml,
)
from mascot_mj.physics.simulate import Simulator, replay, simulation_report
from mascot_mj.physics.world import AXES, plane_height
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.dynamics import rollout
from mascot_mj.plan.optimise import solve
from mascot_mj.resources import models_dir
from mascot_mj.scenario import resolve
from mascot_mj.scenario.vehicle_kinds import VEHICLES, VehicleKind

STATE_TOLERANCE = 1e-9


def point_scenario(start, *, duration=1.0, steps=20, substeps=1, mass=1.0, max_accel=10.0,
                   obstacles=(), targets=None, costs=None, optimiser=None):
    """A scenario with agents at ``start`` (N, d); d follows from the points."""
    start = np.asarray(start, dtype=float)
    raw = {
        "dimension": start.shape[1],
        "agents": {"count": len(start), "mass": mass, "max_accel": max_accel,
                   "start": {"layout": "points", "points": start.tolist()}},
        "horizon": {"duration": duration, "steps": steps, "substeps": substeps},
        "terminal": {"shape": {"kind": "points",
                               "points": targets or [[0.0] * start.shape[1]]}},
        "obstacles": list(obstacles),
        "costs": costs or {},
        "optimiser": optimiser or {},
    }
    return resolve(raw)


def plan_states(scenario, controls, integrator="semi-implicit"):
    """The optimiser's (contact-free) states (S + 1, N, d) under ``controls``."""
    start = torch.from_numpy(scenario.agents.start)
    x, v = rollout(start, torch.zeros_like(start), torch.from_numpy(controls),
                   dt=scenario.horizon.dt, substeps=scenario.horizon.substeps,
                   integrator=integrator)
    return x.numpy(), v.numpy()


def overlap_bound(model, speed):
    """Largest overlap a soft contact allows for an impact at ``speed`` (m/s)."""
    return speed * model.geom_solref[:, 0].max() / math.e


def lattice(count, dim, spacing):
    """``count`` points of a cubic lattice with the given spacing, (count, dim)."""
    side = math.ceil(count ** (1 / dim))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * dim, indexing="ij"), -1).reshape(-1, dim)
    return spacing * grid[:count].astype(float)


@pytest.mark.parametrize(("count", "dim", "substeps", "mass", "seed"), [
    (1, 2, 1, 1.0, 0), (4, 2, 3, 2.5, 1), (7, 2, 1, 0.3, 2), (3, 3, 1, 1.7, 3), (8, 3, 4, 0.8, 4),
])
def test_contact_free_replay_equals_dynamics(count, dim, substeps, mass, seed):
    rng = np.random.default_rng(seed)
    # 2 m apart, and |u| <= 1 m/s^2 over 1 s moves an agent at most 0.5 m per axis: no contact.
    start = lattice(count, dim, 2.0) + rng.uniform(-0.1, 0.1, (count, dim))
    scenario = point_scenario(start, steps=25, substeps=substeps, mass=mass)
    controls = rng.uniform(-1.0, 1.0, (25, count, dim))
    result = replay(scenario, controls)
    positions, velocities = plan_states(scenario, controls)
    assert not result.contacts.agent_pairs
    assert np.abs(result.positions - positions).max() <= STATE_TOLERANCE
    assert np.abs(result.velocities - velocities).max() <= STATE_TOLERANCE
    np.testing.assert_allclose(result.times, scenario.horizon.times, rtol=0, atol=1e-12)


def contact_scenario():
    """Two agents driven head-on and a third into a box: contacts and the constraint solver."""
    start = [[-0.5, 0.0], [0.5, 0.02], [0.0, 0.6]]
    obstacles = [{"kind": "box", "centre": [0.0, 1.0], "half_size": [0.3, 0.1]}]
    scenario = point_scenario(start, steps=30, substeps=3, obstacles=obstacles)
    rng = np.random.default_rng(7)
    controls = rng.uniform(-1.0, 1.0, (30, 3, 2))
    controls[:, 0, 0] += 5.0
    controls[:, 1, 0] -= 5.0
    controls[:, 2, 1] += 5.0
    return scenario, controls


def test_mj_step_loop_equals_rollout_exactly():
    scenario, controls = contact_scenario()
    model = compile_scene(scenario)
    result = replay(scenario, controls, model=model)
    assert result.contacts.agent_pairs and result.contacts.obstacle_pairs

    data = mujoco.MjData(model)
    # Joint refs are the start, so the default state is the start and qpos is world position.
    positions, velocities = [data.qpos.reshape(3, 2).copy()], [data.qvel.reshape(3, 2).copy()]
    for step in controls:
        data.ctrl[:] = step.ravel()
        for _ in range(scenario.horizon.substeps):
            mujoco.mj_step(model, data)
        positions.append(data.qpos.reshape(3, 2).copy())
        velocities.append(data.qvel.reshape(3, 2).copy())
    assert np.array_equal(positions[0], scenario.agents.start)
    assert np.array_equal(np.array(positions), result.positions)
    assert np.array_equal(np.array(velocities), result.velocities)

    simulator = Simulator(scenario, model=model)
    stepped = [simulator.positions] + [simulator.step(step)[0] for step in controls]
    assert np.array_equal(np.array(stepped), result.positions)
    assert simulator.contacts == result.contacts


def test_forward_euler_drift_is_first_order():
    def drift(steps):
        times = (np.arange(steps) + 0.5) * 2.0 / steps
        # A smooth control law sampled on each grid, so halving h refines the same problem.
        law = np.stack([np.cos(2 * times), np.sin(3 * times)], axis=-1)
        controls = np.stack([law, -0.5 * law], axis=1)
        scenario = point_scenario([[0.0, 0.0], [3.0, 0.0]], duration=2.0, steps=steps)
        forward, _ = plan_states(scenario, controls, integrator="forward-euler")
        return np.abs(replay(scenario, controls).positions - forward).max()

    coarse, fine = drift(40), drift(80)
    assert coarse > 1e-3
    assert 1.7 <= coarse / fine <= 2.3


@pytest.mark.parametrize("obstacle", [
    {"kind": "cylinder", "centre": [0.0, 0.0], "radius": 0.2},
    {"kind": "box", "centre": [0.0, 0.0], "half_size": [0.2, 0.3]},
    {"kind": "cylinder", "centre": [0.0, 0.0], "radius": 0.2, "modelled": False},
    {"kind": "box", "centre": [0.0, 0.0, 0.1], "half_size": [0.2, 0.3, 0.25]},
    {"kind": "sphere", "centre": [0.0, 0.0, 0.0], "radius": 0.2},
], ids=["cylinder", "box", "hidden-cylinder", "box-3d", "sphere-3d"])
def test_obstacles_stop_agents(obstacle):
    dim = len(obstacle["centre"])
    start = np.zeros((1, dim))
    start[0, 0] = -1.0
    scenario = point_scenario(start, duration=1.5, steps=60, substeps=4, obstacles=[obstacle])
    controls = np.zeros((60, 1, dim))
    controls[:, 0, 0] = 3.0
    model = compile_scene(scenario)
    result = replay(scenario, controls, model=model)
    plan, plan_velocities = plan_states(scenario, controls)
    report = simulation_report(scenario, plan, result)

    # Driven straight at the obstacle's centre, the agent's x must stay left of its face.
    face = -(obstacle.get("radius") or obstacle["half_size"][0]) - scenario.agents.radius
    contact = result.contacts.obstacle_pairs[(0, 0)]
    speed = np.linalg.norm(plan_velocities[np.searchsorted(scenario.horizon.times, contact)])
    tolerance = overlap_bound(model, speed)
    assert result.positions[:, 0, 0].max() <= face + tolerance
    assert 0 < result.contacts.max_penetration <= tolerance
    assert report["obstacle_contact_pairs"] == [[0, 0]] and report["agent_contacts"] == 0
    assert report["obstacle_clearance"] >= -tolerance
    assert report["max_deviation"] > 1.0
    # The plan itself passes straight through.
    assert plan[-1, 0, 0] > -face


def test_unmodelled_obstacles_are_hidden_and_optional():
    obstacles = [{"kind": "cylinder", "centre": [0.0, 0.0], "radius": 0.2},
                 {"kind": "box", "centre": [0.0, 1.0], "half_size": [0.2, 0.2],
                  "modelled": False}]
    scenario = point_scenario([[-1.0, 1.0]], duration=1.5, steps=60, obstacles=obstacles)
    full, without = compile_scene(scenario), compile_scene(scenario, include_unmodelled=False)
    names = [obstacle_name(k, o) for k, o in enumerate(scenario.obstacles)]
    assert names == ["obstacle0", "hidden1"]
    hidden = mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_GEOM, "hidden1")
    assert full.geom_rgba[hidden, 3] < 1 and not np.array_equal(
        full.geom_rgba[hidden], full.geom_rgba[mujoco.mj_name2id(full, mujoco.mjtObj.mjOBJ_GEOM,
                                                                 "obstacle0")])
    assert mujoco.mj_name2id(without, mujoco.mjtObj.mjOBJ_GEOM, "hidden1") == -1
    assert SceneIndex.from_model(without, scenario).geom_obstacle.max() == 0

    controls = np.zeros((60, 1, 2))
    controls[:, 0, 0] = 3.0
    assert replay(scenario, controls, model=full).contacts.obstacle_pairs.keys() == {(0, 1)}
    assert not replay(scenario, controls, model=without).contacts.obstacle_pairs


def test_head_on_agents_touch_without_interpenetrating():
    scenario = point_scenario([[-0.5, 0.0], [0.5, 0.0]], steps=50, substeps=4)
    controls = np.zeros((50, 2, 2))
    controls[:, 0, 0], controls[:, 1, 0] = 4.0, -4.0
    model = compile_scene(scenario)
    result = replay(scenario, controls, model=model)
    plan, plan_velocities = plan_states(scenario, controls)
    report = simulation_report(scenario, plan, result)

    contact = result.contacts.agent_pairs[(0, 1)]
    closing = 2 * np.abs(plan_velocities[np.searchsorted(scenario.horizon.times, contact), 0, 0])
    tolerance = overlap_bound(model, closing)
    assert report["agent_contact_pairs"] == [[0, 1]]
    assert report["first_contact_time"] == contact
    assert -tolerance <= report["min_separation"] < 0
    assert result.contacts.max_penetration <= tolerance
    # Contact forces are internal: the mean velocity is the contact-free one.
    np.testing.assert_allclose(result.velocities.mean(axis=1), plan_velocities.mean(axis=1),
                               rtol=0, atol=STATE_TOLERANCE)


def test_mujoco_clips_controls_beyond_ctrlrange():
    scenario = point_scenario([[0.0, 0.0], [2.0, 0.0]], steps=10, max_accel=2.0)
    bound = np.full((10, 2, 2), 2.0)
    beyond = replay(scenario, 3.0 * bound)
    at_bound = replay(scenario, bound)
    inside = replay(scenario, 0.999 * bound)
    assert np.array_equal(beyond.positions, at_bound.positions)
    assert not np.array_equal(inside.positions, at_bound.positions)
    assert (beyond.saturated_steps, at_bound.saturated_steps, inside.saturated_steps) == (10, 10, 0)


def test_optimised_plans_never_reach_the_clip():
    # Far targets, a tight bound and cheap effort: 3 m in 1 s from rest is out of reach of
    # |u| <= 2 m/s^2 (at most 1 m), so the optimum presses every x control against the bound.
    start = [[0.0, 0.0], [0.0, 0.5], [0.0, 1.0]]
    targets = [[3.0, 0.0], [3.0, 0.5], [3.0, 1.0]]
    scenario = point_scenario(start, steps=20, substeps=2, max_accel=2.0, targets=targets,
                             costs={"terminal_shape": 100.0, "terminal_velocity": 0.0,
                                    "effort": 0.01},
                             optimiser={"method": "lbfgs"})
    solution = solve(Problem(scenario), progress=False)
    result = replay(scenario, solution.controls)
    assert solution.converged, solution.stop_reason
    # Within 0.1 % of the bound at every step (the optimiser keeps controls strictly inside it).
    assert np.all(solution.controls[..., 0] > 0.999 * scenario.agents.max_accel)
    assert result.saturated_steps == 0
    report = simulation_report(scenario, solution.positions, result)
    assert report["saturated_steps"] == 0 and report["max_deviation"] <= STATE_TOLERANCE


def roundtrip_scenario():
    obstacles = [
        {"kind": "cylinder", "centre": [1.0, 1.0, 0.3], "radius": 0.15},
        {"kind": "sphere", "centre": [-1.0, 1.0, 0.2], "radius": 0.2, "modelled": False},
        {"kind": "box", "centre": [0.0, -1.0, 0.0], "half_size": [0.3, 0.1, 0.2]},
    ]
    raw = {"dimension": 3, "seed": 5,
           "agents": {"count": 4, "mass": 0.7, "max_accel": 3.3,
                      "start": {"layout": "random", "low": [-0.5, -0.5, 0.0],
                                "high": [0.5, 0.5, 0.4]}},
           # timestep = 1 / 210: not representable in the writer's 6 digits.
           "horizon": {"duration": 1.0, "steps": 30, "substeps": 7},
           "terminal": {"shape": {"kind": "ring", "radius": 1 / 3, "count": 5}},
           "obstacles": obstacles}
    return resolve(raw)


def test_scene_xml_reloads_to_the_same_model(tmp_path):
    scenario = roundtrip_scenario()
    scale = [1.0, 1 / 3, 2.0, 0.9]
    compiled = compile_scene(scenario, mass_scale=scale)
    path = write_scene_xml(scenario, tmp_path / "scene.xml", mass_scale=scale)
    reloaded = mujoco.MjModel.from_xml_path(str(path))

    for size in ("nq", "nv", "nu", "nbody", "ngeom", "ncam", "nlight"):
        assert getattr(reloaded, size) == getattr(compiled, size), size
    for kind, count in ((mujoco.mjtObj.mjOBJ_GEOM, compiled.ngeom),
                        (mujoco.mjtObj.mjOBJ_JOINT, compiled.njnt),
                        (mujoco.mjtObj.mjOBJ_ACTUATOR, compiled.nu)):
        names = [mujoco.mj_id2name(compiled, kind, i) for i in range(count)]
        assert names == [mujoco.mj_id2name(reloaded, kind, i) for i in range(count)]
    assert reloaded.opt.timestep == compiled.opt.timestep == scenario.horizon.timestep
    assert reloaded.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    for array in ("body_mass", "body_pos", "geom_size", "geom_pos", "geom_type", "geom_rgba",
                  "geom_contype", "geom_conaffinity", "geom_condim", "geom_solref", "qpos0",
                  "jnt_axis", "actuator_gear", "actuator_ctrlrange", "actuator_ctrllimited",
                  "cam_pos", "cam_quat"):
        assert np.array_equal(getattr(reloaded, array), getattr(compiled, array)), array

    rng = np.random.default_rng(0)
    controls = rng.uniform(-1.0, 1.0, (30, 4, 3))
    assert np.array_equal(replay(scenario, controls, model=reloaded).positions,
                          replay(scenario, controls, model=compiled).positions)


def attached_agents(scenario, scales) -> mujoco.MjModel:
    """Reference scene: the arena with N copies of agent.xml set up as separate specs and
    joined by ``MjSpec.attach`` (the documented way to compose models; quadratic in N)."""
    spec = mujoco.MjSpec.from_file(str(models_dir() / "arena.xml"))
    frame = spec.worldbody.add_frame()
    d, agents = scenario.dimension, scenario.agents
    for agent, (start, scale) in enumerate(zip(agents.start, scales, strict=True)):
        child = mujoco.MjSpec.from_file(str(models_dir() / "agent.xml"))
        for axis in AXES[d:]:
            child.delete(child.actuator(axis))
            child.delete(child.joint(axis))
        child.body("body").pos = start if d == 3 else [*start, plane_height(scenario)]
        child.body("body").mass = agents.mass * scale
        child.geom("sphere").size[0] = agents.radius
        for axis, coordinate in zip(AXES, start, strict=False):
            child.joint(axis).ref = coordinate
            child.actuator(axis).gear[0] = agents.mass
            child.actuator(axis).ctrlrange = [-agents.max_accel, agents.max_accel]
        spec.attach(child, prefix=agent_prefix(agent), frame=frame)
    return spec.compile()


MODEL_PREFIXES = ("body_", "jnt_", "dof_", "actuator_")


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_scene_agents_equal_attached_copies_of_agent_xml(which):
    scenario = contact_scenario()[0] if which == "planar" else roundtrip_scenario()
    scales = np.linspace(0.5, 2.0, scenario.agents.count)
    built = compile_scene(scenario, mass_scale=scales)
    reference = attached_agents(scenario, scales)
    assert (built.nbody, built.njnt, built.nu) == (reference.nbody, reference.njnt, reference.nu)
    compared = 0
    for field in dir(reference):
        value = getattr(reference, field)
        if not (field.startswith(MODEL_PREFIXES) and isinstance(value, np.ndarray)):
            continue
        ours = getattr(built, field)
        if field.startswith("body_"):
            # Row 0 is the world, which also holds the obstacles and markers, and the geom and
            # BVH addresses of the agents' bodies count those world geoms first.
            ours, value = ours[1:], value[1:]
            if field.endswith("adr"):
                ours, value = ours - ours[0], value - value[0]
        assert np.array_equal(ours, value), field
        compared += 1
    assert compared > 60
    for kind, count in ((mujoco.mjtObj.mjOBJ_BODY, reference.nbody),
                        (mujoco.mjtObj.mjOBJ_JOINT, reference.njnt),
                        (mujoco.mjtObj.mjOBJ_ACTUATOR, reference.nu)):
        assert ([mujoco.mj_id2name(built, kind, i) for i in range(count)]
                == [mujoco.mj_id2name(reference, kind, i) for i in range(count)])
    # Agent geoms, row by row (the built scene also has obstacles and markers).
    for agent in range(scenario.agents.count):
        name = agent_prefix(agent) + "sphere"
        ours, theirs = built.geom(name), reference.geom(name)
        for field in ("type", "size", "contype", "conaffinity", "condim", "solref", "solimp",
                      "friction", "margin", "gap", "priority", "rgba", "group",
                      "pos", "quat", "bodyid"):
            assert np.array_equal(getattr(ours, field), getattr(theirs, field)), (name, field)


def test_thousand_agent_scene_replays_a_plan_exactly():
    start = lattice(1000, 2, 0.5)
    scenario = point_scenario(start, steps=4, substeps=2)
    model = compile_scene(scenario)
    assert model.nbody == 1001 and model.nu == 2000
    # |u| <= 1 m/s^2 over 1 s moves an agent at most 0.5 m per axis: 0.5 m apart, radius
    # 0.05, and the same direction for neighbours keep the agents apart.
    controls = np.tile(np.random.default_rng(3).uniform(-1.0, 1.0, (4, 1, 2)), (1, 1000, 1))
    result = replay(scenario, controls, model=model)
    positions, velocities = plan_states(scenario, controls)
    assert not result.contacts.agent_pairs
    assert np.abs(result.positions - positions).max() <= STATE_TOLERANCE
    assert np.abs(result.velocities - velocities).max() <= STATE_TOLERANCE


def test_scene_layout_follows_the_scenario():
    scenario = roundtrip_scenario()
    model = compile_scene(scenario, mass_scale=2.0)
    index = SceneIndex.from_model(model, scenario)
    agents = scenario.agents
    bodies = model.geom_bodyid[index.geom_agent >= 0]
    np.testing.assert_array_equal(model.body_mass[bodies], 2.0 * agents.mass)
    np.testing.assert_array_equal(model.geom_size[index.geom_agent >= 0, 0], agents.radius)
    actuators = index.agents.actuators
    np.testing.assert_array_equal(model.actuator_gear[actuators, 0], agents.mass)
    np.testing.assert_array_equal(model.actuator_ctrlrange[actuators],
                                  np.broadcast_to([-agents.max_accel, agents.max_accel],
                                                  (*actuators.shape, 2)))
    assert model.opt.gravity.tolist() == [0.0, 0.0, 0.0]
    assert model.vis.global_.offwidth == 1920 and model.vis.global_.offheight == 1080
    for camera in ("top", "perspective"):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) >= 0
    # Floor and markers never collide; agents and obstacles share a contact bit.
    visual = (index.geom_agent < 0) & (index.geom_obstacle < 0)
    assert visual.sum() == 1 + len(scenario.terminal.shape.points)
    assert not (model.geom_contype[visual] | model.geom_conaffinity[visual]).any()
    physical = ~visual
    assert (model.geom_contype[physical] & model.geom_conaffinity[physical]).all()

    planar = point_scenario([[0.3, -0.2], [1.0, 1.0]])
    data = mujoco.MjData(compile_scene(planar))
    mujoco.mj_forward(data.model, data)
    geoms = SceneIndex.from_model(data.model, planar).geom_agent >= 0
    np.testing.assert_array_equal(data.geom_xpos[geoms][:, :2], planar.agents.start)
    np.testing.assert_array_equal(data.geom_xpos[geoms][:, 2], plane_height(planar))


def test_simulator_forces_and_mass_mismatch():
    scenario = point_scenario([[0.0, 0.0], [2.0, 0.0]], steps=10, substeps=3, mass=0.5)
    dt = scenario.horizon.dt
    controls = np.array([[1.0, -2.0], [0.5, 0.0]])
    forces = np.array([[0.0, 0.25], [-0.1, 0.0]])
    nominal = Simulator(scenario)
    _, velocities = nominal.step(controls, forces=forces)
    np.testing.assert_allclose(velocities, dt * (controls + forces / 0.5), rtol=0, atol=1e-12)
    assert nominal.time == pytest.approx(dt)

    # The motors keep the nominal gear: twice the mass, half the acceleration.
    heavy = Simulator(scenario, model=compile_scene(scenario, mass_scale=[2.0, 1.0]))
    _, velocities = heavy.step(controls)
    np.testing.assert_allclose(velocities, dt * controls * [[0.5], [1.0]], rtol=0, atol=1e-12)

    heavy.reset(positions=[[1.0, 1.0], [3.0, 1.0]], velocities=[[0.1, 0.0], [0.0, 0.0]])
    assert heavy.time == 0.0
    np.testing.assert_array_equal(heavy.positions, [[1.0, 1.0], [3.0, 1.0]])
    np.testing.assert_array_equal(heavy.velocities, [[0.1, 0.0], [0.0, 0.0]])


def test_report_is_json_and_uses_the_plan_measure():
    scenario, controls = contact_scenario()
    plan, _ = plan_states(scenario, controls)
    result = replay(scenario, controls)
    report = simulation_report(scenario, plan, result)
    assert json.loads(json.dumps(report, allow_nan=False)) == report
    problem = Problem(scenario)
    expected = problem.terminal_match(problem.tensor(result.positions[-1])).cost.item()
    assert report["terminal_shape_emd"] == pytest.approx(expected, rel=1e-12)
    deviation = np.linalg.norm(result.positions - plan, axis=-1).max()
    assert report["max_deviation"] == pytest.approx(deviation, rel=1e-12)
    assert report["agent_contacts"] == 1 and report["obstacle_contacts"] == 1
    assert report["wall_seconds"] > 0


@pytest.mark.parametrize(("call", "argument"), [
    (lambda s: replay(s, np.zeros((5, 2, 3))), "controls"),
    (lambda s: replay(s, np.full((5, 2, 2), np.nan)), "controls"),
    (lambda s: replay(s, np.zeros((0, 2, 2))), "controls"),
    (lambda s: Simulator(s).step(np.zeros((2, 2)), forces=np.zeros(2)), "forces"),
    (lambda s: Simulator(s).reset(positions=np.zeros((3, 2))), "positions"),
    (lambda s: build_spec(s, mass_scale=[1.0, -1.0]), "mass_scale"),
    (lambda s: simulation_report(s, np.zeros((3, 2, 2)), replay(s, np.zeros((5, 2, 2)))),
     "plan_positions"),
])
def test_bad_input_names_the_argument(call, argument):
    scenario = point_scenario([[0.0, 0.0], [1.0, 0.0]], steps=5)
    with pytest.raises(ValueError, match=argument):
        call(scenario)


#: Compiled contact parameters of every geom that collides, as models/collider.xml sets them:
#: condim 1, MuJoCo's default solref, solimp, friction, margin, gap and priority.
COLLIDER_CONTACT = {"contype": 1, "conaffinity": 1, "condim": 1, "solref": [0.02, 1.0],
                    "solimp": [0.9, 0.95, 0.001, 0.5, 2.0], "friction": [1.0, 0.005, 0.0001],
                    "margin": 0.0, "gap": 0.0, "priority": 0}


def test_every_colliding_geom_compiles_to_the_collider_contact_parameters():
    """The same compiled values on MuJoCo 4.0 (solmix on each geom) and 4.1 (solmix a global
    option): agents, the three obstacle kinds (one of them unmodelled) and a collidable floor."""
    obstacles = [{"kind": "sphere", "centre": [3.0, 0.0, 1.0], "radius": 0.3},
                 {"kind": "cylinder", "centre": [-3.0, 0.0, 0.0], "radius": 0.2},
                 {"kind": "box", "centre": [0.0, 3.0, 1.0], "half_size": [0.2, 0.3, 0.4],
                  "modelled": False}]
    scenario = point_scenario([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], obstacles=obstacles,
                              targets=[[0.0, 0.0, 1.0]])
    scenario = resolve({**scenario.config, "arena": {"ground": True}})
    model = compile_scene(scenario)
    index = SceneIndex.from_model(model, scenario)
    colliding = np.flatnonzero((index.geom_agent >= 0) | (index.geom_obstacle >= 0))
    colliding = [*colliding, index.floor]
    assert len(colliding) == 2 + 3 + 1
    for field, value in COLLIDER_CONTACT.items():
        compiled = getattr(model, f"geom_{field}")[colliding]
        np.testing.assert_array_equal(compiled, np.broadcast_to(value, compiled.shape), field)
    # How two geoms' parameters mix: the mean, in either release's own terms.
    if hasattr(model, "geom_solmix"):
        np.testing.assert_array_equal(model.geom_solmix[colliding], 1.0)
    else:
        assert model.opt.solmix == mujoco.mjtSolMix.mjSOLMIX_AVERAGE


def test_floor_and_markers_do_not_collide_without_ground():
    scenario = point_scenario([[0.0, 0.0], [1.0, 0.0]], targets=[[0.0, 0.0], [1.0, 1.0]])
    model = compile_scene(scenario)
    index = SceneIndex.from_model(model, scenario)
    inert = np.flatnonzero((index.geom_agent < 0) & (index.geom_obstacle < 0))
    assert len(inert) == 1 + 2  # the floor and two markers
    assert not model.geom_contype[inert].any() and not model.geom_conaffinity[inert].any()


@dataclasses.dataclass(frozen=True, eq=False)
class ForceDrivenPointMass(PointMass):
    """A point mass whose motors take forces (gear 1), so commands are scaled by the mass: a
    different MJCF and a different command map, the same physics as :class:`PointMass`."""

    name = "force-driven-point-mass"
    help = "a point mass whose motors take forces"
    mass: float = 1.0

    @classmethod
    def add_to(cls, spec, scenario, mass_scales):
        super().add_to(spec, scenario, mass_scales)
        mass, bound = scenario.agents.mass, scenario.agents.max_accel
        for actuator in spec.actuators:
            actuator.gear[0] = 1.0
            actuator.ctrlrange = [-mass * bound, mass * bound]

    @classmethod
    def locate(cls, model, scenario):
        return dataclasses.replace(super().locate(model, scenario), mass=scenario.agents.mass)

    def command(self, data, accelerations):
        super().command(data, self.mass * np.asarray(accelerations))

    def open_loop_controls(self, model, accelerations):
        return self.mass * super().open_loop_controls(model, accelerations)


@pytest.fixture
def force_driven():
    AGENT_MODELS.register(ForceDrivenPointMass)
    yield ForceDrivenPointMass
    AGENT_MODELS.unregister(ForceDrivenPointMass.name)


@pytest.fixture
def force_driven_kind(force_driven):
    """The force-driven model declared as a vehicle kind too, so ``agents.model`` can name it."""
    VEHICLES.register(force_driven)
    yield force_driven
    VEHICLES.unregister(force_driven.name)


def test_every_vehicle_kind_has_its_mujoco_model():
    for name, kind in VEHICLES.items():
        assert issubclass(AGENT_MODELS[name], kind), name


def test_agents_model_chooses_the_scene_s_vehicle(force_driven_kind):
    # Reference: the model a scene records (the MJCF custom text) is the one the scenario names.
    scenario = point_scenario([[0.0, 0.0], [1.0, 0.5]])
    chosen = dataclasses.replace(scenario, agents=dataclasses.replace(
        scenario.agents, model=force_driven_kind.name))
    model = compile_scene(chosen)
    assert recorded_agent_model(model) is force_driven_kind
    np.testing.assert_array_equal(model.actuator_gear[:, 0], 1.0)
    assert recorded_agent_model(compile_scene(scenario)) is PointMass


def test_a_vehicle_kind_without_a_model_is_refused_by_name():
    scenario = point_scenario([[0.0, 0.0], [1.0, 0.5]])

    class Boat(VehicleKind):
        name, help = "boat", "declared without a MuJoCo model"

    VEHICLES.register(Boat)
    try:
        with pytest.raises(ValueError, match="agents.model 'boat' has no MuJoCo agent model"):
            compile_scene(dataclasses.replace(scenario, agents=dataclasses.replace(
                scenario.agents, model="boat")))
    finally:
        VEHICLES.unregister("boat")


def test_a_registered_agent_model_builds_replays_and_steps_as_its_physics_says(force_driven):
    # Reference: the default point mass; the force-driven one differs only in how a command
    # reaches MuJoCo, so both must move alike to rounding.
    scenario = point_scenario([[0.0, 0.0], [1.0, 0.5]], steps=12, substeps=3, mass=2.5,
                              max_accel=4.0)
    rng = np.random.default_rng(3)
    controls = rng.uniform(-5.0, 5.0, size=(12, 2, 2))  # some beyond max_accel: saturated
    model = compile_scene(scenario, agent_model=force_driven)
    assert isinstance(SceneIndex.from_model(model, scenario).agents, force_driven)
    np.testing.assert_array_equal(model.actuator_gear[:, 0], 1.0)
    reference = replay(scenario, controls)
    driven = replay(scenario, controls, model=model)
    np.testing.assert_allclose(driven.positions, reference.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(driven.velocities, reference.velocities, rtol=0, atol=1e-12)
    assert driven.saturated_steps == reference.saturated_steps > 0
    stepped, plain = Simulator(scenario, model=model), Simulator(scenario)
    for control in controls:
        np.testing.assert_allclose(stepped.step(control)[0], plain.step(control)[0],
                                   rtol=0, atol=1e-12)


def test_a_scene_records_its_agent_model(force_driven):
    scenario = point_scenario([[0.0, 0.0], [1.0, 0.5]])
    default = compile_scene(scenario)
    assert type(SceneIndex.from_model(default, scenario).agents) is PointMass
    spec = build_spec(scenario, agent_model=force_driven)
    assert spec.to_xml().count(f'name="{MODEL_TEXT}" data="{force_driven.name}"') == 1
    model = spec.compile()
    AGENT_MODELS.unregister(force_driven.name)
    try:
        with pytest.raises(ValueError, match="force-driven-point-mass.*not registered"):
            SceneIndex.from_model(model, scenario)
    finally:
        AGENT_MODELS.register(force_driven)


def test_a_point_mass_never_turns():
    scenario = point_scenario([[0.0, 0.0], [1.0, 0.5], [0.5, 1.0]])
    model = compile_scene(scenario)
    agents = SceneIndex.from_model(model, scenario).agents
    qpos = np.random.default_rng(0).normal(size=(7, model.nq))
    quaternions = agents.orientations(qpos)
    assert quaternions.shape == (7, 3, 4)
    np.testing.assert_array_equal(quaternions, np.broadcast_to([1.0, 0.0, 0.0, 0.0], (7, 3, 4)))


def test_a_replay_in_chunks_equals_one_rollout(make_scenario, monkeypatch):
    """The replay rolls out in chunks of control steps to bound memory; chunking changes
    nothing, contacts included (agents pushed into each other and into an obstacle)."""
    from mascot_mj.scenario import memory

    scenario = make_scenario({
        "agents": {"count": 6, "radius": 0.08, "start": {
            "layout": "grid", "rows": 2, "cols": 3, "spacing": 0.2}},
        "horizon": {"duration": 1.0, "steps": 12, "substeps": 5},
        "obstacles": [{"kind": "cylinder", "centre": [0.4, 0.0], "radius": 0.1}]})
    controls = np.random.default_rng(3).normal(scale=4.0, size=(12, 6, 2))
    whole = replay(scenario, controls)
    monkeypatch.setattr(memory, "REPLAY_CHUNK_BYTES", 1)  # one control step a chunk
    chunked = replay(scenario, controls)
    assert whole.contacts.agent_pairs  # the case has contacts to compare
    for field in ("positions", "velocities", "times"):
        np.testing.assert_allclose(getattr(chunked, field), getattr(whole, field),
                                   rtol=0, atol=1e-9)
    assert chunked.contacts.agent_pairs.keys() == whole.contacts.agent_pairs.keys()
    assert chunked.contacts.separation.summary() == pytest.approx(
        whole.contacts.separation.summary(), abs=1e-9)


def test_a_replay_keeps_no_finished_chunk_alive(make_scenario, monkeypatch):
    """When a chunk starts, only the one before it is still held (by the loop's variables): the
    replay keeps only its control instants of earlier chunks, so its memory does not grow
    with the show's length."""
    import gc
    import weakref

    from mascot_mj.physics import simulate
    from mascot_mj.scenario import memory

    scenario = make_scenario({"horizon": {"duration": 1.0, "steps": 8, "substeps": 5}})
    controls = np.random.default_rng(4).normal(size=(8, scenario.agents.count, 2))
    rolled_out, chunks, alive = simulate._rolled_out, [], []

    def tracked(*arguments):
        gc.collect()
        alive.append(sum(chunk() is not None for chunk in chunks))
        result = rolled_out(*arguments)
        chunks.append(weakref.ref(result[1].base))
        return result

    monkeypatch.setattr(simulate, "_rolled_out", tracked)
    monkeypatch.setattr(memory, "REPLAY_CHUNK_BYTES", 1)  # one control step a chunk
    replay(scenario, controls)
    assert len(chunks) == 8
    assert alive == [0] + [1] * 7
