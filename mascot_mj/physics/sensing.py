"""Obstacle discovery: agents sense unmodelled obstacles in MuJoCo and fit a model to them.

Each control step every agent casts ``tracking.sensing_rays`` rays of length
``tracking.sensing_range`` from its centre with ``mujoco.mj_multiRay``, evenly spread over the
circle (2D, in the agents' plane) or a Fibonacci sphere (3D). The rays select the obstacle geom
group only (:data:`~mascot_mj.physics.scene.OBSTACLE_GROUP`; agents and markers live in other
groups), so agents neither see nor occlude one another; the floor is in that group too, and its
hits are discarded. Contacts between an agent and an obstacle add their contact points. Hits are
associated with obstacles by the geom MuJoCo reports (the sensor's segmentation); what is fitted
uses the hit points only, never the geom's size or position.

Only obstacles the plan does not know (``modelled = false``) are collected. Once an obstacle has
:data:`MIN_POINTS` distinct hit points (deduplicated on a :data:`POINT_RESOLUTION` grid) it is
discovered, and it is refitted whenever new points arrive. Candidate models, each fitted by
least squares on the point-to-surface distance:

- ``cylinder`` (axis z; a disc in 2D), 3 parameters: algebraic (Kasa) circle fit on x, y, refined
  by Gauss-Newton on the geometric residual ``|p - c| - r``;
- ``sphere`` (3D only), 4 parameters: the same in 3D;
- ``box`` (axis-aligned, as scenario boxes are), 2d parameters: the points' bounding box, with
  residual the distance of each point to the nearest face. An axis along which no extent was seen
  (one face seen edge-on) gets the largest half extent that was seen.

The model is chosen by the Bayesian information criterion ``n log(RSS / n + floor^2) + p log n``
(n points, p parameters, ``floor`` = :data:`RESIDUAL_FLOOR`, the noise floor that keeps exact
fits finite): hits on planar faces lie on a box's faces and off any circle, hits on a round
surface the other way round, and for exact fits of both the simpler model wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.optimize import least_squares

from mascot_mj.physics.scene import OBSTACLE_GROUP, SceneIndex
from mascot_mj.physics.world import to_world
from mascot_mj.scenario import Obstacle, Scenario
from mascot_mj.scenario.obstacles import OBSTACLES

#: Distinct hit points an obstacle needs before it is estimated.
MIN_POINTS = 8
#: Grid (m) on which hit points are deduplicated.
POINT_RESOLUTION = 1e-3
#: Residual noise floor of the model selection, m.
RESIDUAL_FLOOR = 1e-4


def ray_directions(dimension: int, count: int) -> np.ndarray:
    """Unit ray directions in world coordinates, (count, 3): a circle in the plane z = const
    (2D) or a Fibonacci sphere (3D)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if dimension == 2:
        angles = 2 * np.pi * np.arange(count) / count
        return np.stack([np.cos(angles), np.sin(angles), np.zeros(count)], axis=-1)
    k = np.arange(count) + 0.5
    z = 1 - 2 * k / count
    azimuth = np.pi * (1 + 5 ** 0.5) * k
    ring = np.sqrt(1 - z ** 2)
    return np.stack([ring * np.cos(azimuth), ring * np.sin(azimuth), z], axis=-1)


