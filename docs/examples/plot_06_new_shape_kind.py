"""
Extending: a new shape kind
===========================

Each kind of target shape is one class in the registry
:data:`~mascot_mj.scenario.shape_kinds.SHAPES`. Registering a class is all it takes: the
loader then checks its fields, the schema (``mascot-mj schema``) lists them, and any scenario
can name the kind. This example adds a regular polygon from this script, runs a scenario that
uses it, and removes the kind again.
"""

# %%
# The class
# ---------
# A :class:`~mascot_mj.scenario.shape_kinds.ShapeKind` declares its fields, each a
# :class:`~mascot_mj.scenario.fields.Field` with a type, default, unit and bounds, and builds
# its points (M, d) from them. The loader has checked every field against its bounds before
# ``points`` is called; ``points`` checks what depends on several fields. A ``count`` field
# tells the loader how many points the table builds before it builds them.

import matplotlib.pyplot as plt
import numpy as np

from mascot_mj import metrics, pipeline
from mascot_mj.errors import ScenarioError
from mascot_mj.media import figures
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve
from mascot_mj.scenario.fields import Field, zeros
from mascot_mj.scenario.schema import schema_rows
from mascot_mj.scenario.shape_kinds import SHAPES, ShapeKind


class Polygon(ShapeKind):
    """``count`` points evenly spaced along the edges of a regular polygon (2D)."""

    name = "polygon"
    fields = {
        "centre": Field("vector", zeros, "m"),
        "radius": Field("float", 1.0, "m", "distance from the centre to a corner", minimum=0,
                        strict_minimum=True),
        "sides": Field("int", 3, doc="number of corners", minimum=3),
        "count": Field("int", doc="points, the corners among them", minimum=3),
        "rotation": Field("float", 0.0, "degrees", "angle of the first corner from +x"),
    }

    @classmethod
    def points(cls, params, path):
        sides, count = params["sides"], params["count"]
        if count % sides:
            raise ScenarioError(f"{path}.count", f"must be a multiple of sides ({sides}), so "
                                "that every corner is a point")
        angles = np.radians(params["rotation"]) + 2 * np.pi * np.arange(sides + 1) / sides
        corners = params["centre"] + params["radius"] * np.c_[np.cos(angles), np.sin(angles)]
        along = np.arange(count // sides) / (count // sides)  # fractions of each edge
        edges = corners[:-1, None] + along[:, None] * (corners[1:] - corners[:-1])[:, None]
        return edges.reshape(-1, 2)


SHAPES.register(Polygon)

# %%
# The schema knows it
# -------------------
# Every field of the new kind is now in the field reference that ``mascot-mj schema`` prints
# (the rows under ``terminal.shape``; ``running.shape`` has the same):

for field, kind, unit, default, meaning in schema_rows():
    if field.startswith("terminal.shape.[polygon]"):
        print(f"{field:40} {kind:6} {unit:8} {default:9} {meaning}")

# %%
# A scenario that uses it
# -----------------------
# The shipped ``circle-in-circle`` with its terminal shape replaced by a pentagon of 25
# points: ``overrides`` may replace a whole table. The loader checks the new table like any
# other; a count that is not a multiple of the sides is refused, naming the field.

pentagon = {"kind": "polygon", "centre": [2.0, 0.0], "radius": 0.8, "sides": 5, "count": 25,
            "rotation": 90.0}
try:
    pipeline.load("circle-in-circle", overrides={"terminal.shape": {**pentagon, "count": 24}})
except ScenarioError as error:
    print("refused:", error)
else:
    raise AssertionError("a count of 24 on 5 sides must be refused")

scenario = pipeline.load("circle-in-circle", overrides={"terminal.shape": pentagon})
points = scenario.terminal.shape.points
assert points.shape == (25, 2)
assert np.allclose(np.linalg.norm(points[::5] - [2.0, 0.0], axis=1), 0.8)  # the corners

solution = solve(Problem(scenario), progress=False)
emd = metrics.terminal_shape_emd(scenario, solution.positions[-1])
print(f"converged {solution.converged} after {solution.iterations} iterations, "
      f"terminal EMD {emd:.2e} m^2")
assert solution.converged
plt.figure(figures.trajectories_figure(scenario, solution.positions,
                                       title="a registered shape kind: polygon"))

# %%
# Removing it
# -----------
# A plug-in or a test that is done with its kind removes it; the name is then unknown again.

SHAPES.unregister("polygon")
try:
    pipeline.load("circle-in-circle", overrides={"terminal.shape": pentagon})
except ScenarioError as error:
    print("after unregister:", error)
else:
    raise AssertionError("an unregistered kind must be refused")
