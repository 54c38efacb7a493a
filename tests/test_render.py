"""Videos and figures: decoded back, checked pixel by pixel against the camera geometry."""

from __future__ import annotations

import math

import imageio_ffmpeg
import matplotlib.image
import mujoco
import numpy as np
import pytest

from mascot_mj.media import figures, render
from mascot_mj.physics.scene import compile_scene

# Small frames keep the file fast; the agents are still several pixels across.
WIDTH, HEIGHT, FPS = 320, 240, 10
GROUPS = np.array([0, 0, 1, 1])


@pytest.fixture(scope="module")
def gl():
    """Skip, with the reason, where no OpenGL context can be created."""
    try:
        render.check_gl()
    except render.RenderUnavailable as error:
        pytest.skip(str(error))


@pytest.fixture
def scenario(make_scenario):
    """Four agents around the origin, a modelled cylinder and an unmodelled (hidden) box."""
    return make_scenario({
        "agents": {"start": {"layout": "points",
                             "points": [[0.0, 0.3], [0.3, 0.0], [0.0, -0.3], [-0.3, 0.0]]}},
        "obstacles": [
            {"kind": "cylinder", "centre": [1.0, 0.9], "radius": 0.15},
            {"kind": "box", "centre": [1.0, -0.9], "half_size": [0.15, 0.15], "modelled": False},
        ],
    })


def straight_lines(scenario) -> tuple[np.ndarray, np.ndarray]:
    """Positions (S + 1, N, d) moving each agent straight to a ring point, and the times."""
    start = scenario.agents.start
    end = scenario.terminal.shape.points
    fraction = np.linspace(0.0, 1.0, scenario.horizon.steps + 1)[:, None, None]
    return (1 - fraction) * start + fraction * end, scenario.horizon.times


def read_video(path) -> tuple[tuple[int, int], list[np.ndarray]]:
    """(width, height) and the decoded RGB frames of a video file."""
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    return meta["size"], [np.frombuffer(f, np.uint8).reshape(height, width, 3) for f in reader]


def pixel_of(scenario, camera: str, world: np.ndarray) -> tuple[int, int]:
    """(row, column) where a world point (3,) appears, from the camera's pose and fovy."""
    model = compile_scene(scenario)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = model.camera(camera).id
    # cam_xmat's columns are the camera's x (right), y (up) and z axes; it looks along -z.
    local = data.cam_xmat[cam].reshape(3, 3).T @ (world - data.cam_xpos[cam])
    focal = HEIGHT / 2 / math.tan(math.radians(model.cam_fovy[cam]) / 2)
    column = WIDTH / 2 + focal * local[0] / -local[2]
    row = HEIGHT / 2 - focal * local[1] / -local[2]
    return int(row), int(column)


def top_face(model: mujoco.MjModel, name: str) -> np.ndarray:
    """World centre (3,) of the top face of a 2D scene's cylinder or box geom."""
    geom = model.geom(name)
    half_height = geom.size[1 if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER else 2]
    return geom.pos + [0.0, 0.0, half_height]


def test_frame_times_count_and_ends():
    times = np.linspace(0.0, 1.04, 27)
    at = render.frame_times(times, fps=30)
    assert len(at) == round(1.04 * 30) + 1 == 32
    assert at[0] == 0.0 and at[-1] == 1.04
    assert np.allclose(np.diff(at), 1.04 / 31)


def test_interpolate_is_linear_in_time_and_clamped():
    positions = np.array([[[0.0, 0.0]], [[1.0, 2.0]], [[3.0, 2.0]]])
    times = np.array([0.0, 1.0, 3.0])
    at = np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 3.0, 4.0])
    expected = [[0, 0], [0, 0], [0.5, 1], [1, 2], [2, 2], [3, 2], [3, 2]]
    assert np.allclose(render.interpolate(positions, times, at)[:, 0], expected)


@pytest.mark.parametrize("camera", ["top", "perspective"])
def test_agents_show_their_group_colour_where_the_camera_projects_them(gl, scenario, camera):
    positions, times = straight_lines(scenario)
    assignment = np.tile(GROUPS, (len(times), 1))
    frame = next(render.render_frames(scenario, positions, times, stage="plan",
                                      assignment=assignment, width=WIDTH, height=HEIGHT,
                                      camera=camera, trail=0.0)).astype(float)
    palette = 255 * render.GROUP_COLOURS[:2, :3]
    for agent, group in enumerate(GROUPS):
        world = np.array([*scenario.agents.start[agent], scenario.agents.radius])
        pixel = frame[pixel_of(scenario, camera, world)]
        distances = np.linalg.norm(palette - pixel, axis=1)
        assert distances.argmin() == group, (agent, pixel, distances)
        assert distances[group] < 60, (agent, pixel)


