"""Sweep files: a base scenario, the fields to vary, the stages to run; validated into cases.

A sweep file is TOML::

    scenario = "pincer-congestion"        # shipped name, or a path relative to this file
    seeds = [0, 1, 2]                      # optional: every case once per seed
    stages = ["optimise", "simulate"]      # of optimise, simulate, track, render
    metric = "simulation.agent_contacts"   # plotted in summary.png (a report.json figure)

    [overrides]                            # optional: set in every case
    "optimiser.iterations" = 300

    [grid]                                 # cartesian product of these values
    "costs.congestion" = [0.0, 1.0, 4.0]
    "costs.congestion_sigma" = [0.1, 0.3]

    [[cases]]                              # optional: explicit combinations besides the grid
    "costs.congestion" = 16.0
    "costs.congestion_sigma" = 0.3

Keys are dotted scenario fields (``mascot-mj schema``); ``disturbances[0].force`` reaches into
a list of tables. A nested TOML table is read as dotted keys down to its leaves, except a tagged
table (one with ``kind`` or ``layout``: a shape, a start layout) which replaces the field whole.
Every case is resolved by the scenario loader before anything runs, so an invalid one is
reported with its case and field.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mascot_mj.errors import ScenarioError
from mascot_mj.resources import scenario_path, shipped_scenarios, shipped_sweeps
from mascot_mj.scenario import Scenario, resolve

STAGES = ("optimise", "simulate", "track", "render")
DEFAULT_STAGES = ("optimise", "simulate", "track")
#: Report sections a metric may name, and the stage that writes each.
METRIC_SECTIONS = {"plan": "optimise", "simulation": "simulate", "tracking": "track"}
TOP_LEVEL = ("description", "scenario", "seeds", "stages", "videos", "metric", "overrides",
             "grid", "cases")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])*")
_SLUG = re.compile(r"[^A-Za-z0-9._+-]+")
#: The scenario field that names a file (of a points-file shape), relative to the file naming it.
POINTS_FILE = "points_file"
#: Longest readable part of a case id; a hash of the parameters keeps ids unique beyond it.
ID_TEXT_LENGTH = 64


@dataclass(frozen=True)
class Case:
    """One run of the sweep.

    ``parameters`` maps each varied dotted field (and ``seed`` when ``seeds`` is given) to its
    value; ``config`` is the resolved scenario (every default filled in) that the case runs.
    """

    id: str
    index: int
    parameters: dict[str, Any]
    config: dict


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: its settings and every case, in order (grid first, then ``cases``)."""

    source: Path | None
    scenario: str
    scenario_file: Path
    description: str
    seeds: tuple[int, ...] | None
    stages: tuple[str, ...]
    videos: bool
    metric: str
    overrides: dict[str, Any]
    grid: dict[str, list]
    explicit: tuple[dict[str, Any], ...]
    cases: tuple[Case, ...]

    @property
    def swept(self) -> tuple[str, ...]:
        """Dotted fields that vary across cases, in file order, ``seed`` last."""
        names = list(self.grid)
        for table in self.explicit:
            names += [name for name in table if name not in names]
        return (*names, "seed") if self.seeds is not None else tuple(names)

    def document(self) -> dict:
        """The resolved sweep as TOML data: rerunning it reproduces the same cases."""
        document = {"description": self.description, "scenario": self.scenario,
                    "stages": list(self.stages), "videos": self.videos, "metric": self.metric}
        if self.seeds is not None:
            document["seeds"] = list(self.seeds)
        if self.overrides:
            document["overrides"] = self.overrides
        if self.grid:
            document["grid"] = self.grid
        if self.explicit:
            document["cases"] = list(self.explicit)
        return document


def _flatten(table: dict, prefix: str, where: str) -> dict[str, Any]:
    """Dotted keys of a (possibly nested) TOML table; tagged tables stay whole values."""
    if not isinstance(table, dict):
        raise ScenarioError(where, f"expected a table of dotted scenario fields, got {table!r}")
    flat: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}.{key}" if prefix else key
        tagged = isinstance(value, dict) and ("kind" in value or "layout" in value)
        if isinstance(value, dict) and not tagged:
            flat.update(_flatten(value, dotted, where))
        else:
            flat[dotted] = value
    return flat


def _path_of(dotted: str, where: str) -> list[str | int]:
    """``"disturbances[0].force"`` -> ``["disturbances", 0, "force"]``."""
    path: list[str | int] = []
    for part in dotted.split("."):
        if not _KEY.fullmatch(part):
            raise ScenarioError(f"{where}.{dotted}", "not a dotted scenario field (e.g. "
                                                     "costs.congestion or disturbances[0].force)")
        name, *indices = part.replace("]", "").split("[")
        path += [name, *map(int, indices)]
    return path


