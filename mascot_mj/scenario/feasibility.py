"""Can N agents of radius r take up a formation without overlapping? Checked before solving.

The transport plan sends ``n_j = b_j N`` agents to reference point z_j (its weight b_j times the
agent count). Agents sitting exactly on their points overlap when two points that each take a
whole agent (n_j >= 1) are closer than a diameter 2r, and when a point takes more than one agent
(``M < N`` weighted points, a split): those agents must spread into a cluster around it.

A formation is **infeasible** when no placement keeps every agent within its point's catchment
(half the distance from the point to its nearest other point, so each agent stays nearer its own
point than any other and the shape is still recognisable; unbounded for a single point) without
two discs overlapping. Two necessary conditions are checked, so a refusal is never wrong:

* a point's share fits its catchment: n_j discs of radius r are disjoint inside the ball of
  radius ``rho_j + r``, so ``n_j r^d <= (rho_j + r)^d`` (volumes);
* neighbouring whole points leave room: agents on z_j and on its nearest whole neighbour z_k can
  be at most ``|z_j - z_k| + rho_j + rho_k`` apart, which must reach 2r.

Otherwise the formation is ``"clear"`` (agents on their points do not touch), ``"clustered"``
(some point takes more than one agent; they need a cluster of radius at least
``r (n^(1/d) - 1)``) or ``"overlap"`` (two points closer than a diameter: agents on them overlap by
``2r - distance``; the plan will show it). A shape matched box-normalised is ``"scale-free"``:
any formation fits once the agents spread wide enough (``min_extent``).

All of it is O(M log M) (two nearest-neighbour queries on a KD-tree).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from mascot_mj.errors import ScenarioError

if TYPE_CHECKING:
    from mascot_mj.scenario.load import Scenario

#: Shares within this of a whole agent count as one (weights are floats).
SHARE_TOLERANCE = 1e-9
#: Point pairs up to which nearest neighbours are found from all distances rather than a
#: KD-tree (whose construction dominates for the small formations of a many-keyframe show).
BRUTE_FORCE_PAIRS = 4096


def _nearest(points: np.ndarray, among: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each of ``points`` (K, d) to its nearest *other* point of ``among`` and that
    point's index; inf and -1 when ``among`` has no other point."""
    if len(among) < 2:
        return np.full(len(points), np.inf), np.full(len(points), -1)
    if len(points) * len(among) <= BRUTE_FORCE_PAIRS:
        distances = cdist(points, among)
        neighbours = np.argsort(distances, axis=1, kind="stable")[:, 1]
        return distances[np.arange(len(points)), neighbours], neighbours
    distances, neighbours = cKDTree(among).query(points, k=2)
    return distances[:, 1], neighbours[:, 1]


