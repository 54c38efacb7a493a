"""PNG figures of a run: trajectories in the paper's style, cost history, deviation from the plan.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot), so nothing here touches
matplotlib's global backend or needs a display. A planar scenario is drawn in the x-y plane with
agents as discs of their radius; a 3D scenario on mplot3d axes (x, y, z in metres, equal aspect).
Legends sit outside the axes, below the data. Each ``*_png`` function builds its figure with
the matching ``*_figure`` function and writes it atomically.

Building blocks for further figures: :func:`new_figure` (2D or 3D axes), :func:`draw_agents`
(a formation at one instant, sized for its agent count), :func:`draw_references`,
:func:`draw_obstacles`, :func:`legend_outside` and :func:`save_png`. :func:`write_run_figures`
writes those of a run directory's stages.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle
from mpl_toolkits.mplot3d import Axes3D

from mascot_mj.io import atomic_path, unpack_states
from mascot_mj.scenario import Obstacle, Scenario
from mascot_mj.scenario.obstacles import OBSTACLES
from mascot_mj.show.safety import places

FIGURE_SIZE = (6.4, 4.8)
DPI = 100

#: The paper's colours: start opaque blue, final opaque orange, intermediate translucent.
START_COLOUR = "tab:blue"
FINAL_COLOUR = "tab:orange"
INTERMEDIATE_ALPHA = 0.12
#: Reference points: thin translucent crosses under the agents, so an agent on its target
#: covers it and a cross never hides an agent.
REFERENCE_COLOUR = "black"
REFERENCE_ALPHA = 0.6
OBSTACLE_COLOUR = "0.55"
HIDDEN_COLOUR = "tab:red"
#: Drawing order: intermediate instants, references, obstacles, start, final agents on top.
ZORDER = {"intermediate": 1.0, "reference": 1.5, "obstacle": 1.8, "start": 2.0, "final": 2.5}
#: Margin around the drawn content, in agent radii.
MARGIN_RADII = 3.0
#: Least drawn agent radius, in points; smaller agents are drawn at this size (and say so).
MIN_AGENT_POINTS = 1.0
#: A reference cross spans this fraction of an agent's drawn diameter.
REFERENCE_SPAN = 0.8
#: 3D view: elevation and azimuth, degrees.
VIEW_3D = (25.0, -60.0)
POINTS_PER_INCH = 72.0


def new_figure(*, dimension: int = 2) -> tuple[Figure, Axes]:
    """A FIGURE_SIZE figure on its own Agg canvas, with 2D axes or (``dimension = 3``) mplot3d
    axes drawn in the order of their artists' ``zorder``."""
    if dimension not in (2, 3):
        raise ValueError(f"dimension must be 2 or 3, got {dimension!r}")
    figure = Figure(figsize=FIGURE_SIZE, dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)  # attaches itself: Agg, whatever pyplot's backend is
    if dimension == 2:
        return figure, figure.add_subplot()
    axes = figure.add_subplot(projection="3d", computed_zorder=False)
    axes.view_init(*VIEW_3D)
    return figure, axes


def save_png(figure: Figure, path: str | Path) -> Path:
    """Write ``figure`` as a PNG of FIGURE_SIZE x DPI pixels, atomically; return the path."""
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=DPI)
    return path


#: Legend entries fit side by side below the axes up to this many characters in all.
LEGEND_ROW_CHARACTERS = 72


def legend_outside(figure: Figure, handles: Sequence) -> Legend:
    """A legend of ``handles`` below the axes, never on the data (the constrained layout
    shrinks the axes to make room): as many columns as fit LEGEND_ROW_CHARACTERS."""
    labels = [handle.get_label() for handle in handles]
    if sum(len(label) + 6 for label in labels) <= LEGEND_ROW_CHARACTERS:
        columns = len(labels)
    else:
        columns = LEGEND_ROW_CHARACTERS // (max(map(len, labels)) + 6)
    return figure.legend(handles=handles, loc="outside lower center",
                         ncols=max(1, min(columns, len(labels))), fontsize="small")


