"""Start layouts: each way of placing the agents at t = 0 is one class, registered in
:data:`LAYOUTS` (the ``layout`` field of ``[agents.start]``).

A layout declares its fields and builds the start positions (N, d) from its resolved table; the
loader then checks overlaps, obstacles, the floor and show spacing for every layout alike.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from mascot_mj.errors import ScenarioError
from mascot_mj.registry import Registry
from mascot_mj.scenario import shapes
from mascot_mj.scenario.fields import Field, zeros

PATH = "agents.start"


class StartLayout:
    """A start layout: ``name``, ``fields`` and :meth:`positions`."""

    name: ClassVar[str]
    fields: ClassVar[dict[str, Field]]

    @classmethod
    def positions(cls, table: dict, *, count: int, seed: int, radius: float) -> np.ndarray:
        """Start positions (count, d) from the resolved ``table``; ``seed`` seeds any draw and
        ``radius`` is each agent's.

        Raises
        ------
        ScenarioError
            Naming the field of ``agents.start`` that cannot give ``count`` positions.
        """
        raise NotImplementedError


#: Every start layout, by its ``layout`` name.
LAYOUTS: Registry[StartLayout] = Registry("start layout")


@LAYOUTS.register
class GridLayout(StartLayout):
    """Rows x cols agents on a grid in the x-y plane."""

    name = "grid"
    fields = {
        "rows": Field("int", minimum=1, doc="agents along y"),
        "cols": Field("int", minimum=1, doc="agents along x"),
        "spacing": Field("float", 0.25, "m", minimum=0, strict_minimum=True),
        "centre": Field("vector", zeros, "m", "centre of the grid (in 3D the grid lies at z = "
                        "centre's z)"),
    }

    @classmethod
    def positions(cls, table: dict, *, count: int, seed: int, radius: float) -> np.ndarray:
        if table["rows"] * table["cols"] != count:
            raise ScenarioError(f"{PATH}.rows", f"rows x cols = {table['rows'] * table['cols']} "
                                                f"but agents.count = {count}; make them match")
        return shapes.grid(centre=np.asarray(table["centre"]), rows=table["rows"],
                           cols=table["cols"], spacing=table["spacing"])


@LAYOUTS.register
class PointsLayout(StartLayout):
    """One start position per agent, given."""

    name = "points"
    fields = {"points": Field("matrix", unit="m", doc="one start position per agent")}

    @classmethod
    def positions(cls, table: dict, *, count: int, seed: int, radius: float) -> np.ndarray:
        points = np.asarray(table["points"], dtype=float)
        if len(points) != count:
            raise ScenarioError(f"{PATH}.points", f"has {len(points)} points but agents.count = "
                                                  f"{count}; give one start per agent")
        return points


@LAYOUTS.register
class RandomLayout(StartLayout):
    """Agents drawn uniformly in a box, at least ``min_distance`` apart (from ``seed``)."""

    name = "random"
    fields = {
        "low": Field("vector", unit="m", doc="lower corner of the box"),
        "high": Field("vector", unit="m", doc="upper corner of the box"),
        "min_distance": Field("float", None, "m", "smallest centre distance between agents; "
                              "unset means 3 radii", minimum=0),
    }

    @classmethod
    def positions(cls, table: dict, *, count: int, seed: int, radius: float) -> np.ndarray:
        low, high = np.asarray(table["low"]), np.asarray(table["high"])
        if np.any(high <= low):
            raise ScenarioError(f"{PATH}.high", "must exceed low on every axis")
        # Agents lie wholly inside the box: their centres are drawn from it shrunk by a radius.
        thin = np.flatnonzero(high - low < 2.0 * radius)
        if thin.size:
            axis = int(thin[0])
            raise ScenarioError(f"{PATH}.high", f"the box is {high[axis] - low[axis]:g} m wide "
                                                f"along {'xyz'[axis]}, narrower than an agent (2 "
                                                f"x agents.radius = {2.0 * radius:g} m); widen "
                                                "low/high on that axis")
        min_distance = table.get("min_distance", 3.0 * radius)
        points = shapes.random_box(low=low + radius, high=high - radius, count=count,
                                   min_distance=max(min_distance, 2.0 * radius),
                                   rng=np.random.default_rng(seed))
        if points is None:
            raise ScenarioError(PATH, f"could not place {count} agents {min_distance:g} m apart "
                                      "in the box; enlarge low/high or lower min_distance")
        return points
