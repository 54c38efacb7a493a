"""Obstacles as the scenario states them (the optimiser, MuJoCo and the reports share them).

Each kind of obstacle is one class, registered in :data:`OBSTACLES` (the ``kind`` of an
``[[obstacles]]`` table). A kind declares its fields, builds an :class:`Obstacle` from its
resolved table, and owns its geometry: the signed distance the optimiser penalises (torch), its
bounding box, a description of its MuJoCo geom and of its drawing. The physics and media layers
turn those descriptions into MuJoCo geoms and matplotlib artists, so this module imports
neither.

A new kind is one class (see tests/test_registries.py for one that a scenario then uses):

>>> import numpy as np
>>> import torch
>>> from mascot_mj.scenario.fields import Field
>>> from mascot_mj.scenario.obstacles import OBSTACLES, Box, Obstacle
>>> class Square(Box):
...     '''An axis-aligned square of side ``side`` (2D), a box in every other respect.'''
...     name = "square"
...     fields = {"centre": Field("vector", unit="m"),
...               "side": Field("float", unit="m", minimum=0, strict_minimum=True)}
...     @classmethod
...     def build(cls, table, path):
...         return Obstacle(cls.name, np.asarray(table["centre"], dtype=float),
...                         {"half_size": np.full(2, table["side"] / 2)}, table["modelled"])
>>> _ = OBSTACLES.register(Square)
>>> square = Square.build({"kind": "square", "centre": [0.0, 0.0], "side": 2.0,
...                        "modelled": True}, "obstacles[0]")
>>> Square.signed_distance(torch.tensor([[3.0, 0.0]], dtype=torch.float64), square).tolist()
[2.0]
>>> OBSTACLES.unregister("square")
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from mascot_mj.errors import ScenarioError
from mascot_mj.registry import Registry
from mascot_mj.scenario.fields import Field


@dataclass(frozen=True)
class Obstacle:
    """An obstacle of a registered ``kind`` about ``centre`` (d,).

    ``size`` holds the kind's own dimensions by field name: a cylinder's or sphere's ``radius``
    (m), a box's ``half_size`` (d,), whatever a new kind declares; only its kind reads them.
    """

    kind: str
    centre: np.ndarray
    size: dict[str, float | np.ndarray]
    modelled: bool = True


@dataclass(frozen=True)
class Geom:
    """An obstacle's MuJoCo geom: ``type``, a geom type's name (``"sphere"`` for
    ``mjGEOM_SPHERE``), MuJoCo's ``size`` (up to 3 numbers) and world position ``pos`` (3,)."""

    type: str
    size: list[float]
    pos: np.ndarray


@dataclass(frozen=True)
class Outline:
    """An obstacle's x-y footprint as drawn: the circle of ``radius`` about ``centre`` (2,), or,
    when ``radius`` is None, the rectangle ``centre`` +- ``half`` (2,)."""

    centre: np.ndarray
    radius: float | None = None
    half: np.ndarray | None = None


@dataclass(frozen=True)
class Wireframe:
    """A 3D obstacle as drawn: straight ``segments`` (K, 2, 3), or a surface ``grid`` of x, y
    and z coordinates, each (rows, cols)."""

    segments: np.ndarray | None = None
    grid: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