@dataclass(frozen=True)
class AgentSize:
    """How big agents are drawn: ``radius`` in data units (m) and ``points`` (their radius in
    typographic points); ``enlarged`` when the true radius would be below MIN_AGENT_POINTS."""

    radius: float
    points: float
    enlarged: bool


def agent_size(axes: Axes, radius: float) -> AgentSize:
    """Drawn size of agents of ``radius`` m on ``axes``, whose limits and aspect are final.

    The true radius when it is at least MIN_AGENT_POINTS on the page, else that minimum: at a
    thousand agents in a wide arena true discs would be invisible dots.
    """
    figure = axes.get_figure()
    figure.draw_without_rendering()  # runs the layout, so the axes' size is final
    box = axes.get_window_extent()
    if isinstance(axes, Axes3D):
        # mplot3d fits the unit box diagonal into the axes: a conservative scale.
        spans = np.ptp([axes.get_xlim3d(), axes.get_ylim3d(), axes.get_zlim3d()], axis=1)
        pixels_per_unit = min(box.width, box.height) / (np.sqrt(3) * spans.max())
    else:
        origin, unit = axes.transData.transform([[0.0, 0.0], [1.0, 1.0]])
        pixels_per_unit = np.abs(unit - origin).min()
    points_per_unit = pixels_per_unit * POINTS_PER_INCH / figure.dpi
    points = radius * points_per_unit
    if points >= MIN_AGENT_POINTS:
        return AgentSize(radius, points, enlarged=False)
    return AgentSize(MIN_AGENT_POINTS / points_per_unit, MIN_AGENT_POINTS, enlarged=True)


def draw_agents(axes: Axes, centres: np.ndarray, size: AgentSize, colour, *, alpha: float = 1.0,
                zorder: float = ZORDER["final"]) -> None:
    """Agents at ``centres`` (K, d): discs of ``size.radius`` in data units on 2D axes, points
    of ``size.points`` on 3D axes."""
    centres = np.asarray(centres, dtype=float)
    if isinstance(axes, Axes3D):
        axes.scatter(*centres.T, s=(2 * size.points) ** 2, color=colour, alpha=alpha,
                     edgecolors="none", depthshade=False, zorder=zorder)
        return
    diameters = np.full(len(centres), 2 * size.radius)
    axes.add_collection(EllipseCollection(
        diameters, diameters, np.zeros(len(centres)), units="xy", offsets=centres[:, :2],
        offset_transform=axes.transData, facecolors=colour, edgecolors="none", alpha=alpha,
        zorder=zorder))


def draw_references(axes: Axes, points: np.ndarray, size: AgentSize) -> None:
    """Reference points (M, d) as thin translucent crosses a little smaller than an agent,
    under the agents."""
    span = REFERENCE_SPAN * 2 * size.points
    axes.scatter(*np.asarray(points, dtype=float).T, marker="+", s=span ** 2,
                 linewidths=float(np.clip(span / 8, 0.3, 1.0)), color=REFERENCE_COLOUR,
                 alpha=REFERENCE_ALPHA, zorder=ZORDER["reference"],
                 **({"depthshade": False} if isinstance(axes, Axes3D) else {}))


def _obstacle_style(obstacle: Obstacle) -> dict:
    """Modelled obstacles filled grey, unmodelled ones dashed red."""
    return (dict(facecolor=OBSTACLE_COLOUR, edgecolor=OBSTACLE_COLOUR) if obstacle.modelled
            else dict(facecolor="none", edgecolor=HIDDEN_COLOUR, linestyle="--", linewidth=1.5))


def _obstacle_patch(obstacle: Obstacle) -> Circle | Rectangle:
    """x-y footprint of an obstacle, as its kind outlines it."""
    style = _obstacle_style(obstacle)
    outline = OBSTACLES[obstacle.kind].outline(obstacle)
    if outline.radius is not None:
        return Circle(outline.centre, outline.radius, zorder=ZORDER["obstacle"], **style)
    low, high = outline.centre - outline.half, outline.centre + outline.half
    return Rectangle(low, *(high - low), zorder=ZORDER["obstacle"], **style)