def test_unmodelled_obstacles_are_red_and_modelled_ones_grey(gl, scenario):
    positions, times = straight_lines(scenario)
    frame = next(render.render_frames(scenario, positions, times, stage="plan", width=WIDTH,
                                      height=HEIGHT, trail=0.0)).astype(int)
    model = compile_scene(scenario)
    grey = frame[pixel_of(scenario, "top", top_face(model, "obstacle0"))]
    red = frame[pixel_of(scenario, "top", top_face(model, "hidden1"))]
    assert grey.max() - grey.min() < 20, grey
    assert red[0] - red[1:].max() > 40, red


def test_trails_are_drawn_behind_moving_agents(gl, scenario):
    positions, times = straight_lines(scenario)
    frames = [list(render.render_frames(scenario, positions, times, stage="plan", width=WIDTH,
                                        height=HEIGHT, fps=FPS, trail=trail))[5]
              for trail in (0.0, 0.5)]
    changed = np.abs(frames[0].astype(int) - frames[1]).max(axis=-1) > 30
    # Only thin lines change: some pixels, but a small fraction of the frame.
    assert 20 < changed.sum() < 0.05 * changed.size


def test_video_decodes_with_the_frame_count_and_size(gl, scenario, tmp_path):
    positions, times = straight_lines(scenario)
    path = render.render_trajectory(
        scenario, positions, times, path=tmp_path / "plan.mp4", stage="tracking",
        assignment=np.tile(GROUPS, (len(times), 1)), resolve_times=[0.5], fps=FPS,
        width=WIDTH, height=HEIGHT)
    size, frames = read_video(path)
    assert size == (WIDTH, HEIGHT)
    assert len(frames) == round(scenario.horizon.duration * FPS) + 1
    assert all(frame.std() > 10 for frame in frames), "a blank frame"
    assert np.abs(frames[0].astype(int) - frames[-1]).max() > 100, "frames do not change"
    assert [p.name for p in tmp_path.iterdir()] == ["plan.mp4"], "temporary file left behind"


def test_side_by_side_video_is_two_panels_wide(gl, scenario, tmp_path):
    positions, times = straight_lines(scenario)
    path = render.render_side_by_side(scenario, positions, positions[::-1], times,
                                      path=tmp_path / "compare.mp4", fps=FPS, width=WIDTH,
                                      height=HEIGHT)
    size, frames = read_video(path)
    assert size == (2 * WIDTH, HEIGHT)
    assert len(frames) == round(scenario.horizon.duration * FPS) + 1
    # Below the captions, which differ anyway.
    scene = frames[0][HEIGHT // 5:]
    left, right = scene[:, :WIDTH].astype(int), scene[:, WIDTH:]
    assert np.abs(left - right).max() > 100, "the panels show the same trajectory"


@pytest.fixture
def scenario_3d(make_scenario):
    return make_scenario({
        "dimension": 3,
        "agents": {"start": {"layout": "grid", "rows": 2, "cols": 2, "spacing": 0.5,
                             "centre": [0.0, 0.0, 0.5]}},
        "terminal": {"shape": {"kind": "ring", "centre": [1.0, 0.0, 1.0], "radius": 0.4,
                               "count": 4}},
    })


def assert_png(path):
    image = matplotlib.image.imread(path)
    width, height = figures.FIGURE_SIZE
    assert image.shape[:2] == (round(height * figures.DPI), round(width * figures.DPI))
    assert image[..., :3].std() > 0.05, "uniform image"


@pytest.mark.parametrize("which", ["scenario", "scenario_3d"])
def test_trajectory_figure_is_a_png(which, request, tmp_path):
    scenario = request.getfixturevalue(which)
    positions, _ = straight_lines(scenario)
    assert_png(figures.trajectories_png(scenario, positions, tmp_path / "trajectories.png"))
    assert [p.name for p in tmp_path.iterdir()] == ["trajectories.png"]


def test_trajectory_figure_draws_unmodelled_obstacles_dashed_red(scenario):
    positions, _ = straight_lines(scenario)
    axes = figures.trajectories_figure(scenario, positions).axes[0]
    modelled, hidden = axes.patches
    assert modelled.get_linestyle() == "solid" and modelled.get_facecolor()[3] == 1
    assert hidden.get_linestyle() == "--" and hidden.get_facecolor()[3] == 0
    red, green, blue, _ = hidden.get_edgecolor()
    assert red > 2 * max(green, blue)


def test_cost_history_figure_skips_zero_terms(tmp_path):
    history = np.column_stack([np.geomspace(10, 0.1, 30), np.geomspace(5, 0.05, 30),
                               np.zeros(30)])
    names = ["total", "terminal_shape", "congestion"]
    axes = figures.cost_history_figure(history, names).axes[0]
    assert [line.get_label() for line in axes.get_lines()] == names[:2]
    assert axes.get_yscale() == "log"
    assert_png(figures.cost_history_png(history, names, tmp_path / "costs.png"))


def test_deviation_figure_is_a_png(tmp_path):
    times = np.linspace(0.0, 2.0, 101)
    curves = {"open loop": 0.01 * times ** 2, "tracked": 0.002 * np.sin(times) ** 2}
    assert_png(figures.deviation_png(times, curves, tmp_path / "deviation.png"))
