"""The MuJoCo scene of a scenario: agents, obstacles and reference markers on the arena.

The agents are those of the scenario's agent model (:mod:`mascot_mj.physics.agent_models`),
their elements named with the prefix ``agent<i>/``; the model says how their state and
actuators map to the plan's positions, velocities and accelerations.

Obstacles are static world geoms named ``obstacle<k>``, or ``hidden<k>`` (translucent red) for
those the optimiser does not model, ``k`` being the index in ``scenario.obstacles``.

The scene of a shipped scenario, one slide joint and one motor per agent and axis:

>>> from mascot_mj.scenario import load_scenario
>>> scenario = load_scenario("split")
>>> model = compile_scene(scenario)
>>> model.nq == model.nu == scenario.agents.count * scenario.dimension
True
>>> model.opt.timestep == scenario.horizon.timestep
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import mujoco
import numpy as np

from mascot_mj.physics.agent_models import (
    AgentModel,
    record_agent_model,
    recorded_agent_model,
    scenario_agent_model,
)
from mascot_mj.physics.world import to_world
from mascot_mj.resources import models_dir
from mascot_mj.scenario import Obstacle, Scenario
from mascot_mj.scenario.obstacles import OBSTACLES

#: Up to this many agents a scene keeps MuJoCo's automatic arena size (507 MiB at 1000).
ARENA_AUTOMATIC_AGENTS = 2000
#: MuJoCo arena (``<size memory>``) per agent beyond that: a contact and its constraint rows
#: take a few kB, so this holds every agent touching the floor and a neighbour at once.
ARENA_BYTES_PER_AGENT = 64 * 2 ** 10
#: The MJCF default class (models/collider.xml) that sets the contact parameters of every
#: geom that collides: agents, obstacles and a collidable floor.
COLLIDER_CLASS = "collider"

#: Height of a 2D scene's cylinders and boxes, in agent radii (only their footprint matters).
PILLAR_HEIGHT_RADII = 4.0

#: Geom group of the reference markers, so a viewer can toggle them.
MARKER_GROUP = 2
#: Geom group of obstacles (and the floor): ray casts that sense obstacles
#: (:mod:`mascot_mj.physics.sensing`) select it only; agents are group 1 (models/agent.xml).
#: Both are drawn by default.
OBSTACLE_GROUP = 0

OBSTACLE_RGBA = (0.45, 0.45, 0.5, 1.0)
HIDDEN_RGBA = (0.9, 0.15, 0.1, 0.45)
#: Reference markers: small dark translucent dots, so that an agent (opaque, coloured, twice
#: the size) covers the marker it reaches and is never mistaken for one.
MARKER_RGBA = (0.05, 0.05, 0.05, 0.55)
MARKER_RADIUS_FRACTION = 0.5

#: Margin around the scene's bounding box when framing the cameras.
CAMERA_MARGIN = 1.2
PERSPECTIVE_ELEVATION = math.radians(50.0)


def obstacle_name(index: int, obstacle: Obstacle) -> str:
    """Geom name of ``scenario.obstacles[index]``: ``obstacle<k>`` or ``hidden<k>``."""
    return f"{'obstacle' if obstacle.modelled else 'hidden'}{index}"


def _mass_scales(scenario: Scenario, mass_scale) -> np.ndarray:
    count = scenario.agents.count
    scales = np.ones(count) if mass_scale is None else np.asarray(mass_scale, dtype=float)
    if scales.ndim == 0:
        scales = np.full(count, scales)
    if scales.shape != (count,) or not np.all(np.isfinite(scales)) or np.any(scales <= 0):
        raise ValueError(f"mass_scale must be a positive number or {count} positive numbers "
                         f"(one per agent), got {mass_scale!r}")
    return scales


def _obstacle_geometry(scenario: Scenario, obstacle: Obstacle, heights: tuple[float, float]
                       ) -> tuple[mujoco.mjtGeom, list[float], np.ndarray]:
    """MuJoCo type, size and world position of an obstacle; ``heights`` is the scene's z range."""
    if scenario.dimension == 2:  # planar obstacles are pillars a few agent radii tall
        heights = (0.0, PILLAR_HEIGHT_RADII * scenario.agents.radius)
    geom = OBSTACLES[obstacle.kind].geom(obstacle, centre=to_world(scenario, obstacle.centre),
                                         heights=heights)
    return getattr(mujoco.mjtGeom, f"mjGEOM_{geom.type.upper()}"), geom.size, geom.pos


def scene_bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """World bounding box, low (3,) and high (3,), of starts, markers and obstacles.

    Obstacles unbounded along an axis count by their extent along the others: in 3D a cylinder
    is made as tall as this box.
    """
    radius = scenario.agents.radius
    formations = [keyframe.placed_shape.points for keyframe in scenario.keyframes]
    points = to_world(scenario, np.concatenate([scenario.agents.start, *formations]))
    lows, highs = [points.min(axis=0) - radius], [points.max(axis=0) + radius]
    for obstacle in scenario.obstacles:
        centre = to_world(scenario, obstacle.centre)
        extent = OBSTACLES[obstacle.kind].half_extents(obstacle)
        if scenario.dimension == 2:  # the plane has no height
            extent = np.append(extent, 0.0)
        lows.append(centre - extent)
        highs.append(centre + extent)
    return np.min(lows, axis=0), np.max(highs, axis=0)


