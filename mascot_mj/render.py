"""Offscreen videos of trajectories: the plan, the open-loop replay and the tracked run.

Frames are kinematic playback: positions are written into ``qpos`` of the scenario's scene
(:func:`~mascot_mj.scene.compile_scene`, unmodelled obstacles included, drawn translucent red)
and :func:`mujoco.mj_forward` places the geoms, so any (T, N, d) position array renders the same
way whatever produced it. Agents are coloured by the reference point they are assigned to (a
qualitative palette, so a split shows as two colours) and leave fading trails; a caption gives
the time, the stage and the number of re-solves so far.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, when it is first imported. This module
defaults it to EGL (headless; Mesa's software renderer on machines without a GPU) before it
imports mujoco itself, but only that first import counts: call :func:`ensure_gl_backend` before
anything else imports mujoco (``mascot_mj/__init__.py`` should do it first thing).

Examples
--------
>>> from mascot_mj.scenario import load_scenario
>>> scenario = load_scenario("split")
>>> still = np.repeat(scenario.agents.start[None], 2, axis=0)
>>> render_trajectory(scenario, still, np.array([0.0, 1.0]), path="still.mp4",
...                   stage="plan")  # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import imageio_ffmpeg
import matplotlib
import mediapy
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mascot_mj.errors import MascotError
from mascot_mj.io import atomic_path
from mascot_mj.scenario import Scenario

GL_VARIABLE = "MUJOCO_GL"
DEFAULT_GL = "egl"


def ensure_gl_backend() -> str:
    """Default MuJoCo's OpenGL backend to EGL unless the user chose one; return the backend.

    Must run before the first ``import mujoco`` of the process (mujoco reads ``MUJOCO_GL``
    only then): mujoco's own default on Linux is GLFW, which needs a display. A value the user
    set (``osmesa``, ``glfw``, ...) is kept.
    """
    return os.environ.setdefault(GL_VARIABLE, DEFAULT_GL)


ensure_gl_backend()

# Imported after the backend is chosen, on purpose (see ensure_gl_backend).
import mujoco  # noqa: E402

from mascot_mj.scene import SceneIndex, compile_scene, to_world  # noqa: E402

#: Qualitative palette (RGBA rows) of the reference groups; group j gets row j modulo its length.
GROUP_COLOURS = np.array([[*rgb, 1.0] for rgb in matplotlib.colormaps["tab10"].colors])

#: A trail is this many capsules, fading from TRAIL_ALPHA (newest) to transparent.
TRAIL_SEGMENTS = 10
TRAIL_ALPHA = 0.6
#: Trail thickness, in agent radii.
TRAIL_WIDTH_RADII = 0.35

#: Caption text height, as a fraction of the frame height (at least CAPTION_MIN_PIXELS).
CAPTION_HEIGHT = 1 / 28
CAPTION_MIN_PIXELS = 10
CAPTION_BACKGROUND = (0, 0, 0, 150)

#: Fix offered whenever no OpenGL context can be created.
GL_FIX = ("install EGL/Mesa (apt install libegl1 libgl1-mesa-dri) and set MUJOCO_GL=egl, or set "
          "MUJOCO_GL=osmesa (libosmesa6) or MUJOCO_GL=glfw (needs a display); MUJOCO_GL is read "
          "when mujoco is first imported")


class RenderUnavailable(MascotError):
    """No OpenGL context could be created, so nothing can be rendered."""


def _gl_error(error: BaseException) -> RenderUnavailable:
    backend = os.environ.get(GL_VARIABLE, "")
    reason = " ".join(str(error).split()) or type(error).__name__
    return RenderUnavailable(f"cannot create an OpenGL context for rendering with "
                             f"MUJOCO_GL={backend!r} ({type(error).__name__}: {reason}); {GL_FIX}")


def _open_renderer(model: mujoco.MjModel, *, width: int, height: int, max_geom: int
                   ) -> mujoco.Renderer:
    try:
        renderer = mujoco.Renderer(model, height, width, max_geom=max_geom)
    # What a missing or unusable backend raises depends on it: FatalError (GLFW without a
    # display), ImportError (EGL or OSMesa libraries missing), AttributeError (MUJOCO_GL=disable,
    # no GLContext at all), RuntimeError/OSError (no EGL device). A too-large frame is a
    # ValueError with its own clear message and is not caught.
    except (mujoco.FatalError, ImportError, AttributeError, RuntimeError, OSError) as error:
        raise _gl_error(error) from error
    # Shadows and reflections cost about 4x per frame in software rendering and show nothing
    # here (agents float just above a plain floor).
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    return renderer


def check_gl() -> None:
    """Raise :class:`RenderUnavailable` unless an OpenGL context can be created.

    Cheap (one tiny offscreen context); lets a pipeline fail before hours of work rather than
    at its rendering stage.
    """
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    _open_renderer(model, width=8, height=8, max_geom=1).close()


def group_colour(group: int) -> np.ndarray:
    """RGBA (4,) of reference group ``group``: a row of :data:`GROUP_COLOURS`."""
    return GROUP_COLOURS[group % len(GROUP_COLOURS)]


def frame_times(times: np.ndarray, *, fps: float) -> np.ndarray:
    """Instants of the frames of a video of a trajectory sampled at ``times`` (T,).

    ``round(duration * fps) + 1`` frames, evenly spaced from the first instant to the last, so
    the first and last frames show the first and last states exactly and the video plays at real
    speed to within half a frame.
    """
    start, end = float(times[0]), float(times[-1])
    return np.linspace(start, end, round((end - start) * fps) + 1)


def interpolate(positions: np.ndarray, times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Positions (T, N, d) at ``times`` (T,) linearly interpolated at ``at`` (F,) -> (F, N, d).

    Instants outside ``[times[0], times[-1]]`` are clamped to the ends.
    """
    at = np.clip(at, times[0], times[-1])
    after = np.clip(np.searchsorted(times, at, side="right"), 1, len(times) - 1)
    weight = ((at - times[after - 1]) / (times[after] - times[after - 1]))[:, None, None]
    return (1 - weight) * positions[after - 1] + weight * positions[after]


