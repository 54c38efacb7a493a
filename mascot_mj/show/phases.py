"""Which keyframe formation a show is in at each instant (LED colours, keyframe figures)."""

from __future__ import annotations

import numpy as np

from mascot_mj.scenario import Keyframe


def formation_index(keyframes: tuple[Keyframe, ...], times: np.ndarray) -> np.ndarray:
    """Index of the keyframe formation each instant (T,) belongs to, (T,) integers.

    An instant belongs to the first keyframe not yet left (its time + hold), so a show's LED
    colour changes as each formation is released.
    """
    ends = np.array([keyframe.time + keyframe.hold for keyframe in keyframes])
    return np.minimum(np.searchsorted(ends, times, side="left"), len(ends) - 1)
