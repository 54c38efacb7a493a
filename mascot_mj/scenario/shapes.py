"""Reference shapes and start layouts as point sets of shape (M, d).

Planar shapes (circle-in-circle, Flying V, grid, ring) lie in the plane through their centre
parallel to x-y, so the same parameters describe a 2D shape and a 3D one.

Four points on the unit circle:

>>> import numpy as np
>>> ring(centre=np.zeros(2), radius=1.0, count=4).round(6)
array([[ 1.,  0.],
       [ 0.,  1.],
       [-1.,  0.],
       [-0., -1.]])
"""

from __future__ import annotations

import numpy as np


def _planar(offsets_xy: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Embed (M, 2) offsets in the x-y plane through ``centre`` (d,)."""
    points = np.zeros((len(offsets_xy), centre.shape[0]))
    points[:, :2] = offsets_xy
    return points + centre


def ring(*, centre: np.ndarray, radius: float, count: int, phase: float = 0.0) -> np.ndarray:
    """``count`` evenly spaced points on a circle of ``radius`` around ``centre`` (d,)."""
    angles = phase + 2 * np.pi * np.arange(count) / count
    return _planar(radius * np.stack([np.cos(angles), np.sin(angles)], axis=1), centre)


def circle_in_circle(*, centre: np.ndarray, inner_radius: float, outer_radius: float,
                     inner_count: int, outer_count: int) -> np.ndarray:
    """Two concentric rings: (inner_count + outer_count, d)."""
    return np.concatenate([
        ring(centre=centre, radius=inner_radius, count=inner_count),
        ring(centre=centre, radius=outer_radius, count=outer_count, phase=np.pi / outer_count),
    ])


def flying_v(*, tip: np.ndarray, count: int, spacing: float, half_angle: float,
             heading: np.ndarray | None) -> np.ndarray:
    """A V of ``count`` points led by ``tip``, arms trailing at ``half_angle`` degrees.

    Points alternate between the two arms: tip, left 1, right 1, left 2, ...
    """
    d = tip.shape[0]
    forward = np.eye(d)[0] if heading is None else np.asarray(heading, dtype=float)
    forward = forward / np.linalg.norm(forward)
    side = np.zeros(d)
    side[:2] = [-forward[1], forward[0]]
    side /= np.linalg.norm(side)
    angle = np.deg2rad(half_angle)
    points = [tip]
    for index in range(1, count):
        rank = (index + 1) // 2
        sign = 1.0 if index % 2 else -1.0
        arm = np.cos(angle) * forward - sign * np.sin(angle) * side
        points.append(tip - rank * spacing * arm)
    return np.array(points)


def line(*, start: np.ndarray, end: np.ndarray, count: int) -> np.ndarray:
    """``count`` evenly spaced points from ``start`` to ``end`` inclusive."""
    return start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)


def grid(*, centre: np.ndarray, rows: int, cols: int, spacing: float) -> np.ndarray:
    """A rows x cols lattice (rows along y, cols along x), row-major from the lower left."""
    ys, xs = np.meshgrid((np.arange(rows) - (rows - 1) / 2) * spacing,
                         (np.arange(cols) - (cols - 1) / 2) * spacing, indexing="ij")
    return _planar(np.stack([xs.ravel(), ys.ravel()], axis=1), centre)


def random_box(*, low: np.ndarray, high: np.ndarray, count: int, min_distance: float,
               rng: np.random.Generator, attempts: int = 200_000) -> np.ndarray | None:
    """Uniform points in the box [low, high] at least ``min_distance`` apart (rejection sampling).

    Returns None when ``attempts`` draws could not place ``count`` points.
    """
    points = np.empty((count, len(low)))
    placed = 0
    for _ in range(attempts):
        candidate = rng.uniform(low, high)
        if not placed or np.linalg.norm(points[:placed] - candidate, axis=1).min() >= min_distance:
            points[placed] = candidate
            placed += 1
            if placed == count:
                return points
    return None


def sphere(*, centre: np.ndarray, radius: float, count: int) -> np.ndarray:
    """``count`` points spread evenly on a sphere's shell (Fibonacci lattice), (count, 3).

    Point k sits at height ``1 - (2k + 1) / count`` of the unit sphere, successive points turned
    by the golden angle, so every point covers about the same area ``4 pi r^2 / count``.
    """
    if centre.shape != (3,):
        raise ValueError(f"centre must have shape (3,), got {centre.shape}")
    heights = 1.0 - (2.0 * np.arange(count) + 1.0) / count
    angles = np.pi * (3.0 - np.sqrt(5.0)) * np.arange(count)
    rings = np.sqrt(1.0 - heights ** 2)
    unit = np.stack([rings * np.cos(angles), rings * np.sin(angles), heights], axis=1)
    return centre + radius * unit


#: Finest grid searched when sampling glyphs: pitch = text height / this.
TEXT_MAX_RESOLUTION = 400
#: Bisection steps on the grid pitch (each halves its log-interval: 2^-20 relative).
BISECTION_STEPS = 20
#: Coarsest pitch, relative to the bisection's, scanned for a better fit.
PITCH_SCAN = 1.3
#: Most points of a text shape: the farthest-point sampling in :func:`glyph_grid` costs
#: O(count^2) (a points-file takes more).
TEXT_MAX_POINTS = 10_000


#: The one font text shapes are drawn in (shipped with matplotlib, so always present).
TEXT_FONT = "DejaVu Sans"


def _code_points(characters) -> str:
    """``'中', '文' (U+4E2D, U+6587)`` for an error message (repr escapes control characters)."""
    unique = list(dict.fromkeys(characters))
    return (", ".join(repr(c) for c in unique) + " ("
            + ", ".join(f"U+{ord(c):04X}" for c in unique) + ")")


def check_text(text: str, *, weight: str = "bold") -> None:
    """Refuse ``text`` the font cannot draw as one line of glyphs.

    Control and format characters (Unicode category C: newlines, tabs, zero-width and bidi
    marks) are refused because matplotlib draws one line without shaping, so they come out as
    boxes or nothing; characters :data:`TEXT_FONT` has no glyph for would be drawn as its
    placeholder box.

    Raises
    ------
    ValueError
        Naming the characters and their code points (one line).
    """
    import unicodedata

    from matplotlib.font_manager import FontProperties, findfont, get_font

    control = [c for c in text if unicodedata.category(c).startswith("C")]
    if control:
        raise ValueError(f"has control or format characters {_code_points(control)}; a text "
                         "shape is one line of printable characters (one keyframe per line)")
    font = get_font(findfont(FontProperties(family=TEXT_FONT, weight=weight),
                             fallback_to_default=False))
    missing = [c for c in text if font.get_char_index(ord(c)) == 0]
    if missing:
        raise ValueError(f"the font ({TEXT_FONT}) has no glyph for {_code_points(missing)}, "
                         "which would be drawn as placeholder boxes; use characters it has "
                         "(Latin, Greek, Cyrillic, most symbols) or give the formation as a "
                         "points-file")


def glyph_outline(text: str, *, weight: str = "bold"):
    """Outline of ``text`` as a matplotlib Path scaled to unit height, centred on its bounding
    box (x to the right, y up).

    The text is drawn literally: ``$`` does not start matplotlib's mathtext. Characters are
    checked first (:func:`check_text`).

    Raises
    ------
    ValueError
        For characters the font cannot draw, or a text with no visible outline (spaces or
        zero-width characters only).
    """
    from matplotlib.font_manager import FontProperties
    from matplotlib.path import Path
    from matplotlib.textpath import TextPath, text_to_path

    check_text(text, weight=weight)
    prop = FontProperties(family=TEXT_FONT, weight=weight)
    # TextPath fails on a text without outline (a zero-width space), so that is tested first.
    if len(text_to_path.get_text_path(prop, text)[0]) == 0:
        raise ValueError(f"{text!r} has no visible glyphs (only spaces or zero-width "
                         "characters); give at least one visible character")
    # An escaped $ is drawn as itself; a pair of plain ones would start mathtext.
    outline = TextPath((0.0, 0.0), text.replace("$", r"\$"), size=1.0, prop=prop)
    vertices = outline.vertices
    if np.ptp(vertices[:, 0]) == 0 or np.ptp(vertices[:, 1]) == 0:
        raise ValueError(f"{text!r} has no visible glyphs (only spaces or zero-width "
                         "characters); give at least one visible character")
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    scaled = (vertices - (low + high) / 2) / (high[1] - low[1])
    return Path(scaled, outline.codes)


def inside_glyphs(outline, points: np.ndarray) -> np.ndarray:
    """Which (M, 2) points lie inside the glyphs of ``outline``, (M,) bool.

    A glyph is the even-odd fill of its closed contours (holes such as the inside of an O are
    outside), which is how fonts are drawn for the contours TextPath returns.
    """
    from matplotlib.path import Path

    inside = np.zeros(len(points), dtype=bool)
    for polygon in outline.to_polygons(closed_only=True):
        inside ^= Path(polygon).contains_points(points)
    return inside


def glyph_grid(outline, count: int) -> tuple[np.ndarray, float]:
    """``count`` points inside the glyphs, at least ``pitch`` apart; returns (points (count, 2),
    pitch).

    The pitch is the coarsest square-grid pitch found (bisection, then a scan above it) that
    still puts ``count`` grid points inside the outline, so the points are about as far apart as
    a grid inside the glyphs allows; when the grid holds more than ``count``, the extra points
    are dropped by farthest-point sampling from the centre, which keeps the rest evenly spread.
    """
    if count > TEXT_MAX_POINTS:
        raise ValueError(f"{count} points is more than a text shape places ({TEXT_MAX_POINTS}, "
                         "its sampling grows with the square of the count); use fewer, or "
                         "give the points in a points-file")
    low, high = outline.vertices.min(axis=0), outline.vertices.max(axis=0)

    def lattice(pitch: float) -> np.ndarray:
        xs = np.arange(low[0] + pitch / 2, high[0], pitch)
        ys = np.arange(low[1] + pitch / 2, high[1], pitch)
        candidates = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        return candidates[inside_glyphs(outline, candidates)]

    # Halve the pitch from the whole text's extent until the grid holds count points, then
    # bisect (geometrically) between that pitch and twice it.
    coarse = float(np.ptp(outline.vertices, axis=0).max())
    fine = coarse / 2
    while len(lattice(fine)) < count:
        coarse, fine = fine, fine / 2
        if fine < 1.0 / TEXT_MAX_RESOLUTION:
            raise ValueError(f"{count} points do not fit inside the glyphs at a pitch of "
                             f"{1.0 / TEXT_MAX_RESOLUTION:g} text heights; ask for fewer "
                             "points")
    for _ in range(BISECTION_STEPS):
        middle = np.sqrt(fine * coarse)
        if len(lattice(middle)) >= count:
            fine = middle
        else:
            coarse = middle
    # The count inside is not monotonic in the pitch (the grid's phase against the strokes
    # changes), so coarser pitches just above the bisection's answer may fit too.
    fine = max(pitch for pitch in fine * np.linspace(1.0, PITCH_SCAN, 41)
               if len(lattice(pitch)) >= count)
    candidates = lattice(fine)
    xs, ys = candidates[:, 0], candidates[:, 1]

    def squared_distance(point: np.ndarray) -> np.ndarray:
        # Column by column: a reduction over an axis of length 2 is numpy's slow path, and the
        # sampling below takes count of these.
        return (xs - point[0]) ** 2 + (ys - point[1]) ** 2

    chosen = [int(np.argmin(xs ** 2 + ys ** 2))]
    distance = squared_distance(candidates[chosen[0]])
    for _ in range(count - 1):
        chosen.append(int(np.argmax(distance)))
        np.minimum(distance, squared_distance(candidates[chosen[-1]]), out=distance)
    return candidates[np.sort(chosen)], fine


def text_frame(*, dimension: int, up: np.ndarray | None, normal: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (right, up) of the text plane, each (d,).

    In 3D the text reads left to right seen from the ``normal`` side: right = up x normal after
    ``up`` is made orthogonal to ``normal``.
    """
    if dimension == 2:
        up = np.array([0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
        up = up / np.linalg.norm(up)
        return np.array([up[1], -up[0]]), up
    normal = np.array([0.0, -1.0, 0.0]) if normal is None else np.asarray(normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
    up = up - (up @ normal) * normal
    norm = np.linalg.norm(up)
    if norm < 1e-9:
        raise ValueError("up must not be parallel to normal")
    up = up / norm
    return np.cross(up, normal), up


def text(*, text: str, count: int, height: float, centre: np.ndarray,
         up: np.ndarray | None = None, normal: np.ndarray | None = None,
         weight: str = "bold") -> np.ndarray:
    """``count`` points evenly spread inside the glyphs of ``text``, (count, d).

    The text's bounding box is ``height`` m tall and centred on ``centre`` (d,), in the plane
    spanned by :func:`text_frame`. Points are at least ``pitch * height`` apart, ``pitch`` from
    :func:`glyph_grid`.
    """
    outline = glyph_outline(text, weight=weight)
    planar, _ = glyph_grid(outline, count)
    right, upward = text_frame(dimension=centre.shape[0], up=up, normal=normal)
    return centre + height * (planar[:, :1] * right + planar[:, 1:] * upward)