def _obstacle_wireframe(axes: Axes3D, obstacle: Obstacle, heights: tuple[float, float]) -> None:
    """A 3D obstacle as its kind draws it; one unbounded along z spans ``heights``."""
    style = _obstacle_style(obstacle)
    options = dict(color=style["edgecolor"], linewidth=0.6, linestyle=style.get("linestyle", "-"),
                   zorder=ZORDER["obstacle"])
    wireframe = OBSTACLES[obstacle.kind].wireframe(obstacle, heights)
    if wireframe.grid is not None:
        axes.plot_wireframe(*wireframe.grid, rstride=2, cstride=2, **options)
        return
    for segment in wireframe.segments:
        axes.plot(*segment.T, **options)


def _obstacle_bounds(obstacle: Obstacle) -> np.ndarray:
    """Corners (2, d), low then high, of an obstacle's bounding box (a cylinder's footprint)."""
    half = OBSTACLES[obstacle.kind].half_extents(obstacle)
    return np.stack([obstacle.centre - half, obstacle.centre + half])


def draw_obstacles(axes: Axes, scenario: Scenario) -> None:
    """Every obstacle: x-y footprints on 2D axes, wireframes on 3D axes."""
    if not isinstance(axes, Axes3D):
        for obstacle in scenario.obstacles:
            axes.add_patch(_obstacle_patch(obstacle))
        return
    heights = axes.get_zlim3d()
    for obstacle in scenario.obstacles:
        _obstacle_wireframe(axes, obstacle, heights)


def _label_weights(axes: Axes, references: np.ndarray, weights: np.ndarray, *,
                   centre: np.ndarray) -> None:
    """Write each reference point's weight beside it (M, d), on the side facing ``centre``,
    so that labels of points on the edge stay inside the axes."""
    box = dict(boxstyle="round", facecolor="white", alpha=0.8, linewidth=0)
    for point, weight in zip(references, weights, strict=True):
        text = f"b = {weight:.3g}"
        if isinstance(axes, Axes3D):
            axes.text(*point, text, fontsize="small", bbox=box)
            continue
        right, up = point[:2] >= centre[:2]
        axes.annotate(text, point[:2], xytext=(-8 if right else 8, -8 if up else 8),
                      textcoords="offset points", ha="right" if right else "left",
                      va="top" if up else "bottom", fontsize="small", bbox=box)


def _set_limits(axes: Axes, points: np.ndarray, margin: float) -> None:
    """Equal-aspect limits around ``points`` (K, d), ``margin`` data units beyond them, and
    axis labels in metres."""
    low, high = points.min(axis=0) - margin, points.max(axis=0) + margin
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(low[1], high[1])
    axes.set(xlabel="x (m)", ylabel="y (m)")
    if isinstance(axes, Axes3D):
        axes.set_zlim(low[2], high[2])
        axes.set_zlabel("z (m)")
    axes.set_aspect("equal")


def _legend_handles(scenario: Scenario, *, enlarged: bool) -> list:
    note = f" (drawn enlarged; radius {scenario.agents.radius:.3g} m)" if enlarged else ""
    handles = [Line2D([], [], marker="o", linestyle="", color=START_COLOUR, label="start"),
               Line2D([], [], marker="o", linestyle="", color=FINAL_COLOUR,
                      label=f"final{note}"),
               Line2D([], [], marker="+", linestyle="", color=REFERENCE_COLOUR,
                      alpha=REFERENCE_ALPHA, label="reference")]
    if any(o.modelled for o in scenario.obstacles):
        handles.append(Patch(color=OBSTACLE_COLOUR, label="obstacle"))
    if any(not o.modelled for o in scenario.obstacles):
        handles.append(Patch(facecolor="none", edgecolor=HIDDEN_COLOUR, linestyle="--",
                             label="unmodelled obstacle"))
    return handles