class ObstacleKind:
    """A kind of obstacle: ``name``, ``fields`` (besides the common ``modelled``),
    :meth:`build` and its geometry. The loader has checked every field against ``fields``
    before :meth:`build` is called."""

    name: ClassVar[str]
    fields: ClassVar[dict[str, Field]]
    #: Axes along which the obstacle is unbounded in 3D: its centre's coordinate there is
    #: arbitrary and its bounding box has no extent (a cylinder's z).
    unbounded_axes: ClassVar[tuple[int, ...]] = ()

    @classmethod
    def build(cls, table: dict, path: str) -> Obstacle:
        """The :class:`Obstacle` of a resolved ``table``: its ``centre``, and every other field
        of the kind as its ``size`` (vectors as arrays). A kind that checks more overrides it.

        Raises
        ------
        ScenarioError
            Naming the field under ``path`` when the fields are inconsistent.
        """
        size = {name: np.asarray(table[name], dtype=float) if field.kind == "vector"
                else table[name] for name, field in cls.fields.items() if name != "centre"}
        return Obstacle(cls.name, np.asarray(table["centre"], dtype=float), size,
                        table["modelled"])

    @classmethod
    def signed_distance(cls, points: torch.Tensor, obstacle: Obstacle) -> torch.Tensor:
        """Signed distance (...) from ``points`` (..., d) to the surface (negative inside)."""
        raise NotImplementedError

    @classmethod
    def half_extents(cls, obstacle: Obstacle) -> np.ndarray:
        """Half extents (d,) of the bounding box about the centre, 0 along ``unbounded_axes``."""
        raise NotImplementedError

    @classmethod
    def geom(cls, obstacle: Obstacle, *, centre: np.ndarray, heights: tuple[float, float]
             ) -> Geom:
        """The MuJoCo geom at world ``centre`` (3,); a planar obstacle, or one unbounded along
        z, spans ``heights``, the (bottom, top) z range of the scene."""
        raise NotImplementedError

    @classmethod
    def outline(cls, obstacle: Obstacle) -> Outline:
        """The x-y footprint: the rectangle of the bounding box unless the kind draws better."""
        return Outline(obstacle.centre[:2], half=cls.half_extents(obstacle)[:2])

    @classmethod
    def wireframe(cls, obstacle: Obstacle, heights: tuple[float, float]) -> Wireframe:
        """The 3D drawing; an obstacle unbounded along z spans ``heights`` (bottom, top)."""
        raise NotImplementedError


def _offset(points: torch.Tensor, obstacle: Obstacle) -> torch.Tensor:
    """``points`` (..., d) relative to the obstacle's centre."""
    return points - torch.as_tensor(obstacle.centre, dtype=points.dtype, device=points.device)


#: Every obstacle kind, by its ``kind`` name.
OBSTACLES: Registry[ObstacleKind] = Registry("obstacle kind")


class _Round(ObstacleKind):
    """An obstacle of one ``radius`` about its centre."""

    @classmethod
    def half_extents(cls, obstacle: Obstacle) -> np.ndarray:
        half = np.full(len(obstacle.centre), obstacle.size["radius"])
        half[[axis for axis in cls.unbounded_axes if axis < len(half)]] = 0.0
        return half

    @classmethod
    def outline(cls, obstacle: Obstacle) -> Outline:
        return Outline(obstacle.centre[:2], radius=obstacle.size["radius"])


#: Points around a round obstacle's wireframe, the first repeated to close it.
AROUND = 25