def set_field(document: dict, dotted: str, value: Any, *, where: str = "") -> None:
    """Set a dotted field (``"costs.congestion"``, ``"disturbances[0].force"``) in place.

    Missing tables are created; an index must name an existing entry of a list of tables.
    """
    label = f"{where}.{dotted}".lstrip(".")
    path = _path_of(dotted, where)
    node: Any = document
    for depth, key in enumerate(path):
        last = depth == len(path) - 1
        if isinstance(key, int):
            if not isinstance(node, list) or key >= len(node):
                count = len(node) if isinstance(node, list) else 0
                raise ScenarioError(label, f"index {key} out of range: the scenario has {count} "
                                           "entries there")
        elif not isinstance(node, dict):
            raise ScenarioError(label, f"{key} is not inside a table")
        elif not last and not isinstance(path[depth + 1], int):
            node.setdefault(key, {})
        elif not last and key not in node:
            raise ScenarioError(label, f"the scenario has no {key} list to index")
        if last:
            node[key] = value
        else:
            node = node[key]


def get_field(document: dict, dotted: str) -> Any:
    """The value of a dotted field in a (resolved) scenario, or None where it has none."""
    node: Any = document
    for key in _path_of(dotted, ""):
        if isinstance(key, int):
            node = node[key] if isinstance(node, list) and key < len(node) else None
        else:
            node = node.get(key) if isinstance(node, dict) else None
    return node


def _value_text(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def case_id(parameters: dict[str, Any]) -> str:
    """A readable, stable id from the parameters alone: ``congestion-2.0_seed-1_3fa9c2e1``.

    The readable part is each field's last name and value, by dotted name (so reordering a
    sweep file's keys keeps the ids); the hash covers every dotted name and value, so ids stay
    unique when last names repeat or the text is shortened.
    """
    digest = hashlib.sha256(_value_text(parameters).encode()).hexdigest()[:8]
    words = []
    for dotted, value in sorted(parameters.items()):
        text = value if isinstance(value, str) else _value_text(value).replace(",", "+")
        words.append(f"{dotted.rsplit('.', 1)[-1]}-{text}")
    readable = "_".join(_SLUG.sub("", word) for word in words)[:ID_TEXT_LENGTH]
    return f"{readable}_{digest}" if readable else digest


def _read_toml(path: Path, field: str) -> dict:
    """The parsed TOML of a sweep file or base scenario; one-line errors naming ``field``."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(field, f"{path}: not valid TOML ({error})") from None
    except UnicodeDecodeError:
        raise ScenarioError(field, f"{path}: not a text file; expected TOML") from None
    except OSError as error:
        raise ScenarioError(field, f"{path}: cannot be read ({error.strerror or error}); check "
                            "its permissions") from None
    except RecursionError:
        raise ScenarioError(field, f"{path}: arrays or tables nested too deeply to parse; a "
                            "sweep or scenario needs at most a few levels") from None


def anchored(value: Any, folder: Path, *, path_field: bool = False) -> Any:
    """``value`` with its relative points-file paths made absolute against ``folder``.

    Those are the ``points_file`` of every ``kind = "points-file"`` table in ``value``, and
    ``value`` itself (a string, or a list of them) when ``path_field`` says that it sets a
    ``points_file`` field. Paths are relative to the file that names them: the base scenario's
    to its folder, the sweep's overrides, grid and cases to the sweep file's, whatever the
    working directory of the sweep or of its workers.
    """
    if path_field and isinstance(value, str) and value and not Path(value).is_absolute():
        return str(folder / value)
    if isinstance(value, list):
        return [anchored(item, folder, path_field=path_field) for item in value]
    if isinstance(value, dict):
        files = value.get("kind") == "points-file"
        return {key: anchored(item, folder, path_field=files and key == POINTS_FILE)
                for key, item in value.items()}
    return value


def _anchored_fields(table: dict[str, Any], folder: Path) -> dict[str, Any]:
    """:func:`anchored` for a table of dotted fields and their values."""
    return {dotted: anchored(value, folder,
                             path_field=dotted.rsplit(".", 1)[-1] == POINTS_FILE)
            for dotted, value in table.items()}


def _scenario_file(value: Any, folder: Path) -> tuple[str, Path]:
    """The sweep's base scenario as written to the resolved sweep, and its file."""
    if not isinstance(value, str) or not value:
        raise ScenarioError("scenario", "required: a shipped scenario name (mascot-mj list) or a "
                                        "path to a .toml relative to the sweep file")
    relative = folder / value
    if relative.is_file():
        return str(relative.resolve()), relative.resolve()
    if value in shipped_scenarios():
        return value, scenario_path(value)
    raise ScenarioError("scenario", f"{value!r} is neither a file beside the sweep file "
                                    f"({relative}) nor a shipped scenario (mascot-mj list)")


def _seeds(value: Any) -> tuple[int, ...] | None:
    if value is None:
        return None
    if not isinstance(value, list) or not value:
        raise ScenarioError("seeds", f"expected a non-empty list of integers, got {value!r}")
    for i, seed in enumerate(value):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"seeds[{i}]", f"expected an integer >= 0, got {seed!r}")
        if seed in value[:i]:
            raise ScenarioError(f"seeds[{i}]", f"{seed} is listed twice")
    return tuple(value)