def trajectories_figure(scenario: Scenario, positions: np.ndarray, *, title: str | None = None,
                        snapshots: int = 20) -> Figure:
    """Agents at the start (opaque blue), at the end (opaque orange) and in between (translucent).

    Parameters
    ----------
    scenario : Scenario
        The problem: agent radius, terminal reference points (crosses under the agents,
        labelled with their weight when the weights differ), obstacles (modelled grey,
        unmodelled dashed red).
    positions : np.ndarray
        Positions (T, N, d), d the scenario's dimension: d = 2 on x-y axes, d = 3 on 3D axes.
    title : str, optional
        Axes title; default the scenario name.
    snapshots : int
        Number of intermediate instants drawn, evenly spaced.

    Returns
    -------
    Figure
        A matplotlib figure on its own Agg canvas (:func:`new_figure`); :func:`save_png` writes
        it.
    """
    positions = np.asarray(positions, dtype=float)
    d = scenario.dimension
    if positions.ndim != 3 or positions.shape[1:] != (scenario.agents.count, d):
        raise ValueError(f"positions must have shape (T, {scenario.agents.count}, {d}), "
                         f"got {positions.shape}")
    figure, axes = new_figure(dimension=d)
    references = scenario.terminal.placed_shape.points
    # Limits, labels and legend first: the drawn agent size depends on the final layout.
    points = np.concatenate([positions.reshape(-1, d), references,
                             *(_obstacle_bounds(o) for o in scenario.obstacles)])
    _set_limits(axes, points, MARGIN_RADII * scenario.agents.radius)
    axes.set_title(scenario.name if title is None else title)
    legend = legend_outside(figure, _legend_handles(scenario, enlarged=False))
    size = agent_size(axes, scenario.agents.radius)
    if size.enlarged:
        legend.remove()
        legend_outside(figure, _legend_handles(scenario, enlarged=True))

    # Intermediate instants shade from the start colour to the final one, to show the direction.
    start_rgb, final_rgb = np.array(to_rgb(START_COLOUR)), np.array(to_rgb(FINAL_COLOUR))
    inner = np.unique(np.linspace(0, len(positions) - 1, snapshots + 2).round().astype(int))[1:-1]
    for step in inner:
        fade = step / (len(positions) - 1)
        draw_agents(axes, positions[step], size, (1 - fade) * start_rgb + fade * final_rgb,
                    alpha=INTERMEDIATE_ALPHA, zorder=ZORDER["intermediate"])
    draw_references(axes, references, size)
    draw_obstacles(axes, scenario)
    draw_agents(axes, positions[0], size, START_COLOUR, zorder=ZORDER["start"])
    draw_agents(axes, positions[-1], size, FINAL_COLOUR, zorder=ZORDER["final"])
    weights = scenario.terminal.shape.weights
    if not np.allclose(weights, weights[0]):
        _label_weights(axes, references, weights,
                       centre=(points.min(axis=0) + points.max(axis=0)) / 2)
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
    figure, axes = new_figure()
    for column, name in enumerate(names):
        values = history[:, column]
        if not np.any(values):
            continue
        style = dict(color="black", linewidth=2) if name == "total" else {}
        axes.plot(np.arange(len(values)), values, label=str(name), **style)
    axes.set_yscale("log")
    axes.set(xlabel="iteration", ylabel="cost", title=title)
    legend_outside(figure, axes.get_lines())
    return figure


def cost_history_png(history: np.ndarray, names: Sequence[str], path: str | Path, *,
                     title: str | None = None) -> Path:
    """Write :func:`cost_history_figure` of ``history`` (K, n) to ``path``; return it."""
    return save_png(cost_history_figure(history, names, title=title), path)


#: Styles of successive deviation curves, so that coinciding curves all stay visible.
CURVE_STYLES = (dict(linestyle="-", marker="o"), dict(linestyle="--", marker="s"),
                dict(linestyle=":", marker="^"), dict(linestyle="-.", marker="D"))