def _check_trajectory(scenario: Scenario, positions, times, assignment
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    positions, times = np.asarray(positions, dtype=float), np.asarray(times, dtype=float)
    shape = (scenario.agents.count, scenario.dimension)
    if positions.ndim != 3 or positions.shape[1:] != shape:
        raise ValueError(f"positions must have shape (T, {shape[0]}, {shape[1]}), "
                         f"got {positions.shape}")
    if times.shape != positions.shape[:1] or len(times) < 2 or np.any(np.diff(times) <= 0):
        raise ValueError(f"times must be {len(positions)} increasing instants (one per state, "
                         f"at least two), got shape {times.shape}")
    if assignment is not None:
        assignment = np.asarray(assignment)
        if assignment.shape != positions.shape[:2] or assignment.dtype.kind not in "iu":
            raise ValueError(f"assignment must be integer reference indices of shape "
                             f"{positions.shape[:2]}, got {assignment.dtype} {assignment.shape}")
    return positions, times, assignment


@dataclass(frozen=True)
class _Panel:
    """One trajectory sampled at the frame instants (F frames).

    ``positions`` (F, N, d); ``trails`` (F, TRAIL_SEGMENTS + 1, N, 3) world, newest
    first; ``colours`` (F, N, 4) or None for the scene's own; ``captions`` (F,) text.
    """

    positions: np.ndarray
    trails: np.ndarray
    colours: np.ndarray | None
    captions: list[str]


def _panel(scenario: Scenario, positions, times, at: np.ndarray, *, label: str, assignment,
           resolve_times: Sequence[float], trail: float) -> _Panel:
    positions, times, assignment = _check_trajectory(scenario, positions, times, assignment)
    lags = np.linspace(0.0, trail, TRAIL_SEGMENTS + 1)
    trails = interpolate(positions, times, (at[:, None] - lags).ravel())
    trails = trails.reshape(len(at), len(lags), *positions.shape[1:])
    colours = None
    if assignment is not None:
        # Roles are held from the last state at or before the frame instant.
        state = np.searchsorted(times, at, side="right") - 1
        colours = GROUP_COLOURS[assignment[state] % len(GROUP_COLOURS)]
    resolves = np.sort(np.asarray(resolve_times, dtype=float))
    captions = [f"{label}   t = {t:5.2f} s   re-solves {np.searchsorted(resolves, t, 'right')}"
                for t in at]
    return _Panel(interpolate(positions, times, at), to_world(scenario, trails), colours,
                  captions)


def _add_trails(scene: mujoco.MjvScene, trails: np.ndarray, colours: np.ndarray,
                width: float) -> None:
    """Append fading capsules along ``trails`` (K + 1, N, 3), newest first, coloured (N, 4)."""
    identity = np.eye(3).ravel()
    for segment in range(len(trails) - 1):
        alpha = TRAIL_ALPHA * (1 - segment / (len(trails) - 1))
        for agent, (near, far) in enumerate(zip(trails[segment], trails[segment + 1],
                                                strict=True)):
            # Zero-length segments (before the start, or at rest) would draw as blobs.
            if scene.ngeom == scene.maxgeom or np.array_equal(near, far):
                continue
            geom = scene.geoms[scene.ngeom]
            rgba = np.array([*colours[agent, :3], alpha], dtype=np.float32)
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3),
                                identity, rgba)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, width, near, far)
            scene.ngeom += 1