def _frame_cameras(spec: mujoco.MjSpec, low: np.ndarray, high: np.ndarray) -> None:
    centre = (low + high) / 2
    top, perspective = spec.camera("top"), spec.camera("perspective")
    half = CAMERA_MARGIN * (high - low)[:2].max() / 2
    distance = half / math.tan(math.radians(top.fovy) / 2)
    # Orientations as quaternions, replacing the arena's xyaxes, which would take precedence.
    for camera in (top, perspective):
        camera.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
    top.pos = [centre[0], centre[1], high[2] + distance]
    top.quat = [1, 0, 0, 0]
    # Looking at the centre from -y, raised by the elevation angle; the camera looks along -z.
    cos, sin = math.cos(PERSPECTIVE_ELEVATION), math.sin(PERSPECTIVE_ELEVATION)
    perspective.pos = centre + distance * np.array([0.0, -cos, sin])
    rotation = np.array([[1, 0, 0], [0, sin, -cos], [0, cos, sin]], dtype=float)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rotation.ravel())
    perspective.quat = quat


def build_spec(scenario: Scenario, *, include_unmodelled: bool = True,
               mass_scale: float | np.ndarray | None = None,
               agent_model: type[AgentModel] | None = None) -> mujoco.MjSpec:
    """Assemble the MuJoCo scene of a scenario.

    Parameters
    ----------
    scenario : Scenario
        Agents, horizon (the timestep), obstacles and terminal shape.
    include_unmodelled : bool
        Add the obstacles the optimiser does not know about (``modelled = false``).
    mass_scale : float or np.ndarray, optional
        True mass / nominal mass, one number or (N,) per agent; the motors keep the nominal
        gear, so a scale other than one is a model mismatch. Default 1.
    agent_model : type[AgentModel], optional
        The vehicle of every agent, a registered
        :class:`~mascot_mj.physics.agent_models.AgentModel`; default the scenario's
        ``agents.model``.
        The scene records it, so :meth:`SceneIndex.from_model` finds the agents again.

    Returns
    -------
    mujoco.MjSpec
        The uncompiled scene; :func:`compile_scene` compiles it.
    """
    scales = _mass_scales(scenario, mass_scale)
    spec = mujoco.MjSpec.from_file(str(models_dir() / "arena.xml"))
    spec.modelname = scenario.name
    # MuJoCo's own arena size grows faster than the agent count and cannot be allocated at
    # 10 000 agents.
    if scenario.agents.count > ARENA_AUTOMATIC_AGENTS:
        spec.memory = ARENA_BYTES_PER_AGENT * scenario.agents.count
    spec.option.timestep = scenario.horizon.timestep
    low, high = scene_bounds(scenario)
    spec.geom("floor").pos = [0.0, 0.0, 0.0 if scenario.dimension == 2 or scenario.ground
                              else low[2]]
    _frame_cameras(spec, low, high)

    vehicle = scenario_agent_model(scenario) if agent_model is None else agent_model
    vehicle.add_to(spec, scenario, scales)
    record_agent_model(spec, vehicle)

    collider = spec.find_default(COLLIDER_CLASS)
    if scenario.ground:
        _collidable_floor(spec.geom("floor"), collider)
    for index, obstacle in enumerate(scenario.obstacles):
        if not (obstacle.modelled or include_unmodelled):
            continue
        kind, size, pos = _obstacle_geometry(scenario, obstacle, (low[2], high[2]))
        spec.worldbody.add_geom(
            default=collider, name=obstacle_name(index, obstacle), type=kind, size=size,
            pos=pos, rgba=OBSTACLE_RGBA if obstacle.modelled else HIDDEN_RGBA,
            group=OBSTACLE_GROUP)

    for j, point in enumerate(to_world(scenario, scenario.terminal.placed_shape.points)):
        spec.worldbody.add_geom(
            name=f"marker{j}", type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[MARKER_RADIUS_FRACTION * scenario.agents.radius, 0, 0], pos=point,
            rgba=MARKER_RGBA,
            contype=0, conaffinity=0, group=MARKER_GROUP)
    return spec


def _collidable_floor(floor: mujoco.MjsGeom, collider: mujoco.MjsDefault) -> None:
    """Give the visual floor the collider class's contact bits (``arena.ground``; its other
    contact parameters are the class's already, arena.xml): agents then land on it, and an agent
    driven into it is stopped by a soft contact that
    :class:`~mascot_mj.physics.simulate.ContactLog` counts."""
    floor.contype, floor.conaffinity = collider.geom.contype, collider.geom.conaffinity


