"""Pairs of agents closer than a cutoff at the same instant, reused between evaluations.

An optimiser moves the path a little between evaluations, so the pairs near each other change
little. :class:`NeighbourList` is the Verlet list of molecular dynamics: one KD-tree query at the
cutoff plus a *skin* gives candidate pairs, and while no agent has moved more than half the skin
from where the candidates were found, every pair now closer than the cutoff is among them (a
pair's distance changes by at most the sum of its two displacements). Each call filters the
candidates by their current distance, so the pairs returned are exactly those a fresh query
returns; only the tree is reused.

>>> import numpy as np
>>> neighbours = NeighbourList()
>>> positions = np.array([[[0.0, 0.0], [0.5, 0.0], [3.0, 0.0]]])
>>> neighbours.pairs(positions, 1.0).tolist()
[[0, 0, 1]]
>>> neighbours.pairs(positions + 0.01, 1.0).tolist(), neighbours.builds
([[0, 0, 1]], 1)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Skin of a new list, as a fraction of the cutoff it is built for: larger lists survive larger
#: steps but filter more candidates (``benchmarks/bench_scale.py`` counts the builds).
SKIN_FRACTION = 0.5


def close_pairs(positions: np.ndarray, cutoff: float) -> np.ndarray:
    """Pairs of agents at most ``cutoff`` apart at the same instant, positions (S, N, d) ->
    (P, 3) integer rows ``(instant, i, j)`` with i < j, sorted.

    One KD-tree over every instant at once: each instant is lifted along an extra axis far
    beyond the cutoff, so no pair spans two instants. O(S N log N).
    """
    steps, count, _ = positions.shape
    if count < 2 or cutoff <= 0:
        return np.zeros((0, 3), dtype=np.int64)
    lift = 4.0 * cutoff + 1.0
    instants = np.repeat(np.arange(steps), count)[:, None] * lift
    flat = np.concatenate([positions.reshape(steps * count, -1), instants], axis=1)
    pairs = cKDTree(flat).query_pairs(cutoff, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    pairs = np.sort(pairs, axis=1)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return np.stack([pairs[:, 0] // count, pairs[:, 0] % count, pairs[:, 1] % count], axis=1)


class NeighbourList:
    """Close pairs of a path (S, N, d), from candidates kept while they are sound.

    Soundness is per instant: a pair's distance at one instant changes by at most the two
    agents' displacements at that instant, so only the instants where some agent moved more
    than half the skin are queried again (the late instants of a path, which every earlier
    control moves, more often than the early ones).

    Parameters
    ----------
    skin_fraction : float
        Skin of each new list as a fraction of its cutoff (default :data:`SKIN_FRACTION`).

    Attributes
    ----------
    builds, calls : int
        KD-tree queries made (of every instant or of the stale ones), and calls answered (the
        reuse is ``1 - builds / calls``).
    """

    def __init__(self, *, skin_fraction: float = SKIN_FRACTION):
        if not skin_fraction >= 0:
            raise ValueError(f"skin_fraction must be >= 0, got {skin_fraction}")
        self.skin_fraction = skin_fraction
        self.builds = self.calls = 0
        self._reference: np.ndarray | None = None
        self._radius = 0.0
        self._candidates = np.zeros((0, 3), dtype=np.int64)

    def stale(self, positions: np.ndarray, cutoff: float) -> np.ndarray:
        """The instants (S,) bool whose kept candidates may miss a pair of ``positions``
        within ``cutoff``: every one without a list for this path's shape or radius."""
        if (self._reference is None or self._reference.shape != positions.shape
                or cutoff > self._radius):
            return np.ones(len(positions), dtype=bool)
        moved = np.sqrt(((positions - self._reference) ** 2).sum(axis=-1)).max(axis=-1)
        return cutoff + 2.0 * moved > self._radius

    def pairs(self, positions: np.ndarray, cutoff: float) -> np.ndarray:
        """The pairs of positions (S, N, d) at most ``cutoff`` apart, (P, 3) rows
        ``(instant, i, j)`` with i < j in the order of :func:`close_pairs`: the same rows a
        fresh :func:`close_pairs` returns."""
        self.calls += 1
        stale = self.stale(positions, cutoff)
        if stale.any():
            self.builds += 1
            self._rebuild(positions, cutoff, stale)
        step, first, second = self._candidates.T
        gaps = positions[step, first] - positions[step, second]
        return self._candidates[(gaps ** 2).sum(axis=-1) <= cutoff ** 2]

    def _rebuild(self, positions: np.ndarray, cutoff: float, stale: np.ndarray) -> None:
        """Query the ``stale`` instants (S,) afresh; a whole path gets a new radius."""
        if stale.all():
            self._radius = cutoff * (1.0 + self.skin_fraction)
            self._reference = positions.copy()
            self._candidates = close_pairs(positions, self._radius)
            return
        instants = np.flatnonzero(stale)
        fresh = close_pairs(positions[instants], self._radius)
        fresh[:, 0] = instants[fresh[:, 0]]
        kept = self._candidates[~stale[self._candidates[:, 0]]]
        joined = np.concatenate([kept, fresh])
        # Each instant's rows come from one side, already in (i, j) order.
        self._candidates = joined[np.argsort(joined[:, 0], kind="stable")]
        self._reference[instants] = positions[instants]