@lru_cache(maxsize=8)
def _font(height: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=max(CAPTION_MIN_PIXELS, round(height * CAPTION_HEIGHT)))


def _caption(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` (H, W, 3) with ``text`` on a translucent box in its top-left corner."""
    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image, "RGBA")
    font = _font(frame.shape[0])
    margin = max(2, frame.shape[0] // 80)
    left, top, right, bottom = draw.textbbox((2 * margin, 2 * margin), text, font=font)
    draw.rectangle((margin, margin, right + margin, bottom + margin), fill=CAPTION_BACKGROUND)
    draw.text((2 * margin, 2 * margin), text, font=font, fill=(255, 255, 255))
    return np.asarray(image)


def _frames(scenario: Scenario, panels: Sequence[_Panel], *, width: int, height: int,
            camera: str) -> Iterator[np.ndarray]:
    """Frames (height, width * len(panels), 3) uint8, the panels side by side."""
    model = compile_scene(scenario)
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        raise ValueError(f"camera must be 'top' or 'perspective', got {camera!r}")
    index = SceneIndex.from_model(model, scenario)
    is_agent = index.geom_agent >= 0
    agent_geoms = np.empty(scenario.agents.count, dtype=int)
    agent_geoms[index.geom_agent[is_agent]] = np.flatnonzero(is_agent)
    own_colours = model.geom_rgba[agent_geoms].copy()
    data = mujoco.MjData(model)
    trail_width = TRAIL_WIDTH_RADII * scenario.agents.radius
    with _open_renderer(model, width=width, height=height,
                        max_geom=model.ngeom + scenario.agents.count * TRAIL_SEGMENTS) as renderer:
        for frame in range(len(panels[0].captions)):
            images = []
            for panel in panels:
                colours = own_colours if panel.colours is None else panel.colours[frame]
                model.geom_rgba[agent_geoms] = colours
                data.qpos[index.qpos] = panel.positions[frame]
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera)
                _add_trails(renderer.scene, panel.trails[frame], colours, trail_width)
                images.append(_caption(renderer.render(), panel.captions[frame]))
            yield np.concatenate(images, axis=1)


def render_frames(scenario: Scenario, positions: np.ndarray, times: np.ndarray, *,
                  stage: str, assignment: np.ndarray | None = None,
                  resolve_times: Sequence[float] = (), fps: float = 30, width: int = 640,
                  height: int = 480, camera: str = "top", trail: float = 0.5
                  ) -> Iterator[np.ndarray]:
    """Render a trajectory frame by frame (see :func:`render_trajectory` for the options).

    Yields
    ------
    np.ndarray
        (height, width, 3) uint8 RGB frames at :func:`frame_times`.

    Raises
    ------
    RenderUnavailable
        When no OpenGL context can be created (on the first frame).
    """
    times = np.asarray(times, dtype=float)
    at = frame_times(times, fps=fps)
    panel = _panel(scenario, positions, times, at, label=stage, assignment=assignment,
                   resolve_times=resolve_times, trail=trail)
    return _frames(scenario, [panel], width=width, height=height, camera=camera)


def write_video(path: str | Path, frames: Iterable[np.ndarray], *, fps: float = 30) -> Path:
    """Encode frames (H, W, 3) uint8 as an H.264 video at ``fps``, atomically; return the path.

    Frames are streamed to ffmpeg (the imageio-ffmpeg binary) one at a time, so a long video
    never sits in memory. H.264 needs even H and W.
    """
    path = Path(path)
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise ValueError("write_video needs at least one frame")
    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
    with atomic_path(path) as temporary, mediapy.VideoWriter(
            temporary, shape=first.shape[:2], fps=fps) as writer:
        writer.add_image(first)
        for frame in frames:
            writer.add_image(frame)
    return path


def render_trajectory(scenario: Scenario, positions: np.ndarray, times: np.ndarray, *,
                      path: str | Path, stage: str, assignment: np.ndarray | None = None,
                      resolve_times: Sequence[float] = (), fps: float = 30, width: int = 640,
                      height: int = 480, camera: str = "top", trail: float = 0.5) -> Path:
    """Render a trajectory of the scenario's agents to a video file.

    Parameters
    ----------
    scenario : Scenario
        The problem; its scene (agents, obstacles, reference markers, cameras) is drawn.
    positions : np.ndarray
        Positions (T, N, d) at ``times``: a plan, an open-loop replay or a tracked run.
    times : np.ndarray
        Increasing instants (T,), s.
    path : str or Path
        Video file to write (``.mp4``), atomically.
    stage : str
        Caption label, e.g. ``"plan"``, ``"open loop"``, ``"tracking"``.
    assignment : np.ndarray, optional
        Reference index of each agent at each state (T, N); agents take its group colour
        (:func:`group_colour`), held from the last state at or before each frame. Default: the
        agents' own colour.
    resolve_times : sequence of float
        Instants of re-solves; the caption counts those at or before the frame.
    fps : float
        Frame rate. The video has ``round(duration * fps) + 1`` frames (:func:`frame_times`),
        positions interpolated linearly in time between states.
    width, height : int
        Frame size in pixels, at most the arena's offscreen buffer (1920 x 1080); even for H.264.
    camera : str
        ``"top"`` (top-down, default) or ``"perspective"``.
    trail : float
        Length of each agent's fading trail, s; 0 for none.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    RenderUnavailable
        When no OpenGL context can be created.
    """
    frames = render_frames(scenario, positions, times, stage=stage, assignment=assignment,
                           resolve_times=resolve_times, fps=fps, width=width, height=height,
                           camera=camera, trail=trail)
    return write_video(path, frames, fps=fps)


def render_side_by_side(scenario: Scenario, left_positions: np.ndarray,
                        right_positions: np.ndarray, times: np.ndarray, *, path: str | Path,
                        labels: tuple[str, str] = ("plan", "physics"),
                        assignments: tuple[np.ndarray | None, np.ndarray | None] = (None, None),
                        resolve_times: tuple[Sequence[float], Sequence[float]] = ((), ()),
                        fps: float = 30, width: int = 640, height: int = 480,
                        camera: str = "top", trail: float = 0.5) -> Path:
    """Render two trajectories of the same instants side by side, left and right.

    ``left_positions`` and ``right_positions`` are (T, N, d) at ``times`` (T,); ``labels``,
    ``assignments`` ((T, N) or None each) and ``resolve_times`` are per panel, left first. Each
    panel is ``width`` x ``height``, so frames are (height, 2 * width, 3). Other options as in
    :func:`render_trajectory`.
    """
    times = np.asarray(times, dtype=float)
    at = frame_times(times, fps=fps)
    panels = [_panel(scenario, positions, times, at, label=label, assignment=assignment,
                     resolve_times=resolves, trail=trail)
              for positions, label, assignment, resolves in zip(
                  (left_positions, right_positions), labels, assignments, resolve_times,
                  strict=True)]
    frames = _frames(scenario, panels, width=width, height=height, camera=camera)
    return write_video(path, frames, fps=fps)