def _round_fit(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Circle (d = 2) or sphere (d = 3) through points (n, d): centre (d,), radius, residuals."""
    design = np.concatenate([points, np.ones((len(points), 1))], axis=1)
    target = (points ** 2).sum(axis=1)
    solution, *_ = np.linalg.lstsq(design, target, rcond=None)
    centre = solution[:-1] / 2
    radius = math.sqrt(max(solution[-1] + centre @ centre, 0.0))

    def residuals(parameters: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points - parameters[:-1], axis=1) - parameters[-1]

    refined = least_squares(residuals, np.append(centre, radius), method="lm")
    return refined.x[:-1], float(abs(refined.x[-1])), residuals(refined.x)


def _box_fit(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned box of points (n, d): centre (d,), half sizes (d,), residuals (n,)."""
    low, high = points.min(axis=0), points.max(axis=0)
    half = (high - low) / 2
    # Only one face seen along an axis: the depth behind it is unknown; assume the largest
    # extent that was seen (centred on the face: the side it extends to is unknown too).
    unseen = half < POINT_RESOLUTION
    half[unseen] = half.max() if not unseen.all() else POINT_RESOLUTION
    centre = (low + high) / 2
    face_gaps = np.minimum(points - (centre - half), (centre + half) - points)
    return centre, half, face_gaps.min(axis=1)


def _information(residuals: np.ndarray, parameters: int) -> float:
    n = len(residuals)
    return n * math.log((residuals ** 2).mean() + RESIDUAL_FLOOR ** 2) + parameters * math.log(n)


def fit_obstacle(points: np.ndarray) -> tuple[Obstacle, dict[str, float]]:
    """The obstacle model of hit points (n, d), chosen by BIC among the candidate kinds.

    Returns
    -------
    obstacle : Obstacle
        ``modelled = True``: a re-solve plans with it.
    criteria : dict
        BIC of each candidate kind (lower is better).
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or len(points) < 4:
        raise ValueError(f"points must have shape (n >= 4, d), got {points.shape}")
    d = points.shape[1]
    candidates: dict[str, tuple[Obstacle, float]] = {}
    centre, radius, residuals = _round_fit(points[:, :2])
    # The optimiser's cylinder is infinite along z; its centre's z is the points' mean.
    centre = np.append(centre, points[:, 2].mean()) if d == 3 else centre
    candidates["cylinder"] = (Obstacle("cylinder", centre, {"radius": radius}),
                              _information(residuals, 3))
    if d == 3:
        centre, radius, residuals = _round_fit(points)
        candidates["sphere"] = (Obstacle("sphere", centre, {"radius": radius}),
                                _information(residuals, 4))
    centre, half, residuals = _box_fit(points)
    candidates["box"] = (Obstacle("box", centre, {"half_size": half}),
                         _information(residuals, 2 * d))
    best = min(candidates, key=lambda kind: candidates[kind][1])
    return candidates[best][0], {kind: value for kind, (_, value) in candidates.items()}


@dataclass
class Discovery:
    """An obstacle found while tracking.

    ``obstacle`` is its index in ``scenario.obstacles`` (the truth); ``step`` the control step of
    its discovery; ``first_estimate`` the fit then and ``estimate`` the latest fit, from
    ``points`` (n, d) hit points.
    """

    obstacle: int
    step: int
    first_estimate: Obstacle
    estimate: Obstacle
    points: np.ndarray


@dataclass
class ObstacleSensor:
    """Ray casts and contacts of every agent against the scene's unmodelled obstacles.

    Parameters
    ----------
    scenario : Scenario
        Agents, dimension and obstacles (``tracking.sensing_range`` and ``sensing_rays``).
    model : mujoco.MjModel
        The simulated scene.
    index : SceneIndex
        Where agents and obstacles are in ``model``.
    """

    scenario: Scenario
    model: mujoco.MjModel
    index: SceneIndex
    discoveries: dict[int, Discovery] = field(default_factory=dict)
    _points: dict[int, set] = field(default_factory=dict)

    def __post_init__(self):
        options = self.scenario.tracking
        self.directions = ray_directions(self.scenario.dimension, options.sensing_rays)
        self.range = options.sensing_range
        self.groups = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
        self.groups[OBSTACLE_GROUP] = 1
        self.hidden = {int(g): int(k) for g, k in enumerate(self.index.geom_obstacle)
                       if k >= 0 and not self.scenario.obstacles[k].modelled}
        # Obstacle index of each geom id, -1 elsewhere; the extra last entry maps "no hit" (-1).
        self._owner = np.full(self.model.ngeom + 1, -1)
        for geom, k in self.hidden.items():
            self._owner[geom] = k
        rays = len(self.directions)
        self._geoms = np.empty(rays, dtype=np.int32)
        self._distances = np.empty(rays)
        self._flat = np.ascontiguousarray(self.directions.ravel())

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The latest estimate of every discovered obstacle, in order of discovery."""
        return tuple(discovery.estimate for discovery in self.discoveries.values())

    def _add(self, obstacle: int, points: np.ndarray) -> None:
        cells = self._points.setdefault(obstacle, set())
        cells.update(map(tuple, np.round(points / POINT_RESOLUTION).astype(np.int64)))

    def _hits(self, data: mujoco.MjData, positions: np.ndarray) -> None:
        d = self.scenario.dimension
        for origin in to_world(self.scenario, positions):
            mujoco.mj_multiRay(self.model, data, origin, self._flat, self.groups, 1, -1,
                               self._geoms, self._distances, None, len(self.directions),
                               self.range)
            owners = self._owner[self._geoms]
            for k in np.unique(owners[owners >= 0]):
                rays = owners == k
                points = origin + self._distances[rays, None] * self.directions[rays]
                self._add(int(k), points[:, :d])

    def _contacts(self, data: mujoco.MjData) -> None:
        d = self.scenario.dimension
        for contact in data.contact[:data.ncon] if data.ncon else ():
            for geom in contact.geom:
                if int(geom) in self.hidden:
                    self._add(self.hidden[int(geom)], np.asarray(contact.pos)[None, :d])

    def sense(self, data: mujoco.MjData, positions: np.ndarray, step: int) -> list[Discovery]:
        """Sense from agents at ``positions`` (N, d) in ``data``'s scene at control ``step``.

        Returns the obstacles discovered at this step; every discovered one is refitted from
        all its points so far.
        """
        if not self.hidden:
            return []
        if self.range > 0:
            self._hits(data, positions)
        self._contacts(data)
        found = []
        for k, cells in self._points.items():
            known = self.discoveries.get(k)
            if len(cells) < MIN_POINTS or (known is not None and len(known.points) == len(cells)):
                continue
            points = np.array(sorted(cells), dtype=float) * POINT_RESOLUTION
            estimate, _ = fit_obstacle(points)
            if known is None:
                self.discoveries[k] = Discovery(k, step, estimate, estimate, points)
                found.append(self.discoveries[k])
            else:
                known.estimate, known.points = estimate, points
        return found


def discovery_report(scenario: Scenario, discoveries: list[Discovery], dt: float) -> list[dict]:
    """Report entries of discovered obstacles: when, estimate and truth, JSON types only.

    Each entry: ``obstacle`` (index in ``scenario.obstacles``), ``step``, ``time`` (s),
    ``points``, ``estimate`` and ``first_estimate`` and ``truth`` (``kind``, ``centre`` and
    the kind's size fields, e.g. ``radius`` or ``half_size``), ``centre_error`` (m, latest
    estimate) and ``size_error`` (m: the largest difference of a size field; None when the
    two have different size fields).
    """
    def describe(obstacle: Obstacle) -> dict:
        size = {name: np.asarray(value, dtype=float).tolist()
                for name, value in obstacle.size.items()}
        return {"kind": obstacle.kind, "centre": np.asarray(obstacle.centre).tolist(), **size}

    entries = []
    for discovery in discoveries:
        truth, estimate = scenario.obstacles[discovery.obstacle], discovery.estimate
        offset = np.asarray(estimate.centre) - truth.centre
        # Along an axis the truth is unbounded on, its centre's coordinate is arbitrary.
        offset = np.delete(offset, [axis for axis in OBSTACLES[truth.kind].unbounded_axes
                                    if axis < scenario.dimension])
        same = truth.size.keys() == estimate.size.keys()
        size_error = None if not same else max(
            float(np.abs(np.asarray(estimate.size[name]) - truth.size[name]).max())
            for name in truth.size)
        entries.append({
            "obstacle": discovery.obstacle, "step": discovery.step,
            "time": discovery.step * dt, "points": len(discovery.points),
            "estimate": describe(estimate), "first_estimate": describe(discovery.first_estimate),
            "truth": describe(truth), "centre_error": float(np.linalg.norm(offset)),
            "size_error": size_error,
        })
    return entries