def assess(points: np.ndarray, weights: np.ndarray, *, count: int, radius: float,
           scale_free: bool = False, field: str = "terminal.shape") -> dict:
    """Feasibility of a formation for ``count`` agents of ``radius``.

    Parameters
    ----------
    points : np.ndarray
        Reference points (M, d), m, as they are matched (distances are what matter).
    weights : np.ndarray
        Their weights (M,), summing to one.
    count : int
        Number of agents N.
    radius : float
        Agent radius r, m.
    scale_free : bool
        The shape is matched box-normalised (any size fits); only ``min_extent`` is assessed.
    field : str
        Field named by the error.

    Returns
    -------
    dict
        ``status`` (``"clear"``, ``"clustered"``, ``"overlap"`` or ``"scale-free"``);
        ``closest_points`` ([j, k] indices of the closest two points that each take a whole
        agent, None if fewer than two do) and ``closest_distance`` (m); ``overlap`` (m, how far
        agents sitting on those two points overlap, 0 when they do not); ``largest_share``
        (agents sent to the busiest point, b_j N) and ``busiest_point``; ``cluster_radius`` (m,
        the least radius of the ball of centres that holds that share without overlap, by
        volume); ``catchment`` (m, the busiest point's, None for one point); with
        ``scale_free``, ``min_extent`` (m, the bounding-box side of the formation at which
        agents on the closest points just touch, None without such points); ``warning`` (one
        line, None when clear or clustered).

    Raises
    ------
    ScenarioError
        When the formation is infeasible (see the module notes), naming ``field`` and the
        figures.
    """
    points = np.asarray(points, dtype=float)
    weights = np.asarray(weights, dtype=float)
    dimension = points.shape[1]
    # Coincident points are one point with their weights summed.
    present = np.flatnonzero(weights > 0)
    unique, first, inverse = np.unique(points[present], axis=0, return_index=True,
                                       return_inverse=True)
    original = present[first]
    shares = np.bincount(inverse.ravel(), weights=weights[present]) * count

    catchment = _nearest(unique, unique)[0] / 2.0
    busiest = int(np.argmax(shares))
    largest = float(shares[busiest])
    cluster_radius = radius * (largest ** (1.0 / dimension) - 1.0) if largest > 1 else 0.0
    whole = np.flatnonzero(shares >= 1.0 - SHARE_TOLERANCE)
    gaps, neighbours = _nearest(unique[whole], unique[whole])
    closest = int(np.argmin(gaps)) if len(whole) > 1 else None
    report = {
        "closest_points": None if closest is None else
        sorted([int(original[whole[closest]]), int(original[whole[neighbours[closest]]])]),
        "closest_distance": None if closest is None else float(gaps[closest]),
        "overlap": 0.0 if closest is None else max(0.0, 2.0 * radius - float(gaps[closest])),
        "largest_share": largest,
        "busiest_point": int(original[busiest]),
        "cluster_radius": cluster_radius,
        "catchment": None if math.isinf(catchment[busiest]) else float(catchment[busiest]),
    }
    if scale_free:
        extent = float((unique.max(axis=0) - unique.min(axis=0)).max())
        report["min_extent"] = (None if closest is None or gaps[closest] == 0 else
                                extent * 2.0 * radius / float(gaps[closest]))
        return {"status": "scale-free", **report, "warning": None}

    # Volume condition, in a form that stays finite: n^(1/d) r <= rho + r.
    crowded = shares ** (1.0 / dimension) * radius > (catchment + radius) * (1.0 + 1e-12)
    if crowded.any():
        j = int(np.flatnonzero(crowded)[np.argmax(shares[crowded])])
        needed = radius * (shares[j] ** (1.0 / dimension) - 1.0)
        raise ScenarioError(field, f"infeasible formation: point {int(original[j])} takes "
                                   f"{shares[j]:.4g} agents of radius {radius:g} m, which need a "
                                   f"cluster of radius >= {needed:.3g} m, but its nearest other "
                                   f"point is only {2 * catchment[j]:.3g} m away; spread the "
                                   "points, reduce agents.radius or agents.count")
    if closest is not None:
        reach = gaps + catchment[whole] + catchment[whole[neighbours]]
        blocked = reach < 2.0 * radius * (1.0 - 1e-12)
        if blocked.any():
            i = int(np.argmin(np.where(blocked, gaps, np.inf)))
            pair = sorted([int(original[whole[i]]), int(original[whole[neighbours[i]]])])
            raise ScenarioError(field, f"infeasible formation: points {pair[0]} and {pair[1]} "
                                       f"are {gaps[i]:.3g} m apart, so agents of radius "
                                       f"{radius:g} m on them overlap even at the edges of their "
                                       "catchments; spread the points (at least "
                                       f"{2 * radius:g} m apart) or reduce agents.radius")
    if report["overlap"] > 0:
        j, k = report["closest_points"]
        status, warning = "overlap", (
            f"{field}: points {j} and {k} are {report['closest_distance']:.3g} m apart, less "
            f"than an agent diameter ({2 * radius:g} m): agents matched to them overlap by "
            f"{report['overlap']:.3g} m at the targets")
    elif largest > 1.0 + SHARE_TOLERANCE:
        status, warning = "clustered", None
    else:
        status, warning = "clear", None
    return {"status": status, **report, "warning": warning}


def reach(points: np.ndarray, weights: np.ndarray, start: np.ndarray | cKDTree, *,
          max_accel: float, time: float, dt: float) -> dict:
    """How far beyond the agents' reach a formation's points lie at ``time``.

    Agents start at rest and accelerate at most ``max_accel`` per axis, so after ``time`` s an
    agent is at most ``max_accel * time * (time + dt) / 2`` from its start along every axis
    (the semi-implicit Euler bound over control steps of ``dt``; the exact motion travels
    less). A point (M, d) with weight > 0 farther than that from every start (N, d), in the
    largest-axis (Chebyshev) distance, cannot be reached: an agent sent to it misses it by at
    least the difference. ``start`` may be given as a KD-tree of the starts, built once for
    every keyframe.

    Returns
    -------
    dict
        ``reach`` (m), ``farthest_point`` (index of the point farthest from every start),
        ``farthest_distance`` (m, along one axis) and ``shortfall`` (m, how far beyond the
        reach it lies; 0 when every point is reachable).
    """
    limit = max_accel * time * (time + dt) / 2.0
    present = np.flatnonzero(np.asarray(weights) > 0)
    tree = start if isinstance(start, cKDTree) else cKDTree(start)
    distances, _ = tree.query(np.asarray(points)[present], p=np.inf)
    worst = int(np.argmax(distances))
    return {"reach": limit, "farthest_point": int(present[worst]),
            "farthest_distance": float(distances[worst]),
            "shortfall": max(0.0, float(distances[worst]) - limit)}


def _check_reach(entry: dict, *, max_accel: float, time: float, error_limit: float | None,
                 assignment: bool, field: str) -> str | None:
    """Refuse an unreachable formation whose guaranteed miss fails ``error_limit``
    (``safety.max_formation_error``; with one point per agent, where an agent's place is its
    point); otherwise one warning line when it is unreachable, else None."""
    if entry["shortfall"] <= 1e-9 * max(1.0, entry["reach"]):
        return None
    problem = (f"point {entry['farthest_point']} is {entry['farthest_distance']:.4g} m (along "
               f"one axis) from every agent's start, but agents with agents.max_accel = "
               f"{max_accel:g} m/s^2 travel at most {entry['reach']:.4g} m by t = {time:g} s")
    if assignment and error_limit is not None and entry["shortfall"] > error_limit:
        raise ScenarioError(field, f"unreachable formation: {problem}, so it is missed by more "
                                   f"than safety.max_formation_error = {error_limit:g} m; move "
                                   "it closer, reach it later or raise agents.max_accel")
    return f"{field}: unreachable formation: {problem}; the plan misses it"


