"""PNG figures of a run: trajectories in the paper's style, cost history, deviation from the plan.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot), so nothing here touches
matplotlib's global backend or needs a display. 3D scenarios are drawn in their x-y projection.
Each ``*_png`` function builds its figure with the matching ``*_figure`` function and writes it
atomically.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from mascot_mj.io import atomic_path
from mascot_mj.scenario import Obstacle, Scenario

FIGURE_SIZE = (6.4, 4.8)
DPI = 100

#: The paper's colours: start opaque blue, final opaque orange, intermediate translucent.
START_COLOUR = "tab:blue"
FINAL_COLOUR = "tab:orange"
INTERMEDIATE_ALPHA = 0.12
REFERENCE_COLOUR = "black"
OBSTACLE_COLOUR = "0.55"
HIDDEN_COLOUR = "tab:red"
#: Margin around the drawn content, in agent radii.
MARGIN_RADII = 3.0


def _figure() -> tuple[Figure, Axes]:
    figure = Figure(figsize=FIGURE_SIZE, dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)  # attaches itself: Agg, whatever pyplot's backend is
    return figure, figure.add_subplot()


def save_png(figure: Figure, path: str | Path) -> Path:
    """Write ``figure`` as a PNG of FIGURE_SIZE x DPI pixels, atomically; return the path."""
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=DPI)
    return path


def _discs(axes: Axes, centres: np.ndarray, radius: float, colour, alpha: float) -> None:
    """Agents as discs of their true radius at ``centres`` (K, 2), in data units."""
    diameters = np.full(len(centres), 2 * radius)
    axes.add_collection(EllipseCollection(
        diameters, diameters, np.zeros(len(centres)), units="xy", offsets=centres,
        offset_transform=axes.transData, facecolors=colour, edgecolors="none", alpha=alpha))


def _footprint(obstacle: Obstacle) -> np.ndarray:
    """Corners (2, 2), low then high, of an obstacle's x-y bounding box."""
    half = np.full(2, obstacle.radius) if obstacle.half_size is None else obstacle.half_size[:2]
    return np.stack([obstacle.centre[:2] - half, obstacle.centre[:2] + half])


def _obstacle_patch(obstacle: Obstacle) -> Circle | Rectangle:
    """x-y footprint of an obstacle: modelled filled grey, unmodelled dashed red."""
    style = (dict(facecolor=OBSTACLE_COLOUR, edgecolor=OBSTACLE_COLOUR) if obstacle.modelled
             else dict(facecolor="none", edgecolor=HIDDEN_COLOUR, linestyle="--", linewidth=1.5))
    if obstacle.half_size is None:
        return Circle(obstacle.centre[:2], obstacle.radius, **style)
    low, high = _footprint(obstacle)
    return Rectangle(low, *(high - low), **style)


def _label_weights(axes: Axes, references: np.ndarray, weights: np.ndarray, *,
                   centre: np.ndarray) -> None:
    """Write each reference point's weight beside it (M, 2), on the side facing ``centre``,
    so that labels of points on the edge stay inside the axes."""
    for point, weight in zip(references, weights, strict=True):
        right, up = point >= centre
        axes.annotate(f"b = {weight:.3g}", point, xytext=(-8 if right else 8, -8 if up else 8),
                      textcoords="offset points", ha="right" if right else "left",
                      va="top" if up else "bottom", fontsize="small",
                      bbox=dict(boxstyle="round", facecolor="white", alpha=0.8, linewidth=0))


