"""Scenario files: load a TOML problem, validate every field, resolve defaults.

A scenario is a plain frozen object of numpy arrays and numbers; ``Scenario.config`` holds the
resolved TOML (every default filled in) so that a run can write it beside its outputs and reload
exactly the same problem.

A shipped scenario, loaded by name:

>>> from mascot_mj.scenario import load_scenario
>>> scenario = load_scenario("split")
>>> scenario.agents.start.shape, scenario.terminal.shape.weights.tolist()
((25, 2), [0.4, 0.6])
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mascot_mj.errors import MascotError, ScenarioError
from mascot_mj.resources import offscreen_buffer, scenario_path
from mascot_mj.scenario import feasibility, memory
from mascot_mj.scenario.disturbance_kinds import DISTURBANCES
from mascot_mj.scenario.fields import MAX_MAGNITUDE, MAX_POINTS, Field
from mascot_mj.scenario.geometry import closest_pair, surface_distances_np
from mascot_mj.scenario.layouts import LAYOUTS
from mascot_mj.scenario.model import check_value, resolve_table
from mascot_mj.scenario.obstacles import OBSTACLES, Obstacle
from mascot_mj.scenario.schema import (
    KEYFRAME_FIELDS,
    LINE_SEARCHES,
    MIN_FRAME_PIXELS,
    SCHEMA,
    cost_fields,
    layout_fields,
    shape_fields,
    tagged_lists,
    transport_fields,
)
from mascot_mj.scenario.shape_kinds import SHAPES, Shape
from mascot_mj.scenario.vehicle_kinds import VEHICLES


@dataclass(frozen=True)
class Disturbance:
    """A simulation-only disturbance (:mod:`mascot_mj.scenario.disturbance_kinds`): its
    ``kind``, the ``agents`` (K,) it acts on, and ``params``, the kind's fields (force in N,
    times in s, ...)."""

    kind: str
    agents: np.ndarray
    params: dict = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class Agents:
    """``start`` (N, d) positions; agents start at rest. ``model`` names the vehicle
    (:data:`~mascot_mj.scenario.vehicle_kinds.VEHICLES`) MuJoCo simulates for each agent."""

    count: int
    radius: float
    mass: float
    max_accel: float
    model: str
    start: np.ndarray


@dataclass(frozen=True)
class Horizon:
    """The ``[horizon]`` table: ``duration`` (s) in ``steps`` control steps of ``substeps``
    simulator steps each; ``integrator`` is the optimiser's dynamics (``"semi-implicit"``,
    MuJoCo's Euler, or ``"forward-euler"``, the paper's)."""

    duration: float
    steps: int
    substeps: int
    integrator: str

    @property
    def dt(self) -> float:
        """Control step, s."""
        return self.duration / self.steps

    @property
    def timestep(self) -> float:
        """Simulator step, s."""
        return self.dt / self.substeps

    @property
    def times(self) -> np.ndarray:
        """Times of the S + 1 states, (S + 1,)."""
        return np.arange(self.steps + 1) * self.dt


@dataclass(frozen=True)
class Terminal:
    """The ``[terminal]`` table: the target ``shape`` and its ``placement``, ``"absolute"`` or
    ``"mean"`` (matched mean-centred, the agents' mean aimed at ``mean_target`` (d,))."""

    shape: Shape
    placement: str
    mean_target: np.ndarray

    @property
    def placed_shape(self) -> Shape:
        """The shape where the agents must end: with ``placement = "mean"`` it is matched
        mean-centred, so it is placed with its weighted centroid on ``mean_target``."""
        if self.placement == "mean":
            return Shape(self.shape.points - self.shape.centroid + self.mean_target,
                         self.shape.weights)
        return self.shape


@dataclass(frozen=True)
class Keyframe(Terminal):
    """A formation reached at ``time`` (s, control step ``step``) and held still for ``hold`` s
    (``hold_steps`` control steps). The last keyframe of a scenario is its terminal shape."""

    time: float
    hold: float
    step: int
    hold_steps: int


@dataclass(frozen=True)
class Safety:
    """Show limits: distances and altitudes in m, speeds in m/s, acceleration in m/s^2.

    ``min_altitude`` and ``max_altitude`` are None when unbounded; ``margin`` is the fraction
    inside each limit where the optimiser's penalties begin; ``max_formation_error`` (m) bounds
    how far an agent may be from its place in a keyframe formation; ``allow_dense_formations``
    lets keyframes denser than ``min_distance`` load.
    """

    min_distance: float
    max_speed_xy: float
    max_speed_z: float
    max_accel: float
    min_altitude: float | None
    max_altitude: float | None
    margin: float
    max_formation_error: float = math.inf
    allow_dense_formations: bool = False


@dataclass(frozen=True)
class Video:
    """How a run's videos are rendered (``[video]``): camera, frame size in pixels, frames per
    second, trail length in s, multisamples per pixel, and which videos
    (:data:`~mascot_mj.scenario.schema.VIDEO_KINDS`)."""

    camera: str
    width: int
    height: int
    fps: float
    trail: float
    samples: int
    videos: tuple[str, ...]


@dataclass(frozen=True)
class Running:
    """The ``[running]`` table: the ``shape`` the mean-centred path is matched to, and
    ``normalise`` (``"box"``: positions and references divided by their bounding box's largest
    side)."""

    shape: Shape
    normalise: str


class Costs:
    """The ``[costs]`` table: every registered cost term's weight and options, as attributes
    (``costs.effort``); frozen, compared by value.

    >>> costs = Costs(effort=1.0, congestion=0.0)
    >>> costs.replace(effort=2.0).effort, costs.effort
    (2.0, 1.0)
    """

    __slots__ = ("_values",)

    def __init__(self, **values: float):
        object.__setattr__(self, "_values", dict(values))

    def __getattr__(self, name: str) -> float:
        if name.startswith("_"):  # also before __init__ ran (copy, pickle)
            raise AttributeError(name)
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(f"no cost field {name!r}; known: "
                                 f"{', '.join(self._values)}") from None

    def __setattr__(self, name: str, value) -> None:
        raise AttributeError("Costs is frozen; use replace()")

    def __eq__(self, other) -> bool:
        return isinstance(other, Costs) and self._values == other._values

    def __hash__(self) -> int:
        return hash(tuple(self._values.items()))

    def __repr__(self) -> str:
        return "Costs(" + ", ".join(f"{k}={v!r}" for k, v in self._values.items()) + ")"

    def replace(self, **changes: float) -> Costs:
        """A copy with ``changes``; each must name a known field."""
        unknown = set(changes) - set(self._values)
        if unknown:
            raise AttributeError(f"no cost field {sorted(unknown)[0]!r}")
        return Costs(**{**self._values, **changes})

    def as_dict(self) -> dict[str, float]:
        """The values by field name."""
        return dict(self._values)

    def __reduce__(self):
        return _costs, (self._values,)


def _costs(values: dict[str, float]) -> Costs:
    return Costs(**values)


@dataclass(frozen=True)
class OptimiserOptions:
    """The ``[optimiser]`` table: the ``method`` (``"lbfgs"``, ``"gd"`` or ``"adam"``), its
    iteration cap, step and stopping rules (:func:`~mascot_mj.plan.optimise.solve`), how limits
    are held (``constraints``, :mod:`mascot_mj.plan.constraints`), the torch
    ``device``, ``dtype`` and ``threads``, and the ``initial`` controls."""

    method: str
    iterations: int
    learning_rate: float
    decay: float
    ftol: float
    xtol: float
    gtol: float
    line_search: str
    history_size: int
    inner_iterations: int
    preconditioner: str
    plans: str
    constraints: str
    constraint_tolerance: float
    device: str
    dtype: str
    initial: str
    threads: int


@dataclass(frozen=True)
class TransportOptions:
    """Solver of the running shape plans (:mod:`mascot_mj.plan.transport`: a name in its
    ``SOLVERS``) and that solver's ``options`` (Sinkhorn: ``blur`` in m, ``scaling``)."""

    solver: str = "exact"
    options: dict = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class TrackingOptions:
    """The closed loop of :mod:`mascot_mj.physics.track`; gains in 1/s^2 and 1/s, threshold in m."""

    mode: str
    threshold: float
    min_interval: int
    max_resolves: int
    every: int
    iterations: int
    position_gain: float
    velocity_gain: float
    latency: str | float
    sense_obstacles: bool
    sensing_range: float
    sensing_rays: int
    discovered_obstacle_weight: float
    solve_budget: float | None = None
    horizon: float | None = None


@dataclass(frozen=True)
class Scenario:
    """A resolved MASCOT problem.

    ``config`` is the resolved TOML the loader read it from; :meth:`document` is what a run
    writes beside its outputs.
    """

    name: str
    description: str
    seed: int
    dimension: int
    agents: Agents
    horizon: Horizon
    terminal: Terminal
    running: Running
    costs: Costs
    obstacles: tuple[Obstacle, ...]
    optimiser: OptimiserOptions
    tracking: TrackingOptions
    disturbances: tuple[Disturbance, ...]
    keyframes: tuple[Keyframe, ...]
    safety: Safety | None
    ground: bool
    config: dict
    video: Video
    transport: TransportOptions = TransportOptions()

    def document(self) -> dict:
        """The resolved TOML of this scenario: ``config``, with every table a typed object
        holds written from that object (the agents' scalars, ``horizon``, ``costs``,
        ``optimiser``, ``transport``, ``tracking``, ``safety``, ``video``, ``arena``), so a
        scenario changed with ``dataclasses.replace`` records what it plans; it loads again to
        the same values. Start layouts, shapes and the lists stay as ``config`` states them."""
        document = dict(self.config)
        agents = {key: value for key, value in vars(self.agents).items() if key != "start"}
        typed = {"agents": agents, "horizon": vars(self.horizon),
                 "costs": self.costs.as_dict(), "optimiser": vars(self.optimiser),
                 "tracking": vars(self.tracking)}
        if self.safety is not None:
            typed["safety"] = vars(self.safety)
        for key, values in typed.items():
            document[key] = _synced(self.config[key], values)
        # A scenario file without [video] resolves to none; one is written once it differs.
        if "video" in self.config or self.video != resolve_video({}):
            document["video"] = {**vars(self.video), "videos": list(self.video.videos)}
        document["transport"] = {"solver": self.transport.solver, **self.transport.options}
        document["arena"] = {**self.config.get("arena", {}), "ground": self.ground}
        return document

    @cached_property
    def formations(self) -> dict:
        """:func:`~mascot_mj.scenario.feasibility.formations` of this scenario, assessed once
        (the loader's check and the plan report read it)."""
        return feasibility.formations(self)

    @property
    def modelled_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles the optimiser knows about."""
        return tuple(o for o in self.obstacles if o.modelled)

    @property
    def altitude_bounds(self) -> tuple[float | None, float | None]:
        """Lowest and highest centre z an agent may take (3D), None where unbounded: the floor
        plus the radius with ``arena.ground``, and ``safety.min_altitude`` / ``max_altitude``."""
        low = self.agents.radius if self.ground else None
        high = None
        if self.safety is not None:
            if self.safety.min_altitude is not None:
                low = max(low or 0.0, self.safety.min_altitude)
            high = self.safety.max_altitude
        return low, high


def _synced(table: dict, values: dict) -> dict:
    """``table`` with the values of ``values`` (in the table's key order, new keys after), unset
    (None) values left out, as the loader leaves them out."""
    merged = {key: values.get(key, table[key]) for key in table}
    merged.update((key, value) for key, value in values.items() if key not in merged)
    return {key: value for key, value in merged.items() if value is not None}


# ---------------------------------------------------------------------------------------------
# Field validation


def _resolve_kind(raw: Any, kinds: dict[str, dict[str, Field]], path: str, dim: int,
                  *, key: str = "kind", common: dict[str, Field] | None = None) -> dict:
    if not isinstance(raw, dict):
        raise ScenarioError(path, f"expected a table, got {raw!r}")
    kind = raw.get(key)
    if kind not in kinds:
        raise ScenarioError(f"{path}.{key}", f"must be one of {', '.join(kinds)}; got {kind!r}")
    resolved = resolve_table(raw, {**kinds[kind], **(common or {})}, path, dim, extra=(key,))
    return resolved


def _resolve_list(raw: dict, name: str, dim: int) -> list[dict]:
    """The tables of the tagged list ``[[name]]``, each validated against its kind."""
    tables = raw.get(name, [])
    if not isinstance(tables, list):
        raise ScenarioError(name, f"expected an array of tables: [[{name}]]")
    kinds, common = tagged_lists()[SCHEMA[name]]
    return [_resolve_kind(table, kinds, f"{name}[{i}]", dim, common=common)
            for i, table in enumerate(tables)]


# ---------------------------------------------------------------------------------------------
# Building typed objects


def _build_shape(table: dict, path: str) -> Shape:
    return SHAPES[table["kind"]].build(table, path)


def _check_start(start: np.ndarray, radius: float, obstacles: tuple[Obstacle, ...]) -> None:
    if len(start) > 1:
        i, j, distance = closest_pair(start)
        gap = distance - 2.0 * radius
        if gap < 0:
            raise ScenarioError("agents.start", f"agents {i} and {j} overlap "
                                                f"(surface gap {gap:.3g} m); increase the "
                                                "spacing or reduce agents.radius")
    if obstacles:
        clearance = surface_distances_np(start, obstacles, radius)
        agent, index = np.unravel_index(np.argmin(clearance), clearance.shape)
        if clearance[agent, index] < 0:
            raise ScenarioError(f"obstacles[{index}]", f"agent {agent} starts inside it (surface "
                                                       f"gap {clearance[agent, index]:.3g} m); "
                                                       "move the obstacle or the agents")


def resolve(raw: dict, *, name: str = "scenario", base_dir: str | Path | None = None
            ) -> Scenario:
    """Validate a parsed TOML document and build the :class:`Scenario`.

    ``base_dir`` is where relative ``points_file`` paths are found (default the working
    directory). Tables are checked in a fixed order: the first invalid field is the one named.

    Raises
    ------
    ScenarioError
        On the first invalid field, naming it.
    """
    raw = _extended(raw, base_dir=base_dir)
    top = {k: v for k, v in SCHEMA.items() if isinstance(v, Field)}
    tables = [k for k, v in SCHEMA.items() if not isinstance(v, Field)]
    config = resolve_table(raw, top, "", 2, extra=tuple(tables))
    dim = config["dimension"]
    config.setdefault("name", name)
    raw = _inline_point_files(raw, dim, base_dir)
    agents = _resolve_agents(raw, dim)
    horizon = resolve_table(raw.get("horizon", {}), SCHEMA["horizon"], "horizon", dim)
    keyframes, keyframe_tables = _show_keyframes(raw, horizon, dim)
    raw = _with_keyframe_terminal(raw)
    terminal, running = _resolve_targets(raw, dim)
    costs = resolve_table(raw.get("costs", {}), cost_fields(), "costs", dim)
    optimiser = resolve_table(raw.get("optimiser", {}), SCHEMA["optimiser"], "optimiser", dim)
    _check_device(optimiser["device"])
    _check_line_search(optimiser["method"], optimiser["line_search"])
    transport = _resolve_transport(raw.get("transport", {}), dim)
    obstacle_tables = _resolve_list(raw, "obstacles", dim)
    _check_size(agents, horizon, terminal, running, costs, optimiser, obstacle_tables, dim,
                keyframe_tables=keyframe_tables)
    obstacles = tuple(_build_obstacle(o, f"obstacles[{i}]") for i, o in enumerate(obstacle_tables))
    start = LAYOUTS[agents["start"]["layout"]].positions(
        agents["start"], count=agents["count"], seed=config["seed"], radius=agents["radius"])
    _check_start(start, agents["radius"], obstacles)
    terminal_part, running_part = _build_targets(
        terminal, running, costs, shape=keyframes[-1].shape if keyframes else None)
    tracking = _resolve_tracking(raw, horizon, agents, obstacles, costs, dim)
    disturbance_tables = _resolve_list(raw, "disturbances", dim)
    disturbances = tuple(_build_disturbance(table, f"disturbances[{i}]", agents["count"],
                                            horizon["duration"])
                         for i, table in enumerate(disturbance_tables))
    config.update(agents=agents, horizon=horizon, terminal=terminal, running=running,
                  costs=costs, optimiser=optimiser, tracking=tracking, transport=transport)
    for key, listed in (("obstacles", obstacle_tables), ("disturbances", disturbance_tables),
                        ("keyframes", keyframe_tables)):
        if listed:
            config[key] = listed
    if keyframe_tables:  # a show's formations are its keyframes, the last one the terminal
        del config["terminal"]
    keyframes = keyframes or (Keyframe(
        terminal_part.shape, terminal_part.placement, terminal_part.mean_target,
        time=horizon["duration"], hold=0.0, step=horizon["steps"], hold_steps=0),)
    safety, ground = _show_limits(raw, config, start, agents["radius"], keyframes)
    scenario = _assemble(raw, config, start=start, obstacles=obstacles,
                         disturbances=disturbances, keyframes=keyframes, terminal=terminal_part,
                         running=running_part, safety=safety, ground=ground)
    _check_whole(scenario)
    return scenario


def _check_whole(scenario: Scenario) -> None:
    """Refuse what only the whole scenario shows: a limit its vehicle cannot honour, a
    formation that cannot be planned, a show's take-off closer than its minimum distance."""
    VEHICLES[scenario.agents.model].check(
        vars(scenario.agents), dimension=scenario.dimension,
        timestep=scenario.horizon.timestep, safety=scenario.config.get("safety"))
    scenario.formations  # noqa: B018 - raises for a formation that cannot be planned
    if scenario.safety is not None:
        _check_start_spacing(scenario.agents.start, scenario.safety)


def _assemble(raw: dict, config: dict, *, start: np.ndarray, obstacles: tuple[Obstacle, ...],
              disturbances: tuple[Disturbance, ...], keyframes: tuple[Keyframe, ...],
              terminal: Terminal, running: Running, safety: Safety | None, ground: bool
              ) -> Scenario:
    """The :class:`Scenario` of the resolved ``config`` and the objects built from it (its
    ``[video]`` table is resolved here, and recorded when the document has one)."""
    video = resolve_video(raw.get("video", {}))
    if "video" in raw:
        config["video"] = {**vars(video), "videos": list(video.videos)}
    agents, transport = config["agents"], config["transport"]
    return Scenario(
        name=config["name"], description=config["description"], seed=config["seed"],
        dimension=config["dimension"], agents=Agents(
            agents["count"], agents["radius"], agents["mass"], agents["max_accel"],
            agents["model"], start),
        horizon=Horizon(**config["horizon"]), terminal=terminal, running=running,
        costs=Costs(**config["costs"]), obstacles=obstacles,
        optimiser=OptimiserOptions(**config["optimiser"]),
        tracking=TrackingOptions(**config["tracking"]), disturbances=disturbances,
        keyframes=keyframes, safety=safety, ground=ground, config=config, video=video,
        transport=TransportOptions(transport["solver"], {
            key: value for key, value in transport.items() if key != "solver"}))


def _resolve_agents(raw: dict, dim: int) -> dict:
    """The ``[agents]`` table, its ``start`` layout resolved against the layout's fields."""
    agents_schema = {k: v for k, v in SCHEMA["agents"].items() if isinstance(v, Field)}
    agents = resolve_table(raw.get("agents", {}), agents_schema, "agents", dim,
                             extra=("start",))
    if "start" not in agents:
        *others, last = LAYOUTS.names()
        raise ScenarioError("agents.start", f"required table is missing (layout = "
                                            f"{', '.join(others)} or {last})")
    agents["start"] = _resolve_kind(agents["start"], layout_fields(), "agents.start", dim,
                                    key="layout")
    return agents


def _resolve_targets(raw: dict, dim: int) -> tuple[dict, dict]:
    """The ``[terminal]`` and ``[running]`` tables, their shapes resolved against their kinds."""
    terminal_schema = {k: v for k, v in SCHEMA["terminal"].items() if isinstance(v, Field)}
    terminal = resolve_table(raw.get("terminal", {}), terminal_schema, "terminal", dim,
                               extra=("shape",))
    if "shape" not in terminal:
        raise ScenarioError("terminal.shape", "required table is missing (kind = "
                                              + ", ".join(SHAPES.names()) + ")")
    terminal["shape"] = _resolve_kind(terminal["shape"], shape_fields(), "terminal.shape", dim)
    running_schema = {k: v for k, v in SCHEMA["running"].items() if isinstance(v, Field)}
    running = resolve_table(raw.get("running", {}), running_schema, "running", dim,
                              extra=("shape",))
    if "shape" in running:
        running["shape"] = _resolve_kind(running["shape"], shape_fields(), "running.shape", dim)
    return terminal, running


def _check_size(agents: dict, horizon: dict, terminal: dict, running: dict, costs: dict,
                optimiser: dict, obstacle_tables: list[dict], dim: int, *,
                keyframe_tables: list[dict]) -> None:
    """Refuse, before anything is built, a problem beyond the machine's memory, shapes of too
    many points, or reaches beyond the magnitudes a scenario may hold."""
    _check_memory(agents, horizon, terminal, running, costs, optimiser, obstacle_tables, dim,
                  keyframe_points=max((_declared_points(table["shape"])
                                       for table in keyframe_tables[:-1]), default=0),
                  show=bool(keyframe_tables))
    for section, table in (("terminal", terminal), ("running", running)):
        if "shape" in table:
            _check_points(table["shape"], f"{section}.shape")
    reach = agents["max_accel"] * horizon["duration"] ** 2 / 2
    if reach > MAX_MAGNITUDE:
        raise ScenarioError("horizon.duration", f"agents could travel max_accel T^2 / 2 = "
                                                f"{reach:.3g} m, beyond {MAX_MAGNITUDE:g} m (so "
                                                "squared distances stay finite in float32); "
                                                "shorten the horizon or lower agents.max_accel")


def _build_targets(terminal: dict, running: dict, costs: dict, *, shape: Shape | None = None
                   ) -> tuple[Terminal, Running]:
    """The terminal target (shape, placement, mean target) and the running target; ``shape`` is
    the terminal shape where it is already built (a show's last keyframe)."""
    shape = _build_shape(terminal["shape"], "terminal.shape") if shape is None else shape
    if terminal["placement"] == "mean" and costs["terminal_mean"] == 0:
        raise ScenarioError("costs.terminal_mean", 'placement = "mean" leaves the agents\' '
                                                   "position free; set terminal_mean > 0")
    if terminal["placement"] == "absolute" and "mean_target" in terminal:
        raise ScenarioError("terminal.mean_target", 'only applies with placement = "mean"')
    mean_target = np.asarray(terminal.get("mean_target", shape.centroid), dtype=float)
    running_shape = (_build_shape(running["shape"], "running.shape") if "shape" in running
                     else shape)
    return (Terminal(shape, terminal["placement"], mean_target),
            Running(running_shape, running["normalise"]))


def _resolve_tracking(raw: dict, horizon: dict, agents: dict, obstacles: tuple[Obstacle, ...],
                      costs: dict, dim: int) -> dict:
    """The ``[tracking]`` table, whose defaults derive from the horizon, agents, obstacles and
    costs."""
    context = {"horizon.dt": horizon["duration"] / horizon["steps"],
               "agents.max_accel": agents["max_accel"], "agents.radius": agents["radius"],
               "obstacles.unmodelled": any(not o.modelled for o in obstacles),
               **{f"costs.{key}": value for key, value in costs.items()}}
    tracking = resolve_table(raw.get("tracking", {}), SCHEMA["tracking"], "tracking", dim,
                               context=context)
    _check_latency(tracking["latency"], horizon)
    return tracking


def check_video_fields(raw: dict, *, name: Callable[[str], str]) -> dict:
    """The ``[video]`` fields given in ``raw``, each checked against its schema field, frame
    sizes also even (H.264) and within the arena's offscreen buffer. ``name(key)`` is how an
    error names a field (``video.width`` in a scenario, ``--width`` on the command line)."""
    fields = SCHEMA["video"]
    checked = {}
    for key, value in raw.items():
        if key not in fields:
            raise ScenarioError(name(key), f"unknown field; known fields here: "
                                           f"{', '.join(fields)}")
        checked[key] = check_value(fields[key], value, name(key), 0)
    _check_frame_sizes(checked, name)
    return checked


def _check_frame_sizes(table: dict, name: Callable[[str], str]) -> None:
    for key, limit in zip(("width", "height"), offscreen_buffer(), strict=True):
        if key in table and (table[key] % 2 or table[key] > limit):
            raise ScenarioError(name(key), f"must be an even number of pixels from "
                                           f"{MIN_FRAME_PIXELS} to {limit} (the arena's "
                                           f"offscreen buffer; H.264 needs even sizes), got "
                                           f"{table[key]}")


def resolve_video(raw: Any) -> Video:
    """The ``[video]`` table as :class:`Video`, defaults filled."""
    table = resolve_table(raw, SCHEMA["video"], "video", 0)
    _check_frame_sizes(table, lambda key: f"video.{key}")
    return Video(**table)


def _resolve_transport(raw: Any, dim: int) -> dict:
    """The ``[transport]`` table: ``solver`` and that solver's options only (another solver's
    options are refused, naming the solver they belong to)."""
    from mascot_mj.plan.transport import SOLVERS  # plan imports this package

    transport = resolve_table(raw, transport_fields(), "transport", dim)
    solver = SOLVERS[transport["solver"]]
    for key in raw:
        if key != "solver" and key not in solver.options:
            owner = next(name for name, cls in SOLVERS.items() if key in cls.options)
            raise ScenarioError(f"transport.{key}", f'only applies with solver = "{owner}"; '
                                                    f'remove it or set transport.solver = '
                                                    f'"{owner}"')
    # The resolved config is written next to every run and must load again.
    resolved = {"solver": solver.name, **{key: transport[key] for key in solver.options}}
    solver.check(resolved)
    return resolved


def _build_disturbance(table: dict, path: str, count: int, duration: float) -> Disturbance:
    agents = table.get("agents", list(range(count)))
    for i, agent in enumerate(agents):
        if agent >= count:
            raise ScenarioError(f"{path}.agents[{i}]", f"agent {agent} does not exist "
                                                       f"(agents.count = {count})")
    kind = DISTURBANCES[table["kind"]]
    kind.check(table, path, duration=duration)
    return Disturbance(kind=kind.name, agents=np.asarray(agents, dtype=int),
                       params={key: table[key] for key in kind.fields if key in table})


def _build_obstacle(table: dict, path: str) -> Obstacle:
    return OBSTACLES[table["kind"]].build(table, path)


def _check_device(device: str) -> None:
    """Only devices the optimiser runs on: cpu, and cuda where torch can use it."""
    try:
        parsed = torch.device(device)
    except RuntimeError:
        raise ScenarioError("optimiser.device", f"{device!r} is not a torch device; use cpu, "
                                                "cuda or cuda:N") from None
    if parsed.type == "meta":
        raise ScenarioError("optimiser.device", "'meta' tensors have shapes but no data, so "
                                                "nothing can be computed on them; use cpu or cuda")
    if parsed.type not in ("cpu", "cuda"):
        raise ScenarioError("optimiser.device", f"{device!r} is not supported: the optimiser "
                                                "runs on cpu or cuda (mps has no float64, other "
                                                "backends are untested); use cpu or cuda")
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise ScenarioError("optimiser.device", f"{device!r} requested but this torch has no "
                                                "usable CUDA device; use cpu")
    if parsed.type == "cuda" and (parsed.index or 0) >= torch.cuda.device_count():
        raise ScenarioError("optimiser.device", f"{device!r}: this machine has "
                                                f"{torch.cuda.device_count()} CUDA device(s), "
                                                "numbered from 0")


def _declared_points(table: dict) -> int:
    """How many points a resolved shape table will build, as its kind reads them."""
    return SHAPES[table["kind"]].declared_points(table)


def _check_points(table: dict, path: str, *, before: int = 0) -> int:
    """Refuse a shape table that declares more than :data:`MAX_POINTS` points, or that brings
    the ``before`` points of the shapes already read beyond it, before any is built; returns
    the new total."""
    count = _declared_points(table)
    field = next((f"{path}.{key}" for key in ("points", "rows", "count") if key in table),
                 path)
    if count > MAX_POINTS:
        raise ScenarioError(field, f"declares {count} points, more than the {MAX_POINTS} a shape "
                                   "may have (each is matched to every agent at every step of "
                                   "the solve); use fewer points")
    if before + count > MAX_POINTS:
        raise ScenarioError(path, f"brings the keyframes' points to {before + count}, more than "
                                  f"the {MAX_POINTS} a show may have in all; use fewer points "
                                  "or fewer keyframes")
    return before + count


def _check_memory(agents: dict, horizon: dict, terminal: dict, running: dict, costs: dict,
                  optimiser: dict, obstacles: list[dict], dim: int, *,
                  keyframe_points: int = 0, show: bool = False) -> None:
    """Refuse a problem whose estimated peak memory exceeds what the machine has.

    ``keyframe_points`` is the most points of one of a show's keyframes before the last (the
    terminal shape); ``show`` whether the scenario has ``[[keyframes]]``.
    """
    from mascot_mj.plan.terms import COST_TERMS  # plan imports this package

    terminal_points = _declared_points(terminal["shape"])
    size = memory.ProblemSize(
        agents=agents["count"], terminal_points=terminal_points,
        running_points=(_declared_points(running.get("shape", terminal["shape"]))
                        if costs["running_shape"] > 0 else 0),
        steps=horizon["steps"], substeps=horizon["substeps"], dimension=dim,
        dtype_bytes=8 if optimiser["dtype"] == "float64" else 4,
        obstacles=sum(1 for table in obstacles if table["modelled"]),
        costed=tuple(name for name, value in costs.items() if name in COST_TERMS and value > 0),
        # L-BFGS stores at most one curvature pair per iteration.
        method=optimiser["method"],
        history_size=min(optimiser["history_size"], optimiser["iterations"]),
        keyframe_points=keyframe_points, show=show)
    parts = memory.peak_bytes(size)
    limit = memory.available_bytes(optimiser["device"])
    if limit is None or parts["total"] <= limit:
        return
    largest = max((key for key in parts if key != "total"), key=parts.get)
    shape_field = "running.shape" if size.running_points else "terminal.shape"
    field = {"controls": "horizon.steps" if size.steps > size.agents else "agents.count",
             "terminal": "keyframes" if keyframe_points else "terminal.shape",
             "running": "running.shape",
             "assignment": shape_field, "obstacle": "obstacles",
             "replay": "horizon.substeps" if size.substeps > 1 else "horizon.steps",
             }.get(largest, f"costs.{largest}" if largest in COST_TERMS else "agents.count")
    raise ScenarioError(field, f"the problem needs about {memory.describe(parts['total'])} of "
                               f"memory (N = {size.agents} agents, M = {terminal_points} "
                               f"points, S = {size.steps} steps, {size.substeps} substeps; "
                               f"most for {largest}, {memory.describe(parts[largest])}) but "
                               f"{optimiser['device']} has {memory.describe(limit)}; reduce "
                               "agents.count, the number of points, horizon.steps or "
                               "horizon.substeps")


def _check_latency(latency: str | float, horizon: dict) -> None:
    """Refuse a modelled ``tracking.latency`` shorter than one physics step: a compute time no
    simulator step can resolve is a slip of units (ms for s), and the loop would still delay each
    re-solve by a whole control step."""
    timestep = horizon["duration"] / (horizon["steps"] * horizon["substeps"])
    if isinstance(latency, float) and 0 < latency < timestep:
        control = horizon["duration"] / horizon["steps"]
        raise ScenarioError("tracking.latency", f"{latency:g} s is shorter than one physics step "
                                                f"(horizon.duration / (steps x substeps) = "
                                                f"{timestep:g} s) and would still delay each "
                                                f"re-solve by a control step ({control:g} s); "
                                                "give it in seconds, or 0 or \"none\" for an "
                                                "immediate take-over")


def _check_line_search(method: str, line_search: str) -> None:
    if line_search not in LINE_SEARCHES[method]:
        raise ScenarioError("optimiser.line_search", f"{line_search!r} does not apply to method "
                            f"{method!r}; use one of {', '.join(LINE_SEARCHES[method])}")


def apply_overrides(raw: dict, overrides: dict) -> dict:
    """Copy of ``raw`` with dotted keys (``{"optimiser.iterations": 50}``) set."""
    document = {key: dict(value) if isinstance(value, dict) else value
                for key, value in raw.items()}
    for dotted, value in overrides.items():
        table = document
        *parents, leaf = dotted.split(".")
        for parent in parents:
            table[parent] = dict(table.get(parent, {}))
            table = table[parent]
        table[leaf] = value
    return document


def load_scenario(source: str | Path, *, overrides: dict | None = None) -> Scenario:
    """Load a scenario by shipped name (see ``mascot-mj list``) or by path to a TOML file.

    ``overrides`` maps dotted field names to values applied before validation, so the resolved
    config records them.
    """
    path = scenario_path(source)
    return resolve(apply_overrides(_read_document(path), overrides or {}), name=path.stem,
                   base_dir=path.parent)


def _read_document(path: Path) -> dict:
    """The TOML document of the scenario file ``path``.

    Raises
    ------
    ScenarioError
        Naming the file, when it is not valid TOML, not text, unreadable or nested too deeply.
    """
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError("", f"{path}: not valid TOML ({error})") from None
    except UnicodeDecodeError:
        raise ScenarioError("", f"{path}: not a text file; expected TOML") from None
    except OSError as error:
        raise ScenarioError("", f"{path}: cannot be read ({error.strerror or error}); check "
                            "its permissions") from None
    except RecursionError:
        raise ScenarioError("", f"{path}: arrays or tables nested too deeply to parse; a "
                            "scenario needs at most a few levels") from None


# ---------------------------------------------------------------------------------------------
# Shows: keyframes, text / sphere / points-file shapes, ground and safety limits

#: How far (in control steps) a keyframe time may sit off the control grid.
STEP_TOLERANCE = 1e-6


def _inline_point_files(raw: dict, dim: int, base_dir: str | Path | None) -> dict:
    """``raw`` with every shape that reads a file (a points-file) replaced by what it reads, so
    the resolved scenario (written beside a run) holds the points and reloads without it."""
    def inlined(table: Any, path: str) -> Any:
        kind = SHAPES[table["kind"]] if isinstance(table, dict) and table.get(
            "kind") in SHAPES else None
        if kind is None or not kind.external:
            return table
        resolved = resolve_table(table, kind.fields, path, dim, extra=("kind",))
        return kind.inline(resolved, path, dim=dim, base_dir=base_dir)

    document = dict(raw)
    for section in ("terminal", "running"):
        if isinstance(raw.get(section), dict) and "shape" in raw[section]:
            document[section] = {**raw[section],
                                 "shape": inlined(raw[section]["shape"], f"{section}.shape")}
    if isinstance(raw.get("keyframes"), list):
        document["keyframes"] = [
            {**frame, "shape": inlined(frame["shape"], f"keyframes[{i}].shape")}
            if isinstance(frame, dict) and "shape" in frame else frame
            for i, frame in enumerate(raw["keyframes"])]
    return document


def _extended(raw: dict, *, base_dir: str | Path | None, chain: tuple[Path, ...] = ()
              ) -> dict:
    """``raw`` merged into the scenario it ``extends`` (recursively), as :data:`SCHEMA`'s
    ``extends`` field describes; ``raw`` itself when it extends none. The base's point files are
    read relative to the base's own folder."""
    if not isinstance(raw, dict) or raw.get("extends") is None:
        return raw
    name = check_value(SCHEMA["extends"], raw["extends"], "extends", 0)
    local = Path(base_dir or ".") / name
    try:
        path = (local if local.is_file() else scenario_path(name)).resolve()
    except MascotError as error:
        raise ScenarioError("extends", str(error)) from None
    if path in chain:
        raise ScenarioError("extends", f"{path} extends itself (through "
                                       f"{' -> '.join(p.name for p in chain)}); break the cycle")
    base = _extended(_read_document(path), base_dir=path.parent, chain=(*chain, path))
    dimension = base.get("dimension", 2)
    if isinstance(dimension, int) and not isinstance(dimension, bool):
        base = _inline_point_files(base, dimension, path.parent)
    own = {key: value for key, value in raw.items() if key != "extends"}
    inherited = {key: value for key, value in base.items() if key not in ("name", "description")}
    return _amended(inherited, own)


def _amended(base: dict, changes: dict) -> dict:
    """``base`` with ``changes``: tables merged field by field, except a shape or a start
    layout (a table with ``kind`` or ``layout``), which replaces the base's whole, as any other
    value does."""
    merged = dict(base)
    for key, value in changes.items():
        if (isinstance(value, dict) and isinstance(base.get(key), dict)
                and not {"kind", "layout"} & set(value)):
            merged[key] = _amended(base[key], value)
        else:
            merged[key] = value
    return merged


def _with_keyframe_terminal(raw: dict) -> dict:
    """A show gives its terminal formation as its last keyframe: the terminal table is built from
    it (and checked as any terminal), and the show's keyframes come from
    :func:`_show_keyframes`."""
    if "keyframes" not in raw:
        return raw
    if "terminal" in raw:
        raise ScenarioError("terminal", "a show with [[keyframes]] ends in its last keyframe; "
                                        "remove [terminal]")
    last = raw["keyframes"][-1]
    terminal = {key: last[key] for key in ("placement", "mean_target", "shape") if key in last}
    return {**raw, "terminal": terminal}


def _on_step(value: float, dt: float, path: str) -> int:
    steps = value / dt
    if abs(steps - round(steps)) > STEP_TOLERANCE:
        raise ScenarioError(path, f"{value:g} s is not a multiple of horizon.dt = {dt:g} s; "
                                  "put it on a control step")
    return int(round(steps))


def _show_keyframes(raw: dict, horizon: dict, dim: int
                    ) -> tuple[tuple[Keyframe, ...], list[dict]]:
    """The keyframes of a show and their resolved tables; empty without ``[[keyframes]]`` (the
    loader then makes the terminal shape the one keyframe at T)."""
    if "keyframes" not in raw:
        return (), []
    frames = raw["keyframes"]
    if not isinstance(frames, list) or not frames or not all(isinstance(frame, dict)
                                                             for frame in frames):
        raise ScenarioError("keyframes", "expected a non-empty array of tables: [[keyframes]]")
    costs = resolve_table(raw.get("costs", {}), cost_fields(), "costs", dim)
    duration = horizon["duration"]
    dt = duration / horizon["steps"]
    keyframes, tables = [], []
    previous_end, previous, total = 0.0, "the start", 0
    for i, frame in enumerate(frames):
        path = f"keyframes[{i}]"
        table = resolve_table(frame, KEYFRAME_FIELDS, path, dim, extra=("shape",))
        if "shape" not in table:
            raise ScenarioError(f"{path}.shape", "required table is missing (kind = points, "
                                                 "ring, text, sphere, ...)")
        table["shape"] = _resolve_kind(table["shape"], shape_fields(), f"{path}.shape", dim)
        total = _check_points(table["shape"], f"{path}.shape", before=total)
        time, hold = table["time"], table["hold"]
        if time <= previous_end:
            raise ScenarioError(f"{path}.time", f"{time:g} s must come after {previous} "
                                                f"({previous_end:g} s); list keyframes in order")
        if time + hold > duration * (1 + 1e-12):
            field = "hold" if time <= duration else "time"
            raise ScenarioError(f"{path}.{field}", f"time + hold = {time + hold:g} s is beyond "
                                                   f"horizon.duration = {duration:g} s")
        shape = _build_shape(table["shape"], f"{path}.shape")
        placement = table["placement"]
        if placement == "mean" and costs["terminal_mean"] == 0:
            raise ScenarioError("costs.terminal_mean", f'{path} has placement = "mean", which '
                                                       "leaves the agents' position free; set "
                                                       "terminal_mean > 0")
        if placement == "absolute" and "mean_target" in table:
            raise ScenarioError(f"{path}.mean_target", 'only applies with placement = "mean"')
        keyframes.append(Keyframe(
            shape, placement, np.asarray(table.get("mean_target", shape.centroid), dtype=float),
            time=time, hold=hold, step=_on_step(time, dt, f"{path}.time"),
            hold_steps=_on_step(hold, dt, f"{path}.hold")))
        tables.append(table)
        previous_end, previous = time + hold, f"the end of keyframes[{i}]"
    return tuple(keyframes), tables


def _check_start_spacing(start: np.ndarray, safety: Safety) -> None:
    """Refuse a start (take-off) layout whose agents are closer than ``safety.min_distance``,
    unless dense formations are allowed: the show would break its own limit before it moves."""
    if len(start) < 2 or safety.allow_dense_formations:
        return
    i, j, closest = closest_pair(start)
    if closest < safety.min_distance - 1e-9 * max(1.0, safety.min_distance):
        raise ScenarioError("agents.start", f"agents {i} and {j} start "
                                            f"{closest:.3g} m apart, closer than "
                                            f"safety.min_distance = {safety.min_distance:g} m; "
                                            "spread the start layout, lower "
                                            "safety.min_distance or set "
                                            "safety.allow_dense_formations = true")


def _show_limits(raw: dict, config: dict, start: np.ndarray, radius: float,
                 keyframes: tuple[Keyframe, ...]) -> tuple[Safety | None, bool]:
    """``[safety]`` (None when absent) and ``arena.ground``, checked against the start and the
    keyframe formations."""
    dim = config["dimension"]
    arena = resolve_table(raw.get("arena", {}), SCHEMA["arena"], "arena", dim)
    config["arena"] = arena
    safety = None
    if "safety" in raw:
        agents = config["agents"]
        vehicle, size = VEHICLES[agents["model"]], {"mass": agents["mass"],
                                                    "radius": agents["radius"]}
        table = resolve_table(raw["safety"], SCHEMA["safety"], "safety", dim, context={
            "vehicle.speed_bound": vehicle.speed_bound(**size),
            "vehicle.acceleration_bound": vehicle.acceleration_bound(**size)})
        low, high = table.get("min_altitude"), table.get("max_altitude")
        if low is not None and high is not None and low >= high:
            raise ScenarioError("safety.max_altitude", f"must exceed min_altitude = {low:g} m")
        if dim == 2 and (low is not None or high is not None):
            raise ScenarioError("safety.min_altitude" if low is not None else
                                "safety.max_altitude", "altitude bounds only apply in 3D")
        config["safety"] = table
        safety = Safety(**{**{"min_altitude": None, "max_altitude": None}, **table})
    if arena["ground"] and dim != 3:
        raise ScenarioError("arena.ground", "only applies in 3D (dimension = 3)")
    if arena["ground"]:
        tolerance = 1e-9 * max(1.0, radius)
        layout = config["agents"]["start"]
        if layout["layout"] == "random" and layout["low"][2] < 0:
            # Whether an agent is drawn below the floor would depend on the seed.
            raise ScenarioError("agents.start.low", f"z = {layout['low'][2]:g} m is below the "
                                                    "floor (arena.ground, z = 0): agents would "
                                                    "start inside it; set low's z >= 0")
        below = np.flatnonzero(start[:, 2] < radius - tolerance)
        if below.size:
            raise ScenarioError("agents.start", f"agent {below[0]} starts below the floor (z = "
                                                f"{start[below[0], 2]:g} m < agents.radius = "
                                                f"{radius:g} m); start on or above z = radius")
        for i, keyframe in enumerate(keyframes):
            points = keyframe.placed_shape.points
            low_point = int(np.argmin(points[:, 2]))
            if points[low_point, 2] < radius - tolerance:
                where = "terminal.shape" if "keyframes" not in raw else f"keyframes[{i}].shape"
                raise ScenarioError(where, f"point {low_point} lies below the floor (z = "
                                           f"{points[low_point, 2]:g} m < agents.radius = "
                                           f"{radius:g} m); raise the formation")
    return safety, arena["ground"]