def _stages(value: Any) -> tuple[str, ...]:
    if value is None:
        return DEFAULT_STAGES
    if not isinstance(value, list) or not value or any(s not in STAGES for s in value):
        raise ScenarioError("stages", f"expected a list of {', '.join(STAGES)}; got {value!r}")
    if "optimise" not in value:
        raise ScenarioError("stages", "must include optimise: the other stages use its plan")
    return tuple(stage for stage in STAGES if stage in value)


def _metric(value: Any, stages: tuple[str, ...]) -> str:
    if value is None:
        section = "tracking" if "track" in stages else "simulation" if "simulate" in stages \
            else "plan"
        return f"{section}.terminal_shape_emd"
    section = value.split(".", 1)[0] if isinstance(value, str) else None
    if section not in METRIC_SECTIONS or "." not in value:
        raise ScenarioError("metric", "expected a report figure such as "
                                      f"simulation.agent_contacts or plan.min_separation; got "
                                      f"{value!r}")
    if METRIC_SECTIONS[section] not in stages:
        raise ScenarioError("metric", f"{value} is written by the {METRIC_SECTIONS[section]} "
                                      "stage, which this sweep does not run; add it to stages")
    return value


def _grid(table: Any) -> dict[str, list]:
    grid = _flatten(table or {}, "", "grid")
    for dotted, values in grid.items():
        if not isinstance(values, list):
            raise ScenarioError(f"grid.{dotted}", f"expected a list of values, got {values!r}")
        if not values:
            raise ScenarioError(f"grid.{dotted}", "empty list: give at least one value")
        for i, value in enumerate(values):
            if value in values[:i]:
                raise ScenarioError(f"grid.{dotted}[{i}]", f"{value!r} is listed twice")
    return grid


def _explicit(tables: Any) -> tuple[dict[str, Any], ...]:
    if tables is None:
        return ()
    if not isinstance(tables, list):
        raise ScenarioError("cases", "expected [[cases]] tables of dotted scenario fields")
    result = tuple(_flatten(table, "", f"cases[{i}]") for i, table in enumerate(tables))
    for i, table in enumerate(result):
        if not table:
            raise ScenarioError(f"cases[{i}]", "empty case: set at least one field")
    return result


def _combinations(grid: dict[str, list], explicit: tuple[dict, ...],
                  seeds: tuple[int, ...] | None) -> list[tuple[str, dict[str, Any]]]:
    """(label, parameters) of every case: the grid's product, then ``cases``, each per seed."""
    combos = []
    if grid:
        combos += [("grid", dict(zip(grid, values, strict=True)))
                   for values in itertools.product(*grid.values())]
    combos += [(f"cases[{i}]", dict(table)) for i, table in enumerate(explicit)]
    if not combos:
        combos = [("scenario", {})]
    if seeds is None:
        return combos
    return [(label, {**parameters, "seed": seed}) for label, parameters in combos
            for seed in seeds]


def _describe(parameters: dict[str, Any]) -> str:
    return ", ".join(f"{key} = {_value_text(value)}" for key, value in parameters.items())


def _resolve_case(base: dict, overrides: dict, parameters: dict, label: str,
                  name: str, folder: Path) -> Scenario:
    document = copy.deepcopy(base)
    for dotted, value in overrides.items():
        set_field(document, dotted, copy.deepcopy(value), where="overrides")
    for dotted, value in parameters.items():
        set_field(document, dotted, copy.deepcopy(value), where=label)
    # Every path is absolute here (anchored); the sweep file's folder is the fallback.
    return resolve(document, name=name, base_dir=folder)


