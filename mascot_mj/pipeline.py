"""The stages of a run on a directory, as a Python API that the CLI is a thin shell over.

>>> from mascot_mj import pipeline
>>> scenario = pipeline.load("split", overrides={"optimiser.iterations": 5})
>>> solution = pipeline.optimise(scenario, "runs/split", progress=False)  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from mascot_mj import io, metrics
from mascot_mj.errors import MascotError
from mascot_mj.physics import scene, simulate, track
from mascot_mj.plan.costs import TERMS, Problem
from mascot_mj.plan.optimise import Solution, solve
from mascot_mj.scenario import Scenario, load_scenario

PLAN_FILE = "plan.npz"
SIM_FILE = "sim.npz"
TRACK_FILE = "track.npz"


def load(source: str | Path, *, overrides: dict | None = None) -> Scenario:
    """Load a shipped name or a TOML file, with dotted-key overrides (``"optimiser.method"``)."""
    return load_scenario(source, overrides=overrides)


def states(positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """Stack positions and velocities (T, N, d) into the plan layout (T, N, 2d)."""
    return np.concatenate([positions, velocities], axis=-1)


def plan_report(scenario: Scenario, solution: Solution, assignment: np.ndarray) -> dict:
    """The ``plan`` section of report.json (obstacle clearance over modelled obstacles)."""
    return {
        **metrics.outcome(scenario, solution.positions, obstacles=scenario.modelled_obstacles),
        "role_switches": metrics.role_switches(assignment),
        "max_control": float(np.abs(solution.controls).max()),
        "max_accel": scenario.agents.max_accel,
        "final_speed": metrics.final_speed(solution.velocities),
        "iterations": solution.iterations,
        "evaluations": solution.evaluations,
        "converged": solution.converged,
        "stop_reason": solution.stop_reason,
        "method": solution.method,
        "wall_seconds": solution.wall_seconds,
        "costs": solution.costs,
    }


def optimise(scenario: Scenario, out: str | Path, *, progress: bool = True) -> Solution:
    """Solve the scenario and write plan.npz, scenario.toml and the report's ``plan`` section."""
    problem = Problem(scenario)
    solution = solve(problem, progress=progress, description=f"optimise {scenario.name}")
    assignment = problem.assignment(problem.tensor(solution.positions))
    out = Path(out)
    history = np.stack([solution.history[name] for name in ("total", *TERMS)], axis=1)
    io.write_npz(
        out / PLAN_FILE,
        controls=solution.controls,
        states=states(solution.positions, solution.velocities),
        times=scenario.horizon.times,
        substeps=np.int64(scenario.horizon.substeps),
        timestep=np.float64(scenario.horizon.timestep),
        terminal_targets=scenario.terminal.shape.points,
        terminal_weights=scenario.terminal.shape.weights,
        running_targets=scenario.running.shape.points,
        running_weights=scenario.running.shape.weights,
        assignment=assignment,
        cost_history=history,
        cost_terms=np.array(("total", *TERMS)),
    )
    io.write_toml(out / io.SCENARIO_FILE, scenario.config)
    report = plan_report(scenario, solution, assignment)
    report["transport"] = problem.transport_report(problem.tensor(solution.positions))
    io.update_report(out, "plan", report)
    return solution


def load_run(directory: str | Path) -> tuple[Scenario, dict[str, np.ndarray]]:
    """The resolved scenario and the plan arrays of a run directory written by :func:`optimise`."""
    directory = Path(directory)
    if not directory.is_dir():
        raise MascotError(f"run directory {directory} does not exist; create it with "
                          "mascot-mj optimise SCENARIO --out DIR")
    scenario_file = directory / io.SCENARIO_FILE
    if not scenario_file.is_file():
        raise MascotError(f"{scenario_file} not found; {directory} is not a run directory "
                          "(mascot-mj optimise writes one)")
    return load_scenario(scenario_file), io.read_npz(directory / PLAN_FILE)