def spacing(report: dict, *, min_distance: float, allow: bool, field: str) -> str | None:
    """Refuse a formation denser than ``safety.min_distance`` unless ``allow``.

    Agents on two whole points closer than ``min_distance`` (``report`` from :func:`assess`:
    ``closest_points``, ``closest_distance``), or two agents sent to one point
    (``largest_share`` > 1), cannot take up the formation and keep their distance, so the plan
    misses it.

    Returns
    -------
    str or None
        With ``allow``, one warning line (None when the formation is not dense).

    Raises
    ------
    ScenarioError
        Without ``allow``, naming ``field``, the points, their spacing and the limit.
    """
    fix = ("or set safety.allow_dense_formations = true to plan it anyway (the plan then "
           "misses it; mascot-mj check reports by how much)")
    slack = 1e-9 * max(1.0, min_distance)
    if report["closest_distance"] is not None and (
            report["closest_distance"] < min_distance - slack):
        j, k = report["closest_points"]
        problem = (f"points {j} and {k} are {report['closest_distance']:.3g} m apart, closer "
                   f"than safety.min_distance = {min_distance:g} m, so agents cannot take up "
                   "this formation and keep their distance")
        remedy = ("; spread the points (a larger shape or fewer points) or lower "
                  f"safety.min_distance, {fix}")
    elif report["largest_share"] > 1.0 + SHARE_TOLERANCE and min_distance > 0:
        problem = (f"point {report['busiest_point']} takes {report['largest_share']:.4g} "
                   f"agents, which must stay safety.min_distance = {min_distance:g} m apart, so "
                   "they cannot all reach it")
        remedy = f"; give one point per agent, {fix}"
    else:
        return None
    if not allow:
        raise ScenarioError(field, problem + remedy)
    return f"{field}: {problem} (safety.allow_dense_formations = true)"


def _keyframe_fields(scenario: Scenario) -> list[str]:
    """How errors name each keyframe's shape: ``keyframes[k].shape`` in a show, else the one
    keyframe is the terminal shape."""
    if "keyframes" in scenario.config:
        return [f"keyframes[{k}].shape" for k in range(len(scenario.keyframes))]
    return ["terminal.shape"]


def formations(scenario: Scenario) -> dict:
    """:func:`assess` of every keyframe formation (as placed; the last is the terminal shape) and,
    when costed, the running shape (as matched: scale-free with ``normalise = "box"``):
    ``{"terminal": {...}, "keyframes[k]": {...} for each earlier keyframe, "running": {...}}``.

    Each keyframe's entry also records the agents' :func:`reach` by its time and, with
    ``[safety]``, ``min_distance`` after passing :func:`spacing`; its ``warning`` joins the
    warnings of each check (overlap, dense but allowed, unreachable).

    Raises
    ------
    ScenarioError
        When a formation is infeasible, (unless allowed) denser than ``safety.min_distance``,
        or, in a show with one point per agent, so far out of reach that it must miss by more
        than ``safety.max_formation_error``.
    """
    agents = {"count": scenario.agents.count, "radius": scenario.agents.radius}
    safety = scenario.safety
    result = {}
    fields = _keyframe_fields(scenario)
    starts = cKDTree(scenario.agents.start)
    for k, (keyframe, field) in enumerate(zip(scenario.keyframes, fields, strict=True)):
        shape = keyframe.placed_shape
        entry = assess(shape.points, shape.weights, **agents, field=field)
        warnings = [entry["warning"]]
        if safety is not None:
            warnings.append(spacing(entry, min_distance=safety.min_distance,
                                    allow=safety.allow_dense_formations, field=field))
            entry["min_distance"] = safety.min_distance
        entry["reach"] = reach(shape.points, shape.weights, starts,
                               max_accel=scenario.agents.max_accel, time=keyframe.time,
                               dt=scenario.horizon.dt)
        warnings.append(_check_reach(
            entry["reach"], max_accel=scenario.agents.max_accel, time=keyframe.time,
            error_limit=None if safety is None else safety.max_formation_error,
            assignment=len(shape.weights) == scenario.agents.count
            and bool(np.all(shape.weights == shape.weights[0])), field=field))
        entry["warning"] = "; ".join(w for w in warnings if w) or None
        last = k == len(scenario.keyframes) - 1
        result["terminal" if last else f"keyframes[{k}]"] = entry
    result = {"terminal": result.pop("terminal"), **result}
    if scenario.costs.running_shape > 0:
        shape = scenario.running.shape
        result["running"] = assess(shape.points, shape.weights, **agents,
                                   scale_free=scenario.running.normalise == "box",
                                   field="running.shape")
    return result