def _check_seeds_matter(scenarios: list[Scenario], seeds: tuple[int, ...] | None,
                        stages: tuple[str, ...]) -> str | None:
    """A warning when cases that differ only in seed would run the very same problem."""
    if seeds is None or len(seeds) < 2:
        return None
    noisy = "track" in stages and any(d.kind == "actuator_noise"
                                      for s in scenarios for d in s.disturbances)
    random_start = any(not np.array_equal(a.agents.start, b.agents.start)
                       for a, b in zip(scenarios[::len(seeds)], scenarios[1::len(seeds)],
                                       strict=False))
    if noisy or random_start:
        return None
    return ("seeds: this scenario uses no randomness in the stages run (its start is not a "
            "random layout and no actuator_noise is tracked), so cases differing only in seed "
            "are identical")


def load_sweep(source: str | Path) -> tuple[Sweep, list[str]]:
    """Read and validate a sweep file (or a shipped sweep by name); returns the sweep and any
    warnings.

    Raises
    ------
    ScenarioError
        Naming the sweep field (``grid.costs.congestion``) or the case and scenario field.
    """
    path = Path(source)
    if not path.exists() and str(source) in shipped_sweeps():
        path = shipped_sweeps()[str(source)]
    if path.is_dir():
        raise ScenarioError("", f"sweep file {path} is a directory; give a path to a .toml or "
                                f"a shipped sweep ({', '.join(shipped_sweeps())})")
    if not path.exists():
        raise ScenarioError("", f"sweep file {path} does not exist; give a path to a .toml or "
                                f"a shipped sweep ({', '.join(shipped_sweeps())})")
    raw = _read_toml(path, "")
    return sweep_from_document(raw, folder=path.resolve().parent, source=path)


def sweep_from_document(raw: dict, *, folder: Path, source: Path | None = None
                        ) -> tuple[Sweep, list[str]]:
    """Validate parsed sweep TOML (paths relative to ``folder``); see :func:`load_sweep`."""
    unknown = sorted(set(raw) - set(TOP_LEVEL))
    if unknown:
        raise ScenarioError(unknown[0], f"unknown sweep field; known: {', '.join(TOP_LEVEL)}")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError("description", f"expected a string, got {description!r}")
    scenario, scenario_file = _scenario_file(raw.get("scenario"), folder)
    seeds = _seeds(raw.get("seeds"))
    stages = _stages(raw.get("stages"))
    videos = raw.get("videos", False)
    if not isinstance(videos, bool):
        raise ScenarioError("videos", f"expected true or false, got {videos!r}")
    if videos and "render" not in stages:
        raise ScenarioError("videos", "videos are made by the render stage; add it to stages")
    metric = _metric(raw.get("metric"), stages)
    overrides = _anchored_fields(_flatten(raw.get("overrides", {}), "", "overrides"), folder)
    grid = _anchored_fields(_grid(raw.get("grid")), folder)
    explicit = tuple(_anchored_fields(table, folder) for table in _explicit(raw.get("cases")))
    if seeds is not None and ("seed" in grid or any("seed" in t for t in explicit)):
        raise ScenarioError("seeds", "seed is also swept in grid or cases; keep one of them")

    base = anchored(_read_toml(scenario_file, "scenario"), scenario_file.parent)
    name = base.get("name", scenario_file.stem) if isinstance(base.get("name"), str) \
        else scenario_file.stem
    cases, scenarios, seen = [], [], {}
    for index, (label, parameters) in enumerate(_combinations(grid, explicit, seeds)):
        identifier = case_id(parameters)
        try:
            resolved = _resolve_case(base, overrides, parameters, label, name, folder)
        except ScenarioError as error:
            where = f"case {index}: {_describe(parameters)}" if parameters else "every case"
            raise ScenarioError(error.field, f"{error.problem} (in {where})") from None
        if identifier in seen:
            raise ScenarioError(label, f"repeats case {seen[identifier]} "
                                       f"({_describe(parameters)})")
        seen[identifier] = index
        scenarios.append(resolved)
        cases.append(Case(identifier, index, parameters, resolved.config))
    sweep = Sweep(source=source, scenario=scenario, scenario_file=scenario_file,
                  description=description, seeds=seeds,
                  stages=stages, videos=videos, metric=metric, overrides=overrides, grid=grid,
                  explicit=explicit, cases=tuple(cases))
    warning = _check_seeds_matter(scenarios, seeds, stages)
    return sweep, [warning] if warning else []