def compile_scene(scenario: Scenario, *, include_unmodelled: bool = True,
                  mass_scale: float | np.ndarray | None = None,
                  agent_model: type[AgentModel] | None = None) -> mujoco.MjModel:
    """Compiled :func:`build_spec` (same options)."""
    return build_spec(scenario, include_unmodelled=include_unmodelled, mass_scale=mass_scale,
                      agent_model=agent_model).compile()


def write_scene_xml(scenario: Scenario, path: str | Path, *, include_unmodelled: bool = True,
                    mass_scale: float | np.ndarray | None = None) -> Path:
    """Write the scene as a self-contained MJCF file that reloads to the same model."""
    spec = build_spec(scenario, include_unmodelled=include_unmodelled, mass_scale=mass_scale)
    spec.compile()
    path = Path(path)
    path.write_text(exact_xml(spec), encoding="utf-8")
    return path


#: MJCF elements rewritten by :func:`exact_xml`, and the MjSpec finder of each by name.
_FINDERS = {"body": "body", "joint": "joint", "geom": "geom", "camera": "camera",
            "light": "light", "general": "actuator", "motor": "actuator"}
#: Attributes of ``<inertial>`` that the spec keeps on the body under other names.
_INERTIAL_FIELDS = {"pos": "ipos", "diaginertia": "inertia"}


def _number(value: np.floating) -> str:
    # str() of a numpy scalar is the shortest text that parses back to the same value.
    text = str(value)
    return text[:-2] if text.endswith(".0") else text


def _refine_numbers(element: ElementTree.Element, source, renamed: dict[str, str]) -> None:
    for attribute, text in element.attrib.items():
        value = getattr(source, renamed.get(attribute, attribute), None)
        if value is None or np.asarray(value).dtype.kind != "f":
            continue
        try:
            written = np.array(text.split(), dtype=float)
        except ValueError:
            continue
        # MuJoCo omits trailing unused entries (a sphere's size is one number).
        exact = np.atleast_1d(value)[:len(written)]
        # Refine only values the writer rounded; it resolves some fields (alternative
        # orientations) itself, and those it wrote are the truth.
        if np.allclose(exact, written, rtol=1e-5, atol=1e-6):
            element.set(attribute, " ".join(_number(v) for v in exact))


def exact_xml(spec: mujoco.MjSpec) -> str:
    """``spec.to_xml()`` with the floating-point attributes written exactly.

    MuJoCo's XML writer keeps 6 significant digits, so a random start position or a timestep
    such as 2/300 would reload about 1e-7 off and a replay from the file would differ from the
    plan. Every number of a named body, joint, geom, camera, light,
    actuator, of ``<inertial>`` and of ``<option>`` is rewritten from the (compiled) spec with
    Python's shortest round-trip representation.
    """
    root = ElementTree.fromstring(spec.to_xml())
    for element in root.iter():
        if element.tag == "option":
            _refine_numbers(element, spec.option, {})
        finder = _FINDERS.get(element.tag)
        if finder is None or "name" not in element.attrib:
            continue
        source = getattr(spec, finder)(element.attrib["name"])
        _refine_numbers(element, source, {})
        for inertial in element.findall("inertial") if element.tag == "body" else ():
            _refine_numbers(inertial, source, _INERTIAL_FIELDS)
    ElementTree.indent(root)
    return ElementTree.tostring(root, encoding="unicode") + "\n"


@dataclass(frozen=True)
class SceneIndex:
    """Where the agents and the obstacles are in a compiled scene.

    Attributes
    ----------
    agents : AgentModel
        The scenario's agents located in the model: their state, actuators and geoms.
    geom_agent : np.ndarray
        (ngeom,) agent of each geom, -1 for geoms that are not agents.
    geom_obstacle : np.ndarray
        (ngeom,) index in ``scenario.obstacles`` of each geom, -1 for non-obstacles.
    floor : int
        Geom id of the floor (agents collide with it only with ``arena.ground``).
    """

    agents: AgentModel
    geom_agent: np.ndarray
    geom_obstacle: np.ndarray
    floor: int = -1

    @classmethod
    def from_model(cls, model: mujoco.MjModel, scenario: Scenario) -> SceneIndex:
        """Look the agents and obstacles of ``scenario`` up by name in ``model``."""
        agents = recorded_agent_model(model).locate(model, scenario)
        geom_agent = np.full(model.ngeom, -1)
        geom_agent[agents.geoms] = np.arange(len(agents.geoms))
        geom_obstacle = np.full(model.ngeom, -1)
        for k, obstacle in enumerate(scenario.obstacles):
            # Absent when the scene was built without the unmodelled obstacles.
            geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, obstacle_name(k, obstacle))
            if geom >= 0:
                geom_obstacle[geom] = k
        return cls(agents=agents, geom_agent=geom_agent, geom_obstacle=geom_obstacle,
                   floor=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor"))