@OBSTACLES.register
class Cylinder(_Round):
    """A vertical cylinder, infinite along z (a disc in 2D)."""

    name = "cylinder"
    fields = {
        "centre": Field("vector", unit="m", doc="centre (its axis is z; a disc in 2D)"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
    }
    unbounded_axes = (2,)

    @classmethod
    def signed_distance(cls, points: torch.Tensor, obstacle: Obstacle) -> torch.Tensor:
        # The axis is z, so in 3D the distance ignores z; in 2D cylinder and sphere agree.
        planar = _offset(points, obstacle)[..., :2]
        return torch.linalg.vector_norm(planar, dim=-1) - obstacle.size["radius"]

    @classmethod
    def geom(cls, obstacle: Obstacle, *, centre: np.ndarray, heights: tuple[float, float]
             ) -> Geom:
        # Infinite for the optimiser, it spans the scene's height in MuJoCo, so cameras stay
        # outside it; only an agent pushed above every start, target and obstacle could pass
        # over it.
        bottom, top = heights
        return Geom("cylinder", [obstacle.size["radius"], (top - bottom) / 2, 0],
                    np.array([*centre[:2], (bottom + top) / 2]))

    @classmethod
    def wireframe(cls, obstacle: Obstacle, heights: tuple[float, float]) -> Wireframe:
        around, height = np.meshgrid(np.linspace(0.0, 2 * np.pi, AROUND), np.linspace(*heights, 5))
        centre = obstacle.centre
        return Wireframe(grid=(centre[0] + obstacle.size["radius"] * np.cos(around),
                               centre[1] + obstacle.size["radius"] * np.sin(around), height))


@OBSTACLES.register
class Sphere(_Round):
    """A ball (a disc in 2D)."""

    name = "sphere"
    fields = {
        "centre": Field("vector", unit="m"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
    }

    @classmethod
    def signed_distance(cls, points: torch.Tensor, obstacle: Obstacle) -> torch.Tensor:
        distance = torch.linalg.vector_norm(_offset(points, obstacle), dim=-1)
        return distance - obstacle.size["radius"]

    @classmethod
    def geom(cls, obstacle: Obstacle, *, centre: np.ndarray, heights: tuple[float, float]
             ) -> Geom:
        return Geom("sphere", [obstacle.size["radius"], 0, 0], centre)

    @classmethod
    def wireframe(cls, obstacle: Obstacle, heights: tuple[float, float]) -> Wireframe:
        around, polar = np.meshgrid(np.linspace(0.0, 2 * np.pi, AROUND),
                                    np.linspace(0.0, np.pi, 13))
        centre, radius = obstacle.centre, obstacle.size["radius"]
        return Wireframe(grid=(centre[0] + radius * np.cos(around) * np.sin(polar),
                               centre[1] + radius * np.sin(around) * np.sin(polar),
                               centre[2] + radius * np.cos(polar)))


@OBSTACLES.register
class Box(ObstacleKind):
    """An axis-aligned box (a rectangle in 2D)."""

    name = "box"
    fields = {
        "centre": Field("vector", unit="m"),
        "half_size": Field("vector", unit="m", doc="half extents along each axis (axis-aligned)"),
    }

    @classmethod
    def build(cls, table: dict, path: str) -> Obstacle:
        if min(table["half_size"]) <= 0:
            raise ScenarioError(f"{path}.half_size", "every half extent must be > 0")
        return super().build(table, path)

    @classmethod
    def signed_distance(cls, points: torch.Tensor, obstacle: Obstacle) -> torch.Tensor:
        half = torch.as_tensor(obstacle.size["half_size"], dtype=points.dtype,
                               device=points.device)
        excess = _offset(points, obstacle).abs() - half
        outside = torch.linalg.vector_norm(excess.clamp(min=0), dim=-1)
        inside = excess.max(dim=-1).values.clamp(max=0)
        return outside + inside

    @classmethod
    def half_extents(cls, obstacle: Obstacle) -> np.ndarray:
        return np.array(obstacle.size["half_size"], dtype=float)

    @classmethod
    def geom(cls, obstacle: Obstacle, *, centre: np.ndarray, heights: tuple[float, float]
             ) -> Geom:
        half_size = list(obstacle.size["half_size"])
        if len(half_size) == 2:  # a planar box is a pillar as tall as the scene
            bottom, top = heights
            half_size.append((top - bottom) / 2)
            centre = np.array([*centre[:2], (bottom + top) / 2])
        return Geom("box", half_size, centre)

    @classmethod
    def wireframe(cls, obstacle: Obstacle, heights: tuple[float, float]) -> Wireframe:
        half = obstacle.size["half_size"]
        low, high = obstacle.centre - half, obstacle.centre + half
        corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1])
                            for z in (low[2], high[2])])
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
                 if np.count_nonzero(corners[a] != corners[b]) == 1]
        return Wireframe(segments=np.stack([corners[[a, b]] for a, b in edges]))