def positions_of(states_array: np.ndarray) -> np.ndarray:
    """Positions (T, N, d) of states in the plan layout (T, N, 2d)."""
    return states_array[..., : states_array.shape[-1] // 2]


def replay_plan(directory: str | Path) -> dict:
    """Replay a run's plan open-loop in MuJoCo; write sim.npz and the ``simulation`` section.

    The scene is the world the plan was made for: agents of the planned mass and the modelled
    obstacles, so the report isolates what physics itself changes (contacts, finite size).
    Disturbances and unmodelled obstacles act in the tracking stage, which also runs the plan
    open loop among them.
    """
    scenario, plan = load_run(directory)
    nominal = scene.compile_scene(scenario, include_unmodelled=False)
    result = simulate.replay(scenario, plan["controls"], model=nominal)
    report = simulate.simulation_report(scenario, positions_of(plan["states"]), result)
    contacts = result.contacts
    io.write_npz(
        Path(directory) / SIM_FILE,
        states=states(result.positions, result.velocities),
        times=result.times,
        deviation=np.linalg.norm(result.positions - positions_of(plan["states"]), axis=-1),
        agent_contact_pairs=np.array(sorted(contacts.agent_pairs), dtype=np.int64).reshape(-1, 2),
        obstacle_contact_pairs=np.array(sorted(contacts.obstacle_pairs),
                                        dtype=np.int64).reshape(-1, 2),
    )
    io.update_report(directory, "simulation", report)
    return report


def write_model(scenario: Scenario, path: str | Path) -> Path:
    """Write the compiled MuJoCo scene of a scenario as MJCF (viewable in MuJoCo's viewer)."""
    path = Path(path)
    with io.atomic_path(path) as temporary:
        scene.write_scene_xml(scenario, temporary)
    return path


def track_plan(directory: str | Path, *, mode: str | None = None, progress: bool = True) -> dict:
    """Track a run's plan in MuJoCo under the scenario's disturbances; write track.npz and the
    ``tracking`` section.

    The same plan is also run open loop under the same disturbances, for comparison
    (``open_loop_terminal_shape_emd``; its states are ``open_loop_states`` in track.npz).
    """
    scenario, plan = load_run(directory)
    positions = positions_of(plan["states"])
    velocities = plan["states"][..., positions.shape[-1]:]
    arguments = (scenario, plan["controls"], positions, velocities)
    open_loop = track.track(*arguments, mode="open-loop", progress=False)
    tracked = track.track(*arguments, mode=mode, progress=progress)
    report = track.tracking_report(
        scenario, tracked,
        open_loop_terminal_shape_emd=metrics.terminal_shape_emd(scenario,
                                                                open_loop.positions[-1]))
    io.write_npz(Path(directory) / TRACK_FILE, **track.track_arrays(tracked),
                 open_loop_states=open_loop.states)
    io.update_report(directory, "tracking", report)
    return report


@dataclass(frozen=True)
class VideoOptions:
    """How videos are rendered: frames per second, frame size (pixels), camera (``"top"`` or
    ``"perspective"``), and whether to add ``plan_vs_physics.mp4``."""

    fps: float = 30.0
    width: int = 640
    height: int = 480
    camera: str = "top"
    side_by_side: bool = False


@dataclass
class RenderOutcome:
    """Files a render stage wrote, and why videos are missing if they are."""

    files: list[Path] = field(default_factory=list)
    video_error: str | None = None


def _optional_npz(directory: Path, name: str) -> dict[str, np.ndarray] | None:
    return io.read_npz(directory / name) if (directory / name).is_file() else None


def render_run(directory: str | Path, *, video: VideoOptions | None = VideoOptions(),
               progress: bool = True) -> RenderOutcome:
    """Figures and videos of every stage a run directory holds.

    Figures (matplotlib): ``trajectories.png`` (the plan, in the paper's style),
    ``trajectories_physics.png`` (the tracked run, else the replay), ``cost_history.png``,
    ``deviation.png`` (distance from the plan over time: open loop in the nominal world, open
    loop among the disturbances, tracked). Videos (``video=None`` skips them): ``plan.mp4``
    (kinematic playback of the plan), ``open_loop.mp4`` (the plan's controls in MuJoCo, among the
    disturbances when the tracking stage ran), ``video.mp4`` (the tracked run, else the
    replay) and,
    with ``side_by_side``, ``plan_vs_physics.mp4``. When no OpenGL context can be created, the
    figures are still written and ``video_error`` says why the videos are not.
    """
    from mascot_mj.media import figures, render  # matplotlib and GL only when rendering

    directory = Path(directory)
    scenario, plan = load_run(directory)
    sim = _optional_npz(directory, SIM_FILE)
    tracked = _optional_npz(directory, TRACK_FILE)
    times = plan["times"]
    plan_positions = positions_of(plan["states"])
    physics = tracked if tracked is not None else sim
    outcome = RenderOutcome()
    files = outcome.files
    files.append(figures.trajectories_png(scenario, plan_positions, directory /
                                          "trajectories.png", title=f"{scenario.name}: plan"))
    open_loop = (("open loop", tracked["open_loop_states"]) if tracked is not None else
                 ("open loop, nominal world", sim["states"]) if sim is not None else None)
    if physics is not None:
        label = "tracked" if tracked is not None else "open-loop replay"
        files.append(figures.trajectories_png(
            scenario, positions_of(physics["states"]), directory / "trajectories_physics.png",
            title=f"{scenario.name}: MuJoCo, {label}"))
    files.append(figures.cost_history_png(plan["cost_history"], list(plan["cost_terms"]),
                                          directory / "cost_history.png",
                                          title=f"{scenario.name}: cost history"))
    curves = {}
    if sim is not None:
        curves["open loop, nominal world"] = sim["deviation"].max(axis=1)
    if tracked is not None:
        curves["open loop, disturbed"] = np.linalg.norm(
            positions_of(tracked["open_loop_states"]) - plan_positions, axis=-1).max(axis=1)
        curves["tracked"] = tracked["deviations"]
    if curves:
        files.append(figures.deviation_png(times, curves, directory / "deviation.png",
                                           title=f"{scenario.name}: distance from the plan"))
    if video is None:
        return outcome

    problem = Problem(scenario)
    options = dict(fps=video.fps, width=video.width, height=video.height, camera=video.camera)
    jobs = [("plan.mp4", plan_positions, "plan", plan["assignment"], ())]
    if open_loop is not None:
        jobs.append(("open_loop.mp4", positions_of(open_loop[1]), open_loop[0], None, ()))
    if physics is not None:
        stage = "tracking" if tracked is not None else "open loop"
        resolves = tuple(tracked["resolve_times"]) if tracked is not None else ()
        jobs.append(("video.mp4", positions_of(physics["states"]), stage, None, resolves))
    try:
        render.check_gl()
        for name, positions, stage, assignment, resolves in tqdm(
                jobs, desc=f"render {scenario.name}", disable=None if progress else True,
                leave=False):
            if assignment is None:
                assignment = problem.assignment(problem.tensor(positions))
            files.append(render.render_trajectory(
                scenario, positions, times, path=directory / name, stage=stage,
                assignment=assignment, resolve_times=resolves, **options))
        if video.side_by_side and physics is not None:
            files.append(render.render_side_by_side(
                scenario, plan_positions, positions_of(physics["states"]), times,
                path=directory / "plan_vs_physics.mp4", labels=("plan", jobs[-1][2]),
                assignments=(plan["assignment"], None), **options))
    except render.RenderUnavailable as error:
        outcome.video_error = str(error)
    return outcome


SUMMARY_COLUMNS = ("scenario", "plan EMD", "replay EMD", "tracked EMD", "open-loop EMD",
                   "resolves", "contacts", "min sep (m)", "seconds")


def summary_row(name: str, report: dict, seconds: float) -> tuple[str, ...]:
    """One line of the end-of-run table from a run's report."""
    plan, sim, tracked = (report.get(key, {}) for key in ("plan", "simulation", "tracking"))

    def number(section: dict, key: str, fmt: str = ".3g") -> str:
        value = section.get(key)
        return "-" if value is None else format(value, fmt)

    return (name, number(plan, "terminal_shape_emd"), number(sim, "terminal_shape_emd"),
            number(tracked, "terminal_shape_emd"), number(tracked, "open_loop_terminal_shape_emd"),
            number(tracked, "resolves", "d"), number(tracked or sim, "agent_contacts", "d"),
            number(tracked or sim, "min_separation", ".3f"), f"{seconds:.1f}")


def run(scenario: Scenario, out: str | Path, *, video: VideoOptions | None = VideoOptions(),
        progress: bool = True) -> tuple[dict, RenderOutcome]:
    """Every stage into ``out``: optimise, simulate, track, render; returns the report."""
    optimise(scenario, out, progress=progress)
    replay_plan(out)
    track_plan(out, progress=progress)
    outcome = render_run(out, video=video, progress=progress)
    return io.read_report(Path(out)), outcome
