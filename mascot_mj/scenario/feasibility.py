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

Two nearest-neighbour queries per formation, made for all the keyframes of one point count at
once: all pairs for small formations, one KD-tree of them all for large ones (O(M log M) each).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from mascot_mj.errors import ScenarioError

if TYPE_CHECKING:
    from mascot_mj.scenario.load import Scenario

#: Shares within this of a whole agent count as one (weights are floats).
SHARE_TOLERANCE = 1e-9
#: Point pairs up to which nearest neighbours are found from all distances rather than a
#: KD-tree (whose construction dominates for the small formations of a many-keyframe show).
BRUTE_FORCE_PAIRS = 4096
#: Largest block of pairwise distances built at once (bytes), over formations.
PAIRWISE_CHUNK_BYTES = 4 * 2 ** 20


def _pairwise(points: np.ndarray) -> np.ndarray:
    """Distances between the points of each formation, (K, M, d) -> (K, M, M), the squares
    summed axis by axis as ``scipy.spatial.distance.cdist`` sums them (the same rounding, so
    the same ties)."""
    squares = 0.0
    for axis in range(points.shape[-1]):
        difference = points[:, :, None, axis] - points[:, None, :, axis]
        squares = squares + difference * difference
    return np.sqrt(squares)


def _nearest(points: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each masked point of formations (K, M, d) to the nearest *other* masked
    point of its formation and that point's index, (K, M) each; inf and -1 elsewhere and where a
    formation has no other masked point.

    Formations of few masked points compare all pairs at once (ties go to the lowest index);
    each of the others queries a KD-tree of its own points, so that equidistant neighbours
    resolve as they always have (one tree of all of them picks others on a lattice; the
    loader's point limit bounds how many formations are that large).
    """
    counts = mask.sum(axis=1)
    distances, neighbours = np.full(mask.shape, np.inf), np.full(mask.shape, -1)
    few = np.flatnonzero((counts >= 2) & (counts ** 2 <= BRUTE_FORCE_PAIRS))
    size = points.shape[1]
    step = max(1, PAIRWISE_CHUNK_BYTES // (8 * size * size))
    for start in range(0, len(few), step):
        rows = few[start:start + step]
        pairs = np.where(mask[rows, None, :], _pairwise(points[rows]), np.inf)
        pairs[:, np.arange(size), np.arange(size)] = np.inf
        nearest = pairs.argmin(axis=-1)
        found = np.take_along_axis(pairs, nearest[..., None], axis=-1)[..., 0]
        distances[rows] = np.where(mask[rows], found, np.inf)
        neighbours[rows] = np.where(mask[rows], nearest, -1)
    for row in np.flatnonzero(counts ** 2 > BRUTE_FORCE_PAIRS):
        (columns,) = np.nonzero(mask[row])
        chosen = points[row, columns]
        found, index = cKDTree(chosen).query(chosen, k=2)
        distances[row, columns], neighbours[row, columns] = found[:, 1], columns[index[:, 1]]
    return distances, neighbours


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
    figures = _Figures.of(np.asarray(points, dtype=float)[None],
                          np.asarray(weights, dtype=float)[None], count=count, radius=radius)
    return figures.report(0, scale_free=scale_free, field=field)


@dataclass(frozen=True)
class _Figures:
    """What :func:`assess` reports, found for K formations of M points at once.

    Coincident points are merged into the first of them (their weights summed) and each
    formation's points are in ``np.unique``'s (lexicographic) order, so that ties resolve as
    they would for each formation alone. Arrays (K, M), entry [k, m] the m-th point of formation
    k in that order: ``original`` its index in the formation; ``valid`` whether it is a merged
    point of weight > 0 (the rest are masked out); ``shares`` the agents sent to it;
    ``catchment`` half the distance to its nearest other point; ``whole`` whether it takes a
    whole agent; ``gaps`` and ``neighbours`` the distance to its nearest other whole point and
    that point. Arrays (K,): ``busiest``, ``closest`` (the whole point nearest another whole
    point, when ``paired``), ``crowded`` and ``blocked`` (the points refused first, when
    ``refused_crowded`` / ``refused_blocked``), ``extent`` (bounding-box side).
    """

    radius: float
    dimension: int
    original: np.ndarray
    shares: np.ndarray
    catchment: np.ndarray
    gaps: np.ndarray
    neighbours: np.ndarray
    busiest: np.ndarray
    paired: np.ndarray
    closest: np.ndarray
    refused_crowded: np.ndarray
    crowded: np.ndarray
    refused_blocked: np.ndarray
    blocked: np.ndarray
    extent: np.ndarray

    @staticmethod
    def of(points: np.ndarray, weights: np.ndarray, *, count: int, radius: float) -> _Figures:
        """Figures of formations ``points`` (K, M, d) with ``weights`` (K, M) for ``count``
        agents of ``radius``."""
        original, ordered, valid, shares = _merged(points, weights, count=count)
        dimension = points.shape[-1]
        catchment = _nearest(ordered, valid)[0] / 2.0
        whole = valid & (shares >= 1.0 - SHARE_TOLERANCE)
        gaps, neighbours = _nearest(ordered, whole)
        paired = whole.sum(axis=1) > 1
        # Volume condition, in a form that stays finite: n^(1/d) r <= rho + r.
        crowded = valid & (shares ** (1.0 / dimension) * radius
                           > (catchment + radius) * (1.0 + 1e-12))
        reach = gaps + catchment + np.take_along_axis(catchment, neighbours, axis=1)
        blocked = whole & paired[:, None] & (reach < 2.0 * radius * (1.0 - 1e-12))
        low = np.where(valid[..., None], ordered, np.inf).min(axis=1)
        high = np.where(valid[..., None], ordered, -np.inf).max(axis=1)
        return _Figures(
            radius=radius, dimension=dimension, original=original, shares=shares,
            catchment=catchment, gaps=gaps, neighbours=neighbours,
            busiest=np.where(valid, shares, -np.inf).argmax(axis=1), paired=paired,
            closest=np.where(whole, gaps, np.inf).argmin(axis=1),
            refused_crowded=crowded.any(axis=1),
            crowded=np.where(crowded, shares, -np.inf).argmax(axis=1),
            refused_blocked=blocked.any(axis=1),
            blocked=np.where(blocked, gaps, np.inf).argmin(axis=1),
            extent=(high - low).max(axis=1))

    def report(self, k: int, *, scale_free: bool, field: str) -> dict:
        """:func:`assess` of formation ``k``."""
        radius, original = self.radius, self.original[k]
        busiest = self.busiest[k]
        largest = float(self.shares[k, busiest])
        pair = gap = None
        if self.paired[k]:
            closest = self.closest[k]
            gap = float(self.gaps[k, closest])
            pair = sorted([int(original[closest]), int(original[self.neighbours[k, closest]])])
        catchment = float(self.catchment[k, busiest])
        report = {
            "closest_points": pair, "closest_distance": gap,
            "overlap": 0.0 if gap is None else max(0.0, 2.0 * radius - gap),
            "largest_share": largest,
            "busiest_point": int(original[busiest]),
            "cluster_radius": (radius * (largest ** (1.0 / self.dimension) - 1.0)
                               if largest > 1 else 0.0),
            "catchment": None if math.isinf(catchment) else catchment,
        }
        if scale_free:
            report["min_extent"] = (None if gap is None or gap == 0 else
                                    float(self.extent[k]) * 2.0 * radius / gap)
            return {"status": "scale-free", **report, "warning": None}
        self._refuse(k, field)
        if report["overlap"] > 0:
            j, i = pair
            status, warning = "overlap", (
                f"{field}: points {j} and {i} are {gap:.3g} m apart, less than an agent "
                f"diameter ({2 * radius:g} m): agents matched to them overlap by "
                f"{report['overlap']:.3g} m at the targets")
        elif largest > 1.0 + SHARE_TOLERANCE:
            status, warning = "clustered", None
        else:
            status, warning = "clear", None
        return {"status": status, **report, "warning": warning}

    def _refuse(self, k: int, field: str) -> None:
        """Raise the error of formation ``k`` when it is infeasible."""
        radius, original = self.radius, self.original[k]
        if self.refused_crowded[k]:
            j = self.crowded[k]
            share, catchment = self.shares[k, j], self.catchment[k, j]
            needed = radius * (share ** (1.0 / self.dimension) - 1.0)
            raise ScenarioError(field, f"infeasible formation: point {int(original[j])} takes "
                                       f"{share:.4g} agents of radius {radius:g} m, which need a "
                                       f"cluster of radius >= {needed:.3g} m, but its nearest "
                                       f"other point is only {2 * catchment:.3g} m away; spread "
                                       "the points, reduce agents.radius or agents.count")
        if self.refused_blocked[k]:
            i = self.blocked[k]
            pair = sorted([int(original[i]), int(original[self.neighbours[k, i]])])
            raise ScenarioError(field, f"infeasible formation: points {pair[0]} and {pair[1]} "
                                       f"are {self.gaps[k, i]:.3g} m apart, so agents of radius "
                                       f"{radius:g} m on them overlap even at the edges of their "
                                       "catchments; spread the points (at least "
                                       f"{2 * radius:g} m apart) or reduce agents.radius")


def _merged(points: np.ndarray, weights: np.ndarray, *, count: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Formations (K, M, d) with weights (K, M), coincident points made one with their weights
    summed, as ``np.unique(points[weights > 0], axis=0)`` would for each: the original index
    (K, M) of each point in lexicographic order (points of weight 0 last), the points (K, M, d)
    in that order, whether each is a merged point of weight > 0 (the first of its coincident
    ones), and the agents sent to it (its summed weight times ``count``, 0 for the rest)."""
    present = weights > 0
    keys = (*(points[..., axis] for axis in reversed(range(points.shape[-1]))), ~present)
    original = np.lexsort(keys, axis=-1)
    ordered = np.take_along_axis(points, original[..., None], axis=1)
    kept = np.take_along_axis(present, original, axis=1)
    repeated = np.zeros(kept.shape, dtype=bool)
    repeated[:, 1:] = (ordered[:, 1:] == ordered[:, :-1]).all(axis=-1)
    valid = kept & ~repeated
    # Coincident points follow the first of them: one running count numbers every merged point.
    merged = np.cumsum(valid.ravel()).reshape(valid.shape) - 1
    summed = np.bincount(merged[kept], weights=np.take_along_axis(weights, original, axis=1)[kept],
                         minlength=int(valid.sum()))
    shares = np.zeros(valid.shape)
    shares[valid] = summed * count
    return original, ordered, valid, shares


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
    tree = start if isinstance(start, cKDTree) else cKDTree(start)
    distances, farthest = _farthest(np.asarray(points, dtype=float)[None],
                                    np.asarray(weights)[None], tree)
    return _reach_report(float(distances[0]), int(farthest[0]), max_accel=max_accel, time=time,
                         dt=dt)


def _farthest(points: np.ndarray, weights: np.ndarray, tree: cKDTree
              ) -> tuple[np.ndarray, np.ndarray]:
    """For formations (K, M, d) with weights (K, M), the largest-axis distance (K,) from the
    starts in ``tree`` to the farthest point of weight > 0, and that point (K,); one query."""
    distances, _ = tree.query(points.reshape(-1, points.shape[-1]), p=np.inf)
    distances = np.where(weights > 0, distances.reshape(weights.shape), -np.inf)
    farthest = distances.argmax(axis=1)
    return np.take_along_axis(distances, farthest[:, None], axis=1)[:, 0], farthest


def _reach_report(distance: float, point: int, *, max_accel: float, time: float, dt: float
                  ) -> dict:
    """:func:`reach`'s report for the farthest point and its distance."""
    limit = max_accel * time * (time + dt) / 2.0
    return {"reach": limit, "farthest_point": point, "farthest_distance": distance,
            "shortfall": max(0.0, distance - limit)}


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
    safety, max_accel = scenario.safety, scenario.agents.max_accel
    result = {}
    fields = _keyframe_fields(scenario)
    shapes = [keyframe.placed_shape for keyframe in scenario.keyframes]
    for k, (keyframe, field, (figures, row, distance, farthest)) in enumerate(zip(
            scenario.keyframes, fields, _keyframe_figures(scenario, shapes), strict=True)):
        weights = shapes[k].weights
        entry = figures.report(row, scale_free=False, field=field)
        warnings = [entry["warning"]]
        if safety is not None:
            warnings.append(spacing(entry, min_distance=safety.min_distance,
                                    allow=safety.allow_dense_formations, field=field))
            entry["min_distance"] = safety.min_distance
        entry["reach"] = _reach_report(distance, farthest, max_accel=max_accel,
                                       time=keyframe.time, dt=scenario.horizon.dt)
        warnings.append(_check_reach(
            entry["reach"], max_accel=max_accel, time=keyframe.time,
            error_limit=None if safety is None else safety.max_formation_error,
            assignment=len(weights) == scenario.agents.count
            and bool(np.all(weights == weights[0])), field=field))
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


def _keyframe_figures(scenario: Scenario, shapes: list) -> list[tuple[_Figures, int, float, int]]:
    """Per keyframe (placed ``shapes``), in order: the :class:`_Figures` of its formation and
    its row there, and the distance from the starts to its farthest point and that point; found
    for all keyframes of one point count at once."""
    starts = cKDTree(scenario.agents.start)
    groups: dict[int, list[int]] = {}
    for k, shape in enumerate(shapes):
        groups.setdefault(len(shape.weights), []).append(k)
    found: list = [None] * len(shapes)
    for members in groups.values():
        points = np.stack([shapes[k].points for k in members]).astype(float)
        weights = np.stack([shapes[k].weights for k in members]).astype(float)
        figures = _Figures.of(points, weights, count=scenario.agents.count,
                              radius=scenario.agents.radius)
        distances, farthest = _farthest(points, weights, starts)
        for row, k in enumerate(members):
            found[k] = (figures, row, float(distances[row]), int(farthest[row]))
    return found
