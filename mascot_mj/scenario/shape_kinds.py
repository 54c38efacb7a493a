"""Shape kinds: each kind of target shape is one class, registered in :data:`SHAPES`.

A kind declares its fields (the ``[terminal.shape]`` table with ``kind = "<name>"``), how many
points a table declares (read before anything is built, for the memory and size guards), and how
its points are built. The schema, ``mascot-mj schema``, the loader and the scenario reference
all read the registry.

A new kind is one class (see tests/test_registries.py for one that a scenario then uses):

>>> import numpy as np
>>> from mascot_mj.scenario.fields import Field
>>> from mascot_mj.scenario.shape_kinds import SHAPES, Shape, ShapeKind
>>> class Pair(ShapeKind):
...     '''Two points ``gap`` apart on the x axis.'''
...     name = "pair"
...     fields = {"gap": Field("float", 1.0, "m", minimum=0, strict_minimum=True)}
...     @classmethod
...     def declared_points(cls, table):
...         return 2
...     @classmethod
...     def points(cls, params, path):
...         return np.array([[0.0, 0.0], [params["gap"], 0.0]])
>>> _ = SHAPES.register(Pair)
>>> Pair.build({"kind": "pair", "gap": 2.0}, "terminal.shape").points.tolist()
[[0.0, 0.0], [2.0, 0.0]]
>>> SHAPES.unregister("pair")
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from mascot_mj.errors import ScenarioError
from mascot_mj.registry import Registry
from mascot_mj.scenario import shapes
from mascot_mj.scenario.fields import MAX_POINTS, WEIGHT_SUM_TOLERANCE, Field, zeros


@dataclass(frozen=True)
class Shape:
    """Weighted reference points: ``points`` (M, d), ``weights`` (M,) summing to one."""

    points: np.ndarray
    weights: np.ndarray

    @property
    def centroid(self) -> np.ndarray:
        """Weighted mean of the points, (d,)."""
        return self.weights @ self.points


class ShapeKind:
    """A kind of target shape.

    Subclasses set ``name`` and ``fields`` and implement :meth:`points` (or :meth:`build`, for
    weighted points) and, unless a ``count`` field gives the size, :meth:`declared_points`; the
    loader has checked every field against ``fields`` before either is called.
    """

    name: ClassVar[str]
    fields: ClassVar[dict[str, Field]]
    #: Whether the kind reads something outside the scenario (see :meth:`inline`).
    external: ClassVar[bool] = False

    @classmethod
    def declared_points(cls, table: dict) -> int:
        """How many points the resolved ``table`` will build, without building them: its
        ``count`` field; a kind without one must say."""
        if "count" not in cls.fields:
            raise NotImplementedError(f"shape kind {cls.name!r} has no count field; define "
                                      "declared_points")
        return table["count"]

    @classmethod
    def points(cls, params: dict[str, Any], path: str) -> np.ndarray:
        """Points (M, d) from ``params``: the table's fields, lists as float arrays.

        Raises
        ------
        ScenarioError
            Naming the field under ``path`` when the fields are inconsistent.
        """
        raise NotImplementedError

    @classmethod
    def build(cls, table: dict, path: str) -> Shape:
        """The :class:`Shape` of a resolved ``table`` (uniform weights unless overridden)."""
        points = cls.points(_arrays(table), path)
        return Shape(points, np.full(len(points), 1.0 / len(points)))

    @classmethod
    def inline(cls, table: dict, path: str, *, dim: int, base_dir: str | Path | None) -> dict:
        """The table a resolved scenario holds for ``table`` of an ``external`` kind: what it
        reads from outside the scenario (a file), written in."""
        raise NotImplementedError


def _arrays(table: dict) -> dict[str, Any]:
    return {key: np.asarray(value, dtype=float) if isinstance(value, list) else value
            for key, value in table.items() if key != "kind"}


#: Every shape kind, by the name a scenario's ``kind`` field gives.
SHAPES: Registry[ShapeKind] = Registry("shape kind")


@SHAPES.register
class Points(ShapeKind):
    """Points given one by one, optionally weighted (the paper's proportional splits)."""

    name = "points"
    fields = {
        "points": Field("matrix", doc="reference points, one row of d coordinates each", unit="m"),
        "weights": Field("list", None, doc="mass of each point, summing to 1 (never normalised); "
                         "unset means uniform. Weighted points express splits"),
    }

    @classmethod
    def declared_points(cls, table: dict) -> int:
        return len(table["points"])

    @classmethod
    def build(cls, table: dict, path: str) -> Shape:
        points = np.asarray(table["points"], dtype=float)
        return Shape(points, weights(table.get("weights"), len(points), f"{path}.weights"))


def weights(values: list[float] | None, count: int, path: str) -> np.ndarray:
    """Weights (count,) of ``values`` (uniform when None), checked to be >= 0 and sum to 1."""
    if values is None:
        return np.full(count, 1.0 / count)
    array = np.asarray(values, dtype=float)
    if len(array) != count:
        raise ScenarioError(path, f"has {len(array)} entries for {count} points; give one "
                                  "weight per point")
    if np.any(array < 0):
        raise ScenarioError(path, "weights must be >= 0")
    total = array.sum()
    if abs(total - 1.0) > WEIGHT_SUM_TOLERANCE:
        raise ScenarioError(path, f"weights sum to {total:.12g}, they must sum to 1 "
                                  "(they are never normalised for you)")
    return array / total


@SHAPES.register
class CircleInCircle(ShapeKind):
    """The paper's two concentric circles."""

    name = "circle-in-circle"
    fields = {
        "centre": Field("vector", zeros, "m", "centre of both circles"),
        "inner_radius": Field("float", 0.25, "m", minimum=0, strict_minimum=True),
        "outer_radius": Field("float", 0.6, "m", minimum=0, strict_minimum=True),
        "inner_count": Field("int", 8, doc="points on the inner circle", minimum=1),
        "outer_count": Field("int", 17, doc="points on the outer circle", minimum=1),
    }

    @classmethod
    def declared_points(cls, table: dict) -> int:
        return table["inner_count"] + table["outer_count"]

    @classmethod
    def points(cls, params: dict, path: str) -> np.ndarray:
        if params["inner_radius"] >= params["outer_radius"]:
            raise ScenarioError(f"{path}.inner_radius", "must be smaller than outer_radius")
        return shapes.circle_in_circle(**params)


@SHAPES.register
class FlyingV(ShapeKind):
    """A V of two arms behind a leading point."""

    name = "flying-v"
    fields = {
        "tip": Field("vector", zeros, "m", "position of the leading point"),
        "count": Field("int", doc="number of points (odd counts give a symmetric V)", minimum=1),
        "spacing": Field("float", 0.2, "m", "distance between neighbours along an arm",
                         minimum=0, strict_minimum=True),
        "half_angle": Field("float", 35.0, "deg", "angle between each arm and the heading",
                            minimum=0, strict_minimum=True, maximum=90),
        "heading": Field("vector", None, doc="direction of flight; unset means +x"),
    }

    @classmethod
    def points(cls, params: dict, path: str) -> np.ndarray:
        heading = params.get("heading")
        if heading is not None and np.linalg.norm(heading[:2]) == 0:
            raise ScenarioError(f"{path}.heading", "needs a non-zero x-y component")
        return shapes.flying_v(tip=params["tip"], count=params["count"],
                               spacing=params["spacing"], half_angle=params["half_angle"],
                               heading=heading)


@SHAPES.register
class Line(ShapeKind):
    """Evenly spaced points from ``start`` to ``end``."""

    name = "line"
    fields = {
        "start": Field("vector", unit="m"),
        "end": Field("vector", unit="m"),
        "count": Field("int", minimum=2),
    }

    @classmethod
    def points(cls, params: dict, path: str) -> np.ndarray:
        return shapes.line(**params)


@SHAPES.register
class Grid(ShapeKind):
    """A rectangular grid in the x-y plane."""

    name = "grid"
    fields = {
        "centre": Field("vector", zeros, "m"),
        "rows": Field("int", minimum=1, doc="points along y"),
        "cols": Field("int", minimum=1, doc="points along x"),
        "spacing": Field("float", 0.25, "m", minimum=0, strict_minimum=True),
    }

    @classmethod
    def declared_points(cls, table: dict) -> int:
        return table["rows"] * table["cols"]

    @classmethod
    def points(cls, params: dict, path: str) -> np.ndarray:
        return shapes.grid(**params)


@SHAPES.register
class Ring(ShapeKind):
    """Evenly spaced points on a circle in the x-y plane."""

    name = "ring"
    fields = {
        "centre": Field("vector", zeros, "m"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
        "count": Field("int", minimum=1),
    }

    @classmethod
    def points(cls, params: dict, path: str) -> np.ndarray:
        return shapes.ring(**params)


@SHAPES.register
class Text(ShapeKind):
    """Points evenly spaced inside the glyphs of a string."""

    name = "text"
    fields = {
        "text": Field("str", doc="the characters to draw (matplotlib TextPath outlines)"),
        "count": Field("int", minimum=1, doc="number of points, evenly spaced inside the glyphs"),
        "height": Field("float", 1.0, "m", "height of the text's bounding box",
                        minimum=0, strict_minimum=True),
        "centre": Field("vector", zeros, "m", "centre of the text's bounding box"),
        "up": Field("vector", None, doc="direction of the letters' vertical; unset means +y in "
                    "2D, +z in 3D"),
        "normal": Field("vector", None, doc="3D only: direction the text faces (where it reads "
                        "left to right); unset means -y"),
        "weight": Field("str", "bold", doc="font weight (DejaVu Sans)",
                        choices=("normal", "bold")),
    }

    @classmethod
    def points(cls, params: dict, path: str) -> np.ndarray:
        dim = params["centre"].shape[0]
        if not params["text"].strip():
            raise ScenarioError(f"{path}.text", "is empty; give at least one visible character")
        if dim == 2 and "normal" in params:
            raise ScenarioError(f"{path}.normal", "only applies in 3D (dimension = 3)")
        for key in ("up", "normal"):
            if key in params and np.linalg.norm(params[key]) == 0:
                raise ScenarioError(f"{path}.{key}", "must be a non-zero vector")
        try:
            outline = shapes.glyph_outline(params["text"], weight=params["weight"])
            right, up = shapes.text_frame(dimension=dim, up=params.get("up"),
                                          normal=params.get("normal"))
        except ValueError as error:
            raise ScenarioError(f"{path}.text", str(error)) from None
        try:
            planar, _ = shapes.glyph_grid(outline, params["count"])
        except ValueError as error:
            raise ScenarioError(f"{path}.count", str(error)) from None
        return params["centre"] + params["height"] * (planar[:, :1] * right + planar[:, 1:] * up)


@SHAPES.register
class Sphere(ShapeKind):
    """Points on a spherical shell (3D)."""

    name = "sphere"
    fields = {
        "centre": Field("vector", zeros, "m"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
        "count": Field("int", minimum=1, doc="points on the shell (Fibonacci lattice; 3D only)"),
    }

    @classmethod
    def points(cls, params: dict, path: str) -> np.ndarray:
        if params["centre"].shape[0] != 3:
            raise ScenarioError(f"{path}.kind", "a sphere needs dimension = 3; use a ring in 2D")
        return shapes.sphere(centre=params["centre"], radius=params["radius"],
                             count=params["count"])


@SHAPES.register
class PointsFile(ShapeKind):
    """Points (and optionally weights) read from a CSV file; a resolved scenario holds them as
    a ``points`` table, so it reloads without the file."""

    name = "points-file"
    external = True
    fields = {
        "points_file": Field("str", doc="CSV of reference points, one row of d comma-separated "
                             "numbers each (an extra column: weights summing to 1), # comments; "
                             "relative to the scenario file. The resolved scenario holds the "
                             "points themselves"),
    }

    @classmethod
    def inline(cls, table: dict, path: str, *, dim: int, base_dir: str | Path | None) -> dict:
        where = f"{path}.points_file"
        file = Path(base_dir or ".") / table["points_file"]
        if file.is_dir():
            raise ScenarioError(where, f"{file} is a directory; give a CSV file of points")
        if not file.is_file():
            raise ScenarioError(where, f"{file} not found (paths are relative to the scenario "
                                       "file)")
        rows = _load_points(file, where)
        if rows.size == 0:
            raise ScenarioError(where, f"{file} holds no points (only comments or blank lines); "
                                       f"give one row of {dim} comma-separated numbers per point")
        if len(rows) > MAX_POINTS:
            raise ScenarioError(where, f"{file} holds more than {MAX_POINTS} points, the most a "
                                       "shape may have (each is matched to every agent at every "
                                       "step of the solve); thin the points out")
        if rows.shape[1] not in (dim, dim + 1):
            raise ScenarioError(where, f"{file}: expected rows of {dim} coordinates (and "
                                       f"optionally a weight), got shape {rows.shape}")
        if not np.all(np.isfinite(rows)):
            raise ScenarioError(where, f"{file}: every value must be finite")
        shape = {"kind": "points", "points": rows[:, :dim].tolist()}
        if rows.shape[1] == dim + 1:
            shape["weights"] = rows[:, dim].tolist()
        return shape


def _load_points(file: Path, where: str) -> np.ndarray:
    """The numbers of a points CSV, (rows, columns); at most :data:`MAX_POINTS` + 1 rows are
    read, so an oversized file is refused without reading it all."""
    try:
        with warnings.catch_warnings():
            # numpy warns of a file with no data; the caller refuses it in one line.
            warnings.simplefilter("ignore", UserWarning)
            return np.loadtxt(file, delimiter=",", comments="#", ndmin=2,
                              max_rows=MAX_POINTS + 1, encoding="utf-8")
    except OSError as error:
        raise ScenarioError(where, f"{file} cannot be read ({error.strerror or error}); check "
                                   "its permissions") from None
    except ValueError as error:  # includes UnicodeDecodeError
        reason = " ".join(str(error).split())
        raise ScenarioError(where, f"{file}: not a CSV of numbers ({reason})") from None
