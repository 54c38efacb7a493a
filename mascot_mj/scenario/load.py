"""Scenario files: load a TOML problem, validate every field, resolve defaults.

A scenario is a plain frozen object of numpy arrays and numbers; :attr:`Scenario.config` holds the
resolved TOML (every default filled in) so that a run can write it beside its outputs and reload
exactly the same problem.

Examples
--------
>>> from mascot_mj.scenario import load_scenario
>>> scenario = load_scenario("split")
>>> scenario.agents.start.shape, scenario.terminal.shape.weights.tolist()
((25, 2), [0.4, 0.6])
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from mascot_mj.errors import ScenarioError
from mascot_mj.resources import scenario_path
from mascot_mj.scenario import shapes
from mascot_mj.scenario.geometry import surface_distances_np
from mascot_mj.scenario.obstacles import Obstacle
from mascot_mj.scenario.schema import (
    REQUIRED,
    SCHEMA,
    SHAPE_KINDS,
    START_LAYOUTS,
    TAGGED_LISTS,
    Field,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

WEIGHT_SUM_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Shape:
    """Weighted reference points: ``points`` (M, d), ``weights`` (M,) summing to one."""

    points: np.ndarray
    weights: np.ndarray

    @property
    def centroid(self) -> np.ndarray:
        """Weighted mean of the points, (d,)."""
        return self.weights @ self.points


@dataclass(frozen=True)
class Disturbance:
    """A simulation-only disturbance (see :mod:`mascot_mj.physics.disturbances`).

    ``agents`` (K,) are the indices it acts on; ``force`` (d,), N, for push and wind; ``start``
    and ``duration``, s, for push; ``factor`` for mass; ``std``, m/s^2, for actuator_noise.
    """

    kind: str
    agents: np.ndarray
    force: np.ndarray | None = None
    start: float | None = None
    duration: float | None = None
    factor: float | None = None
    std: float | None = None


@dataclass(frozen=True)
class Agents:
    """``start`` (N, d) positions; agents start at rest."""

    count: int
    radius: float
    mass: float
    max_accel: float
    start: np.ndarray


@dataclass(frozen=True)
class Horizon:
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
class Running:
    shape: Shape
    normalise: str


@dataclass(frozen=True)
class Costs:
    terminal_shape: float
    terminal_velocity: float
    terminal_mean: float
    effort: float
    running_shape: float
    congestion: float
    congestion_sigma: float
    obstacle: float
    obstacle_margin: float


@dataclass(frozen=True)
class OptimiserOptions:
    method: str
    iterations: int
    learning_rate: float
    decay: float
    ftol: float
    xtol: float
    history_size: int
    device: str
    dtype: str


@dataclass(frozen=True)
class TransportOptions:
    """Solver of the running shape plans (:mod:`mascot_mj.plan.transport`); blur in m."""

    solver: str = "exact"
    blur: float = 0.05
    scaling: float = 0.8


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


@dataclass(frozen=True)
class Scenario:
    """A resolved MASCOT problem."""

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
    config: dict
    transport: TransportOptions = TransportOptions()

    @property
    def modelled_obstacles(self) -> tuple[Obstacle, ...]:
        """Obstacles the optimiser knows about."""
        return tuple(o for o in self.obstacles if o.modelled)


# ---------------------------------------------------------------------------------------------
# Field validation


def _number(value: Any, path: str, *, integer: bool = False) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            integer and not isinstance(value, int)):
        kind = "an integer" if integer else "a number"
        raise ScenarioError(path, f"expected {kind}, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(path, f"must be finite, got {value!r}")
    return value


def _vector(value: Any, path: str, length: int | None) -> list[float]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(path, f"expected a list of numbers, got {value!r}")
    if length is not None and len(value) != length:
        raise ScenarioError(path, f"expected {length} coordinates (dimension = {length}), "
                                  f"got {len(value)}")
    return [float(_number(v, f"{path}[{i}]")) for i, v in enumerate(value)]


def _indices(value: Any, path: str) -> list[int]:
    if not isinstance(value, list) or not value:
        raise ScenarioError(path, f"expected a non-empty list of indices, got {value!r}")
    for i, index in enumerate(value):
        if _number(index, f"{path}[{i}]", integer=True) < 0:
            raise ScenarioError(f"{path}[{i}]", f"must be >= 0, got {index}")
        if index in value[:i]:
            raise ScenarioError(f"{path}[{i}]", f"{index} is listed twice")
    return list(value)


def _check_field(field: Field, value: Any, path: str, dim: int) -> Any:
    if field.kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(path, f"expected a string, got {value!r}")
    elif field.kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(path, f"expected true or false, got {value!r}")
    elif field.kind in ("float", "int"):
        value = _number(value, path, integer=field.kind == "int")
        value = float(value) if field.kind == "float" else value
        if field.minimum is not None and (value < field.minimum or (
                field.strict_minimum and value == field.minimum)):
            relation = ">" if field.strict_minimum else ">="
            raise ScenarioError(path, f"must be {relation} {field.minimum:g}, got {value:g}")
        if field.maximum is not None and value > field.maximum:
            raise ScenarioError(path, f"must be <= {field.maximum:g}, got {value:g}")
    elif field.kind == "vector":
        value = _vector(value, path, dim)
    elif field.kind == "list":
        value = _vector(value, path, None)
    elif field.kind == "indices":
        value = _indices(value, path)
    elif field.kind == "matrix":
        if not isinstance(value, list) or not value:
            raise ScenarioError(path, "expected a non-empty list of points, e.g. [[0, 0], [1, 0]]")
        value = [_vector(row, f"{path}[{i}]", dim) for i, row in enumerate(value)]
    if field.choices and value not in field.choices:
        raise ScenarioError(path, f"must be one of {', '.join(map(str, field.choices))}; "
                                  f"got {value!r}")
    return value


def _resolve_fields(raw: Any, fields: dict[str, Field], path: str, dim: int,
                    *, extra: tuple[str, ...] = (), context: dict | None = None) -> dict:
    """Validate a table against ``fields``; returns it with defaults filled (unset omitted).

    ``context`` holds values of other tables under dotted keys, for derived defaults.
    """
    if not isinstance(raw, dict):
        raise ScenarioError(path, f"expected a table, got {raw!r}")
    unknown = sorted(set(raw) - set(fields) - set(extra))
    if unknown:
        known = ", ".join(sorted(set(fields) | set(extra)))
        raise ScenarioError(f"{path}.{unknown[0]}".lstrip("."),
                            f"unknown field; known fields here: {known}")
    resolved: dict = {key: raw[key] for key in extra if key in raw}
    for key, field in fields.items():
        where = f"{path}.{key}".lstrip(".")
        if key in raw:
            resolved[key] = _check_field(field, raw[key], where, dim)
        elif field.default is REQUIRED:
            raise ScenarioError(where, "required field is missing")
        elif callable(field.default):
            resolved[key] = field.default({**(context or {}), **resolved}, dim)
        elif field.default is not None:
            resolved[key] = field.default
    return resolved


def _resolve_kind(raw: Any, kinds: dict[str, dict[str, Field]], path: str, dim: int,
                  *, key: str = "kind", common: dict[str, Field] | None = None) -> dict:
    if not isinstance(raw, dict):
        raise ScenarioError(path, f"expected a table, got {raw!r}")
    kind = raw.get(key)
    if kind not in kinds:
        raise ScenarioError(f"{path}.{key}", f"must be one of {', '.join(kinds)}; got {kind!r}")
    resolved = _resolve_fields(raw, {**kinds[kind], **(common or {})}, path, dim, extra=(key,))
    return resolved


def _resolve_list(raw: dict, name: str, dim: int) -> list[dict]:
    """The tables of the tagged list ``[[name]]``, each validated against its kind."""
    tables = raw.get(name, [])
    if not isinstance(tables, list):
        raise ScenarioError(name, f"expected an array of tables: [[{name}]]")
    kinds, common = TAGGED_LISTS[SCHEMA[name]]
    return [_resolve_kind(table, kinds, f"{name}[{i}]", dim, common=common)
            for i, table in enumerate(tables)]


# ---------------------------------------------------------------------------------------------
# Building typed objects


def _weights(values: list[float] | None, count: int, path: str) -> np.ndarray:
    if values is None:
        return np.full(count, 1.0 / count)
    weights = np.asarray(values, dtype=float)
    if len(weights) != count:
        raise ScenarioError(path, f"has {len(weights)} entries for {count} points; give one "
                                  "weight per point")
    if np.any(weights < 0):
        raise ScenarioError(path, "weights must be >= 0")
    total = weights.sum()
    if abs(total - 1.0) > WEIGHT_SUM_TOLERANCE:
        raise ScenarioError(path, f"weights sum to {total:.12g}, they must sum to 1 "
                                  "(they are never normalised for you)")
    return weights / total


def _build_shape(table: dict, path: str) -> Shape:
    params = {k: v for k, v in table.items() if k != "kind"}
    arrays = {k: np.asarray(v, dtype=float) if isinstance(v, list) else v
              for k, v in params.items()}
    kind = table["kind"]
    if kind == "points":
        points = arrays["points"]
        return Shape(points, _weights(params.get("weights"), len(points), f"{path}.weights"))
    if kind == "circle-in-circle":
        if arrays["inner_radius"] >= arrays["outer_radius"]:
            raise ScenarioError(f"{path}.inner_radius", "must be smaller than outer_radius")
        points = shapes.circle_in_circle(**arrays)
    elif kind == "flying-v":
        heading = arrays.get("heading")
        if heading is not None and np.linalg.norm(heading[:2]) == 0:
            raise ScenarioError(f"{path}.heading", "needs a non-zero x-y component")
        points = shapes.flying_v(tip=arrays["tip"], count=arrays["count"],
                                 spacing=arrays["spacing"], half_angle=arrays["half_angle"],
                                 heading=heading)
    else:
        points = {"line": shapes.line, "grid": shapes.grid, "ring": shapes.ring}[kind](**arrays)
    return Shape(points, np.full(len(points), 1.0 / len(points)))


def _build_start(table: dict, count: int, dim: int, seed: int, radius: float) -> np.ndarray:
    path = "agents.start"
    layout = table["layout"]
    if layout == "grid":
        if table["rows"] * table["cols"] != count:
            raise ScenarioError(f"{path}.rows", f"rows x cols = {table['rows'] * table['cols']} "
                                                f"but agents.count = {count}; make them match")
        return shapes.grid(centre=np.asarray(table["centre"]), rows=table["rows"],
                           cols=table["cols"], spacing=table["spacing"])
    if layout == "points":
        points = np.asarray(table["points"], dtype=float)
        if len(points) != count:
            raise ScenarioError(f"{path}.points", f"has {len(points)} points but agents.count = "
                                                  f"{count}; give one start per agent")
        return points
    low, high = np.asarray(table["low"]), np.asarray(table["high"])
    if np.any(high <= low):
        raise ScenarioError(f"{path}.high", "must exceed low on every axis")
    min_distance = table.get("min_distance", 3.0 * radius)
    points = shapes.random_box(low=low + radius, high=high - radius, count=count,
                               min_distance=max(min_distance, 2.0 * radius),
                               rng=np.random.default_rng(seed))
    if points is None:
        raise ScenarioError(path, f"could not place {count} agents {min_distance:g} m apart in "
                                  "the box; enlarge low/high or lower min_distance")
    return points


def _check_start(start: np.ndarray, radius: float, obstacles: tuple[Obstacle, ...]) -> None:
    if len(start) > 1:
        # Nearest neighbours by KD-tree: O(N log N), where all pairs would be O(N^2) memory.
        distances, neighbours = cKDTree(start).query(start, k=2)
        i = int(np.argmin(distances[:, 1]))
        j, gap = int(neighbours[i, 1]), distances[i, 1] - 2.0 * radius
        if gap < 0:
            raise ScenarioError("agents.start", f"agents {min(i, j)} and {max(i, j)} overlap "
                                                f"(surface gap {gap:.3g} m); increase the "
                                                "spacing or reduce agents.radius")
    if obstacles:
        clearance = surface_distances_np(start, obstacles, radius)
        agent, index = np.unravel_index(np.argmin(clearance), clearance.shape)
        if clearance[agent, index] < 0:
            raise ScenarioError(f"obstacles[{index}]", f"agent {agent} starts inside it (surface "
                                                       f"gap {clearance[agent, index]:.3g} m); "
                                                       "move the obstacle or the agents")


def resolve(raw: dict, *, name: str = "scenario") -> Scenario:
    """Validate a parsed TOML document and build the :class:`Scenario`.

    Raises
    ------
    ScenarioError
        On the first invalid field, naming it.
    """
    top = {k: v for k, v in SCHEMA.items() if isinstance(v, Field)}
    tables = [k for k, v in SCHEMA.items() if not isinstance(v, Field)]
    config = _resolve_fields(raw, top, "", 2, extra=tuple(tables))
    dim = config["dimension"]
    config.setdefault("name", name)

    agents_schema = {k: v for k, v in SCHEMA["agents"].items() if isinstance(v, Field)}
    agents = _resolve_fields(raw.get("agents", {}), agents_schema, "agents", dim,
                             extra=("start",))
    if "start" not in agents:
        raise ScenarioError("agents.start", "required table is missing (layout = grid, points "
                                            "or random)")
    agents["start"] = _resolve_kind(agents["start"], START_LAYOUTS, "agents.start", dim,
                                    key="layout")
    horizon = _resolve_fields(raw.get("horizon", {}), SCHEMA["horizon"], "horizon", dim)

    terminal_schema = {k: v for k, v in SCHEMA["terminal"].items() if isinstance(v, Field)}
    terminal = _resolve_fields(raw.get("terminal", {}), terminal_schema, "terminal", dim,
                               extra=("shape",))
    if "shape" not in terminal:
        raise ScenarioError("terminal.shape", "required table is missing (kind = points, "
                                              + ", ".join(list(SHAPE_KINDS)[1:]) + ")")
    terminal["shape"] = _resolve_kind(terminal["shape"], SHAPE_KINDS, "terminal.shape", dim)
    running_schema = {k: v for k, v in SCHEMA["running"].items() if isinstance(v, Field)}
    running = _resolve_fields(raw.get("running", {}), running_schema, "running", dim,
                              extra=("shape",))
    if "shape" in running:
        running["shape"] = _resolve_kind(running["shape"], SHAPE_KINDS, "running.shape", dim)
    costs = _resolve_fields(raw.get("costs", {}), SCHEMA["costs"], "costs", dim)
    optimiser = _resolve_fields(raw.get("optimiser", {}), SCHEMA["optimiser"], "optimiser", dim)
    _check_device(optimiser["device"])

    transport = _resolve_transport(raw.get("transport", {}), dim)
    obstacle_tables = _resolve_list(raw, "obstacles", dim)

    obstacles = tuple(_build_obstacle(o, f"obstacles[{i}]") for i, o in
                      enumerate(obstacle_tables))
    start = _build_start(agents["start"], agents["count"], dim, config["seed"], agents["radius"])
    _check_start(start, agents["radius"], obstacles)

    terminal_shape = _build_shape(terminal["shape"], "terminal.shape")
    if terminal["placement"] == "mean" and costs["terminal_mean"] == 0:
        raise ScenarioError("costs.terminal_mean", 'placement = "mean" leaves the agents\' '
                                                   "position free; set terminal_mean > 0")
    if terminal["placement"] == "absolute" and "mean_target" in terminal:
        raise ScenarioError("terminal.mean_target", 'only applies with placement = "mean"')
    mean_target = np.asarray(terminal.get("mean_target", terminal_shape.centroid), dtype=float)
    running_shape = (_build_shape(running["shape"], "running.shape") if "shape" in running
                     else terminal_shape)

    context = {"horizon.dt": horizon["duration"] / horizon["steps"],
               "agents.max_accel": agents["max_accel"], "agents.radius": agents["radius"]}
    tracking = _resolve_fields(raw.get("tracking", {}), SCHEMA["tracking"], "tracking", dim,
                               context=context)
    disturbance_tables = _resolve_list(raw, "disturbances", dim)
    disturbances = tuple(_build_disturbance(table, f"disturbances[{i}]", agents["count"],
                                            horizon["duration"])
                         for i, table in enumerate(disturbance_tables))

    config.update(agents=agents, horizon=horizon, terminal=terminal, running=running,
                  costs=costs, optimiser=optimiser, tracking=tracking, transport=transport)
    if obstacle_tables:
        config["obstacles"] = obstacle_tables
    if disturbance_tables:
        config["disturbances"] = disturbance_tables
    return Scenario(
        name=config["name"], description=config["description"], seed=config["seed"],
        dimension=dim,
        agents=Agents(agents["count"], agents["radius"], agents["mass"], agents["max_accel"],
                      start),
        horizon=Horizon(**horizon),
        terminal=Terminal(terminal_shape, terminal["placement"], mean_target),
        running=Running(running_shape, running["normalise"]),
        costs=Costs(**costs),
        obstacles=obstacles,
        optimiser=OptimiserOptions(**optimiser),
        tracking=TrackingOptions(**tracking),
        disturbances=disturbances,
        config=config,
        transport=TransportOptions(**transport),
    )


def _resolve_transport(raw: Any, dim: int) -> dict:
    """The ``[transport]`` table; Sinkhorn options are refused on the exact solver."""
    transport = _resolve_fields(raw, SCHEMA["transport"], "transport", dim)
    if transport["solver"] == "exact":
        for key in ("blur", "scaling"):
            if key in raw:
                raise ScenarioError(f"transport.{key}", 'only applies with solver = '
                                    '"sinkhorn"; remove it or set transport.solver = "sinkhorn"')
        # The resolved config is written next to every run and must load again.
        return {"solver": "exact"}
    if transport["scaling"] >= 1:
        raise ScenarioError("transport.scaling", f"must be < 1, got {transport['scaling']:g}")
    return transport


def _build_disturbance(table: dict, path: str, count: int, duration: float) -> Disturbance:
    agents = table.get("agents", list(range(count)))
    for i, agent in enumerate(agents):
        if agent >= count:
            raise ScenarioError(f"{path}.agents[{i}]", f"agent {agent} does not exist "
                                                       f"(agents.count = {count})")
    if table.get("start", 0.0) >= duration:
        raise ScenarioError(f"{path}.start", f"must be < horizon.duration = {duration:g} s, "
                                             f"got {table['start']:g}")
    force = table.get("force")
    return Disturbance(kind=table["kind"], agents=np.asarray(agents, dtype=int),
                       force=None if force is None else np.asarray(force, dtype=float),
                       start=table.get("start"), duration=table.get("duration"),
                       factor=table.get("factor"), std=table.get("std"))


def _build_obstacle(table: dict, path: str) -> Obstacle:
    half_size = table.get("half_size")
    if half_size is not None and min(half_size) <= 0:
        raise ScenarioError(f"{path}.half_size", "every half extent must be > 0")
    return Obstacle(kind=table["kind"], centre=np.asarray(table["centre"], dtype=float),
                    radius=table.get("radius"),
                    half_size=None if half_size is None else np.asarray(half_size, dtype=float),
                    modelled=table["modelled"])


def _check_device(device: str) -> None:
    try:
        parsed = torch.device(device)
    except RuntimeError:
        raise ScenarioError("optimiser.device", f"{device!r} is not a torch device; use cpu, "
                                                "cuda or cuda:N") from None
    if parsed.type == "cuda" and not torch.cuda.is_available():
        raise ScenarioError("optimiser.device", f"{device!r} requested but this torch has no "
                                                "usable CUDA device; use cpu")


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
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError("", f"{path}: not valid TOML ({error})") from None
    except UnicodeDecodeError:
        raise ScenarioError("", f"{path}: not a text file; expected TOML") from None
    return resolve(apply_overrides(raw, overrides or {}), name=path.stem)