def trajectories_figure(scenario: Scenario, positions: np.ndarray, *, title: str | None = None,
                        snapshots: int = 20) -> Figure:
    """Agents at the start (opaque blue), at the end (opaque orange) and in between (translucent).

    Parameters
    ----------
    scenario : Scenario
        The problem: agent radius, terminal reference points (crosses, labelled with their
        weight when the weights differ), obstacles (modelled grey, unmodelled dashed red).
    positions : np.ndarray
        Positions (T, N, d); only x and y are drawn.
    title : str, optional
        Axes title; default the scenario name.
    snapshots : int
        Number of intermediate instants drawn, evenly spaced.

    Returns
    -------
    Figure
    """
    positions = np.asarray(positions, dtype=float)[..., :2]
    radius = scenario.agents.radius
    figure, axes = _figure()
    # Intermediate instants shade from the start colour to the final one, to show the direction.
    start_rgb, final_rgb = np.array(to_rgb(START_COLOUR)), np.array(to_rgb(FINAL_COLOUR))
    inner = np.unique(np.linspace(0, len(positions) - 1, snapshots + 2).round().astype(int))[1:-1]
    for step in inner:
        fade = step / (len(positions) - 1)
        _discs(axes, positions[step], radius, (1 - fade) * start_rgb + fade * final_rgb,
               INTERMEDIATE_ALPHA)
    _discs(axes, positions[0], radius, START_COLOUR, 1.0)
    _discs(axes, positions[-1], radius, FINAL_COLOUR, 1.0)

    references = scenario.terminal.placed_shape.points[:, :2]
    axes.scatter(*references.T, marker="x", color=REFERENCE_COLOUR, s=30, zorder=3)
    for obstacle in scenario.obstacles:
        axes.add_patch(_obstacle_patch(obstacle))
    # Discs are collections, which do not update the data limits: set them from the content.
    points = np.concatenate([positions.reshape(-1, 2), references,
                             *(_footprint(o) for o in scenario.obstacles)])
    margin = MARGIN_RADII * radius
    axes.set_xlim(points[:, 0].min() - margin, points[:, 0].max() + margin)
    axes.set_ylim(points[:, 1].min() - margin, points[:, 1].max() + margin)
    axes.set_aspect("equal")
    weights = scenario.terminal.shape.weights
    if not np.allclose(weights, weights[0]):
        _label_weights(axes, references, weights, centre=(points.min(axis=0)
                                                          + points.max(axis=0)) / 2)

    handles = [Line2D([], [], marker="o", linestyle="", color=START_COLOUR, label="start"),
               Line2D([], [], marker="o", linestyle="", color=FINAL_COLOUR, label="final"),
               Line2D([], [], marker="x", linestyle="", color=REFERENCE_COLOUR,
                      label="reference")]
    if any(o.modelled for o in scenario.obstacles):
        handles.append(Patch(color=OBSTACLE_COLOUR, label="obstacle"))
    if any(not o.modelled for o in scenario.obstacles):
        handles.append(Patch(facecolor="none", edgecolor=HIDDEN_COLOUR, linestyle="--",
                             label="unmodelled obstacle"))
    axes.legend(handles=handles, loc="best", fontsize="small")
    axes.set(xlabel="x (m)", ylabel="y (m)", title=scenario.name if title is None else title)
    return figure


def trajectories_png(scenario: Scenario, positions: np.ndarray, path: str | Path, *,
                     title: str | None = None) -> Path:
    """Write :func:`trajectories_figure` of positions (T, N, d) to ``path``; return it."""
    return save_png(trajectories_figure(scenario, positions, title=title), path)


def cost_history_figure(history: np.ndarray, names: Sequence[str], *,
                        title: str | None = None) -> Figure:
    """One line per cost term that is ever nonzero, against the iteration, log scale.

    ``history`` is (K, n): term ``names[j]`` (n names, e.g. ``plan.npz``'s ``cost_terms``) at
    iteration k. A term named ``"total"`` is drawn black and thicker.
    """
    history = np.asarray(history, dtype=float)
    if history.ndim != 2 or history.shape[1] != len(names):
        raise ValueError(f"history must have shape (K, {len(names)}) to match names, "
                         f"got {history.shape}")
    figure, axes = _figure()
    for column, name in enumerate(names):
        values = history[:, column]
        if not np.any(values):
            continue
        style = dict(color="black", linewidth=2) if name == "total" else {}
        axes.plot(np.arange(len(values)), values, label=str(name), **style)
    axes.set_yscale("log")
    axes.set(xlabel="iteration", ylabel="cost", title=title)
    axes.legend(fontsize="small")
    return figure


def cost_history_png(history: np.ndarray, names: Sequence[str], path: str | Path, *,
                     title: str | None = None) -> Path:
    """Write :func:`cost_history_figure` of ``history`` (K, n) to ``path``; return it."""
    return save_png(cost_history_figure(history, names, title=title), path)