#: Markers per curve, staggered between curves.
CURVE_MARKERS = 12
#: Curves closer than this (m, or this fraction of their largest value) are called identical.
IDENTICAL_ABSOLUTE, IDENTICAL_RELATIVE = 1e-12, 1e-9


def deviation_figure(times: np.ndarray, curves: Mapping[str, np.ndarray], *,
                     title: str | None = None) -> Figure:
    """Deviation from the plan against time, one line per run (open loop, tracked, ...).

    ``times`` is (T,), s; ``curves`` maps a label to its deviation (T,), m, e.g. the largest
    ``|p_run - p_plan|`` over agents at each instant. Every curve has its own line style and
    staggered markers, and a curve equal to an earlier one is labelled ``(identical to ...)``,
    so that no curve hides another (without disturbances open loop and tracked coincide).
    """
    times = np.asarray(times, dtype=float)
    figure, axes = new_figure()
    drawn: dict[str, np.ndarray] = {}
    for number, (label, deviation) in enumerate(curves.items()):
        deviation = np.asarray(deviation, dtype=float)
        if deviation.shape != times.shape:
            raise ValueError(f"curve {label!r} must have shape {times.shape} like times, "
                             f"got {deviation.shape}")
        twins = [other for other, values in drawn.items() if np.allclose(
            deviation, values, rtol=0,
            atol=IDENTICAL_ABSOLUTE + IDENTICAL_RELATIVE * np.abs(values).max())]
        legend_label = f"{label} (identical to {twins[0]})" if twins else label
        every = max(1, len(times) // CURVE_MARKERS)
        style = CURVE_STYLES[number % len(CURVE_STYLES)]
        axes.plot(times, deviation, label=legend_label, markevery=(number * every // 4, every),
                  markersize=4, fillstyle="none", **style)
        drawn[label] = deviation
    axes.set(xlabel="time (s)", ylabel="deviation from plan (m)", title=title)
    axes.set_ylim(bottom=0)
    legend_outside(figure, axes.get_lines())
    return figure


def deviation_png(times: np.ndarray, curves: Mapping[str, np.ndarray], path: str | Path, *,
                  title: str | None = None) -> Path:
    """Write :func:`deviation_figure` of ``curves`` (label -> (T,)) to ``path``; return it."""
    return save_png(deviation_figure(times, curves, title=title), path)


#: Width of one keyframe panel in a keyframe strip, inches.
KEYFRAME_PANEL_WIDTH = 3.2
#: Most panels of a keyframe strip: a show with more keyframes shows this many, evenly chosen
#: from the first to the last (each 3D panel costs as much to draw as a small figure).
KEYFRAME_PANELS = 8


def keyframe_strip_figure(scenario: Scenario, positions: np.ndarray, *,
                          title: str | None = None) -> Figure:
    """The formation at each keyframe, one panel per keyframe (at most :data:`KEYFRAME_PANELS`),
    in the scenario's dimension.

    Each panel shows the agents (dots) at the keyframe's state of ``positions`` (S + 1, N, d) and
    the keyframe's reference points placed as the agents must end there (crosses), captioned
    with the keyframe's time, hold and worst miss (largest distance from an agent to its place
    in the formation, :func:`mascot_mj.show.safety.places`, as ``mascot-mj check`` measures it
    at the keyframe). 3D panels are perspective views with equal axis scales and labelled x, y,
    z axes in metres. Beyond :data:`KEYFRAME_PANELS` keyframes, that many are shown, evenly
    chosen, and the title says so.
    """
    chosen = np.unique(np.linspace(0, len(scenario.keyframes) - 1,
                                   min(len(scenario.keyframes), KEYFRAME_PANELS)).round()
                       ).astype(int)
    keyframes = [scenario.keyframes[k] for k in chosen]
    if len(keyframes) < len(scenario.keyframes):
        title = (f"{title}: " if title else "") + (f"{len(keyframes)} of "
                                                   f"{len(scenario.keyframes)} keyframes")
    count = len(keyframes)
    three_d = scenario.dimension == 3
    figure = Figure(figsize=(KEYFRAME_PANEL_WIDTH * count, KEYFRAME_PANEL_WIDTH + 0.8), dpi=DPI,
                    layout="constrained")
    FigureCanvasAgg(figure)
    colours = [f"C{k % 10}" for k in chosen]
    everything = np.concatenate([positions.reshape(-1, scenario.dimension),
                                 *(k.placed_shape.points for k in keyframes)])
    pad = 0.05 * (everything.max(axis=0) - everything.min(axis=0)).max() + scenario.agents.radius
    low, high = everything.min(axis=0) - pad, everything.max(axis=0) + pad
    for k, keyframe in enumerate(keyframes):
        axes = figure.add_subplot(1, count, k + 1, projection="3d" if three_d else None)
        agents = positions[keyframe.step]
        references = keyframe.placed_shape.points
        miss = np.linalg.norm(agents - places(keyframe.placed_shape, agents), axis=-1).max()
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


# ---------------------------------------------------------------------------------------------
# The figures of a run directory


def write_run_figures(scenario: Scenario, plan: Mapping[str, np.ndarray],
                      sim: Mapping[str, np.ndarray] | None,
                      tracked: Mapping[str, np.ndarray] | None, *, directory: Path,
                      files: list[Path]) -> None:
    """Write into ``directory`` the figures of the stages a run holds, appending each path to
    ``files`` as soon as it is written (so an interrupt leaves the list of those written).

    ``plan``, ``sim`` and ``tracked`` are the arrays of plan.npz, sim.npz and track.npz (None
    where the stage has not run). Figures: ``trajectories.png`` (the plan),
    ``trajectories_physics.png`` (the tracked run, else the replay), ``keyframes.png`` (a show's
    keyframes), ``cost_history.png`` and ``deviation.png`` (distance from the plan over time,
    when a MuJoCo stage ran).
    """
    plan_positions = unpack_states(plan["states"])[0]
    files.append(trajectories_png(scenario, plan_positions, directory / "trajectories.png",
                                  title=f"{scenario.name}: plan"))
    physics = tracked if tracked is not None else sim
    if physics is not None:
        label = "tracked" if tracked is not None else "open-loop replay"
        files.append(trajectories_png(
            scenario, unpack_states(physics["states"])[0], directory / "trajectories_physics.png",
            title=f"{scenario.name}: MuJoCo, {label}"))
    if len(scenario.keyframes) > 1:
        files.append(keyframe_strip_png(scenario, plan_positions, directory / "keyframes.png",
                                        title=f"{scenario.name}: keyframes (plan)"))
    files.append(cost_history_png(plan["cost_history"], list(plan["cost_terms"]),
                                  directory / "cost_history.png",
                                  title=f"{scenario.name}: cost history"))
    curves = _deviation_curves(plan_positions, sim, tracked)
    if curves:
        files.append(deviation_png(plan["times"], curves, directory / "deviation.png",
                                   title=f"{scenario.name}: distance from the plan"))


def _deviation_curves(plan_positions: np.ndarray, sim: Mapping[str, np.ndarray] | None,
                      tracked: Mapping[str, np.ndarray] | None) -> dict[str, np.ndarray]:
    """Largest distance (T,) over agents from the plan (T, N, d) of each MuJoCo run held: open
    loop in the nominal world, open loop among the disturbances, tracked (from the original
    plan, not from the re-solved plan in force that the loop follows)."""
    def from_plan(states: np.ndarray) -> np.ndarray:
        return np.linalg.norm(unpack_states(states)[0] - plan_positions, axis=-1).max(axis=1)

    curves = {}
    if sim is not None:
        curves["open loop, nominal world"] = sim["deviation"].max(axis=1)
    if tracked is not None:
        curves["open loop, disturbed"] = from_plan(tracked["open_loop_states"])
        curves["tracked"] = from_plan(tracked["states"])
    return curves
