"""Benchmark: smallest agent separation over every substep, KD-tree blocks against all pairs.

Trajectories are smooth (agents flying straight lines at up to 2 m/s, sampled every 2.5 ms, as
substeps are), from a grid of spacing 0.25 m. The baseline is scipy's ``pdist`` at each instant
(O(N^2) per instant); both are timed in the same run and must agree exactly.

    python benchmarks/bench_separation.py [--instants 400]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from record import Record
from scipy.spatial.distance import pdist

from mascot_mj.metrics import min_centre_distance


def trajectory(count: int, instants: int, *, timestep: float = 0.0025) -> np.ndarray:
    rng = np.random.default_rng(count)
    side = int(np.ceil(np.sqrt(count)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), axis=-1).reshape(-1, 2)
    start = 0.25 * grid[:count].astype(float)
    velocity = rng.uniform(-2.0, 2.0, size=(count, 2))
    return start + np.arange(instants)[:, None, None] * timestep * velocity


def timed(function, positions) -> tuple[float, float]:
    started = time.perf_counter()
    value = function(positions)
    return value, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instants", type=int, default=400)
    args = parser.parse_args()
    record = Record(__file__, __doc__)
    table = record.table("Smallest separation over a trajectory", [
        ("agents", "d"), ("instants", "d"), ("KD blocks (ms)", ".1f"), ("all pairs (ms)", ".1f"),
        ("all pairs / KD blocks", ".1f")])
    for count in (25, 200, 1000, 2000):
        positions = trajectory(count, args.instants)
        fast, fast_seconds = timed(min_centre_distance, positions)
        dense, dense_seconds = timed(lambda p: min(pdist(x).min() for x in p), positions)
        assert abs(fast - dense) <= 1e-12 * dense, (fast, dense)
        table.add(count, args.instants, fast_seconds * 1e3, dense_seconds * 1e3,
                  dense_seconds / fast_seconds)
    record.write()


if __name__ == "__main__":
    main()