def deviation_figure(times: np.ndarray, curves: Mapping[str, np.ndarray], *,
                     title: str | None = None) -> Figure:
    """Deviation from the plan against time, one line per run (open loop, tracked, ...).

    ``times`` is (T,), s; ``curves`` maps a label to its deviation (T,), m, e.g. the largest
    ``|p_run - p_plan|`` over agents at each instant.
    """
    times = np.asarray(times, dtype=float)
    figure, axes = _figure()
    for label, deviation in curves.items():
        deviation = np.asarray(deviation, dtype=float)
        if deviation.shape != times.shape:
            raise ValueError(f"curve {label!r} must have shape {times.shape} like times, "
                             f"got {deviation.shape}")
        axes.plot(times, deviation, label=label)
    axes.set(xlabel="time (s)", ylabel="deviation from plan (m)", title=title)
    axes.set_ylim(bottom=0)
    axes.legend(fontsize="small")
    return figure


def deviation_png(times: np.ndarray, curves: Mapping[str, np.ndarray], path: str | Path, *,
                  title: str | None = None) -> Path:
    """Write :func:`deviation_figure` of ``curves`` (label -> (T,)) to ``path``; return it."""
    return save_png(deviation_figure(times, curves, title=title), path)


#: Width of one keyframe panel in a keyframe strip, inches.
KEYFRAME_PANEL_WIDTH = 3.2


def keyframe_strip_figure(scenario: Scenario, positions: np.ndarray, *,
                          title: str | None = None) -> Figure:
    """The formation at each keyframe, one panel per keyframe, in the scenario's dimension.

    Each panel shows the agents (dots) at the keyframe's state of ``positions`` (S + 1, N, d) and
    the keyframe's reference points placed as the agents must end there (crosses), captioned
    with the keyframe's time, hold and worst miss (largest distance from an agent to
    its nearest reference point). 3D panels are perspective views with equal axis scales and
    labelled x, y, z axes in metres.
    """
    keyframes = scenario.keyframes
    count = len(keyframes)
    three_d = scenario.dimension == 3
    figure = Figure(figsize=(KEYFRAME_PANEL_WIDTH * count, KEYFRAME_PANEL_WIDTH + 0.8), dpi=DPI,
                    layout="constrained")
    FigureCanvasAgg(figure)
    colours = [f"C{k % 10}" for k in range(count)]
    everything = np.concatenate([positions.reshape(-1, scenario.dimension),
                                 *(k.placed_shape.points for k in keyframes)])
    pad = 0.05 * (everything.max(axis=0) - everything.min(axis=0)).max() + scenario.agents.radius
    low, high = everything.min(axis=0) - pad, everything.max(axis=0) + pad
    for k, keyframe in enumerate(keyframes):
        axes = figure.add_subplot(1, count, k + 1, projection="3d" if three_d else None)
        agents = positions[keyframe.step]
        references = keyframe.placed_shape.points
        miss = np.sqrt(((agents[:, None] - references[None]) ** 2).sum(-1).min(axis=1)).max()
        axes.scatter(*references.T, marker="x", color=REFERENCE_COLOUR, s=14, linewidths=0.8)
        axes.scatter(*agents.T, color=colours[k], s=10)
        hold = f", hold {keyframe.hold:g} s" if keyframe.hold else ""
        axes.set_title(f"t = {keyframe.time:g} s{hold}\nworst miss {miss:.2g} m", fontsize=9)
        axes.set_xlabel("x (m)")
        axes.set_ylabel("y (m)")
        for axis, setter in enumerate(("set_xlim", "set_ylim", "set_zlim")[:scenario.dimension]):
            getattr(axes, setter)(low[axis], high[axis])
        if three_d:
            axes.set_zlabel("z (m)")
            axes.set_box_aspect(tuple(high - low), zoom=0.85)  # metres equal on every axis
            axes.view_init(elev=20, azim=-70)
        else:
            axes.set_aspect("equal")
    if title:
        figure.suptitle(title)
    return figure


def keyframe_strip_png(scenario: Scenario, positions: np.ndarray, path: str | Path, *,
                       title: str | None = None) -> Path:
    """:func:`keyframe_strip_figure` written to ``path``."""
    return save_png(keyframe_strip_figure(scenario, positions, title=title), path)
