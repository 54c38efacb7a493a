"""Export a run's trajectories for show tools: CSV and Skybrush per-drone JSON.

CSV: one row per agent per sample, ``t, agent, x, y[, z], vx, vy[, vz]`` (the scenario's
dimension). Skybrush: one file per drone, ``{"version": 1, "points": [[t, [x, y, z], []], ...]}``
(planar runs get z = 0). With ``rate`` the samples are resampled on a uniform grid by a cubic
Hermite spline through the positions and velocities of the run, which reproduces every original
sample exactly and is C1 in between.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicHermiteSpline

FORMATS = ("csv", "skybrush-json")
AXES = "xyz"


def resample(times: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
             rate: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States (T, N, d) at ``rate`` Hz from 0 to the last time (inclusive when it falls on the
    grid); ``rate=None`` returns the samples unchanged."""
    if rate is None:
        return times, positions, velocities
    if not np.isfinite(rate) or rate <= 0:
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    count = int(np.floor((times[-1] - times[0]) * rate + 1e-9)) + 1
    grid = times[0] + np.arange(count) / rate
    spline = CubicHermiteSpline(times, positions, velocities, axis=0)
    return grid, spline(grid), spline(grid, 1)


def csv_text(times: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> str:
    """The CSV of states (T, N, d): rows ordered by time, then agent."""
    steps, count, d = positions.shape
    header = ["t", "agent", *AXES[:d], *(f"v{axis}" for axis in AXES[:d])]
    table = np.concatenate([np.repeat(times, count)[:, None],
                            np.tile(np.arange(count), steps)[:, None],
                            positions.reshape(-1, d), velocities.reshape(-1, d)], axis=1)
    lines = [",".join(header)]
    for row in table:
        lines.append(",".join([repr(float(row[0])), str(int(row[1])),
                               *(repr(float(v)) for v in row[2:])]))
    return "\n".join(lines) + "\n"


def skybrush_documents(times: np.ndarray, positions: np.ndarray) -> list[dict]:
    """One Skybrush trajectory document per drone for positions (T, N, d)."""
    steps, count, d = positions.shape
    world = positions if d == 3 else np.concatenate([positions, np.zeros((steps, count, 1))],
                                                    axis=-1)
    return [{"version": 1,
             "points": [[float(t), [float(v) for v in world[k, agent]], []]
                        for k, t in enumerate(times)]}
            for agent in range(count)]


def drone_file(agent: int, count: int) -> str:
    """File name of drone ``agent`` among ``count`` (zero-padded so names sort by agent)."""
    return f"drone_{agent:0{max(3, len(str(count - 1)))}d}.json"


def write_skybrush(folder: Path, times: np.ndarray, positions: np.ndarray) -> list[Path]:
    """Write one JSON per drone into ``folder`` (created); returns the paths."""
    documents = skybrush_documents(times, positions)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for agent, document in enumerate(documents):
        path = folder / drone_file(agent, len(documents))
        path.write_text(json.dumps(document), encoding="utf-8")
        paths.append(path)
    return paths
