"""The stages of a run on a directory, as a Python API that the CLI is a thin shell over.

>>> from mascot_mj import pipeline
>>> scenario = pipeline.load("split", overrides={"optimiser.iterations": 5})
>>> solution = pipeline.optimise(scenario, "runs/split", progress=False)  # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mascot_mj import io, metrics, runcheck, rundir, signals
from mascot_mj.errors import MascotError, OptionError, ScenarioError
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import Solution, solve
from mascot_mj.scenario import Scenario, Video, check_video_fields, load_scenario
from mascot_mj.scenario.vehicle_kinds import VEHICLES
from mascot_mj.show import baseline, export, safety

PLAN_FILE = rundir.PLAN_FILE
SIM_FILE = "sim.npz"
TRACK_FILE = "track.npz"
FIGURE_FILES = ("trajectories.png", "trajectories_physics.png", "cost_history.png",
                "deviation.png")
VIDEO_FILES = ("plan.mp4", "open_loop.mp4", "video.mp4", "plan_vs_physics.mp4")

# What each stage writes and is made from: a stage that rewrites its files first removes those
# of every stage made from it (rundir.clear_derived), so a directory never mixes two runs.
rundir.register_stage("plan", files=(PLAN_FILE, io.SCENARIO_FILE))
rundir.register_stage("simulation", files=(SIM_FILE,), after=("plan",))
rundir.register_stage("tracking", files=(TRACK_FILE,), after=("plan",))
rundir.register_stage("render", files=FIGURE_FILES + VIDEO_FILES,
                      after=("plan", "simulation", "tracking"))
rundir.register_stage("safety", after=("plan", "simulation", "tracking"))
# Exports at their default places (DIR/trajectories.csv, DIR/skybrush/) are listed in the
# report's ``export`` section, so a new plan or physics run removes them too.
rundir.register_stage("export", after=("plan", "simulation", "tracking"))


def load(source: str | Path, *, overrides: dict | None = None) -> Scenario:
    """Load a shipped name or a TOML file, with dotted-key overrides (``"optimiser.method"``)."""
    return load_scenario(source, overrides=overrides)


def plan_report(scenario: Scenario, solution: Solution, assignment: np.ndarray) -> dict:
    """The ``plan`` section of report.json (obstacle clearance over modelled obstacles;
    ``feasibility``: :attr:`~mascot_mj.scenario.load.Scenario.formations`)."""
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
        "gradient_norm": solution.gradient_norm,
        "relative_gradient": solution.relative_gradient,
        "gtol": solution.gtol,
        "diverged": solution.diverged,
        "interrupted": solution.interrupted,
        "method": solution.method,
        "preconditioner": scenario.optimiser.preconditioner,
        "plans": scenario.optimiser.plans,
        "outer_iterations": solution.outer_iterations,
        "constraints": solution.constraints,
        "wall_seconds": solution.wall_seconds,
        "costs": solution.costs,
        "feasibility": scenario.formations,
    }


def optimise(scenario: Scenario, out: str | Path, *, progress: bool = True,
             time_budget: float | None = None) -> Solution:
    """Solve the scenario and write plan.npz, scenario.toml and the report's ``plan`` section.

    ``out`` is checked (and locked, :func:`mascot_mj.rundir.lock`) before the solve. Writing a
    new plan removes every file and report section of the directory's previous run. When the
    solve is interrupted (SIGINT, or SIGTERM under the CLI), the best plan so far is written,
    marked ``stop_reason = "interrupted"``, and :class:`KeyboardInterrupt` is raised again.
    ``time_budget`` (s) ends the solve with its best iterate
    (:func:`~mascot_mj.plan.optimise.solve`).
    """
    with rundir.lock(out) as out:
        problem = Problem(scenario)
        initial = (baseline.baseline_controls(scenario)
                   if scenario.optimiser.initial == "straight-lines" else None)
        solution = solve(problem, initial_controls=initial, progress=progress,
                         description=f"optimise {scenario.name}", time_budget=time_budget)
        assignment = problem.assignment(problem.tensor(solution.positions))
        report = plan_report(scenario, solution, assignment)
        report["transport"] = problem.transport_report(problem.tensor(solution.positions))
        with signals.deferred():  # a plan is never left without its scenario, or beside an old one
            _write_plan(scenario, solution, assignment, report, out)
    if getattr(solution, "interrupted", False):
        raise KeyboardInterrupt(f"wrote the best plan so far to {out / PLAN_FILE} "
                                "(stop_reason interrupted, not converged)")
    return solution


def _write_plan(scenario: Scenario, solution: Solution, assignment: np.ndarray, report: dict,
                out: Path) -> None:
    rundir.clear_derived(out, "plan")
    (out / PLAN_FILE).unlink(missing_ok=True)
    io.write_toml(out / io.SCENARIO_FILE, scenario.document())
    names = list(solution.history)  # "total", then every term of the problem
    history = np.stack([solution.history[name] for name in names], axis=1)
    io.write_npz(
        out / PLAN_FILE,
        controls=solution.controls,
        states=io.pack_states(solution.positions, solution.velocities),
        times=scenario.horizon.times,
        substeps=np.int64(scenario.horizon.substeps),
        timestep=np.float64(scenario.horizon.timestep),
        terminal_targets=scenario.terminal.shape.points,
        terminal_weights=scenario.terminal.shape.weights,
        running_targets=scenario.running.shape.points,
        running_weights=scenario.running.shape.weights,
        assignment=assignment,
        cost_history=history,
        cost_terms=np.array(names),
        **{runcheck.SCENARIO_STAMP_KEY: rundir.file_sha256(out / io.SCENARIO_FILE)},
    )
    # Sections of the previous run carry its plan's stamp, so this drops them all.
    rundir.write_section(out, "plan", report, stamp=rundir.plan_stamp(out))


def load_run(directory: str | Path) -> tuple[Scenario, dict[str, np.ndarray]]:
    """The resolved scenario and the plan arrays of a run directory written by :func:`optimise`.

    The plan is checked against the scenario (:func:`mascot_mj.runcheck.check_plan`): a
    damaged directory is a one-line :class:`~mascot_mj.errors.MascotError` naming the file.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise MascotError(f"run directory {directory} does not exist; create it with "
                          "mascot-mj optimise SCENARIO --out DIR")
    scenario_file = directory / io.SCENARIO_FILE
    if not scenario_file.is_file():
        raise MascotError(f"{scenario_file} not found; {directory} is not a run directory "
                          "(mascot-mj optimise writes one)")
    try:
        scenario = load_scenario(scenario_file)
    except ScenarioError as error:
        where = "" if str(scenario_file) in str(error) else f"{scenario_file}: "
        raise MascotError(f"{where}{error}; re-run mascot-mj optimise") from None
    io.read_report(directory)  # a damaged report fails here, before any work
    plan = io.read_npz(directory / PLAN_FILE)
    runcheck.check_plan(directory / PLAN_FILE, plan, scenario,
                        scenario_sha256=rundir.file_sha256(scenario_file))
    return scenario, plan


#: The arrays of sim.npz and track.npz that later stages read, and their shapes (letters as in
#: :func:`mascot_mj.runcheck.check_derived`).
SIM_ARRAYS = {"states": "T N 2d", "times": "T", "deviation": "T N",
              "agent_contact_pairs": "K 2", "obstacle_contact_pairs": "K 2"}
TRACK_ARRAYS = {"states": "T N 2d", "times": "T", "deviations": "T",
                "open_loop_states": "T N 2d", "resolve_times": "K"}
#: The attitude arrays, unit quaternions (w x y z, body to world) at the control instants,
#: that sim.npz and track.npz add for a vehicle that turns (:func:`records_orientations`).
SIM_ORIENTATIONS = {"orientations": "T N 4"}
TRACK_ORIENTATIONS = {"orientations": "T N 4", "open_loop_orientations": "T N 4"}


def records_orientations(scenario: Scenario) -> bool:
    """Whether the run files of ``scenario`` hold the agents' orientations: when its vehicle
    :attr:`~mascot_mj.scenario.vehicle_kinds.VehicleKind.turns`."""
    return VEHICLES[scenario.agents.model].turns


def load_derived(directory: str | Path, scenario: Scenario, *, stamp: str
                 ) -> tuple[dict[str, np.ndarray] | None, dict[str, np.ndarray] | None]:
    """sim.npz and track.npz of a run directory (None where absent), checked against the plan
    (``stamp``, :func:`mascot_mj.rundir.plan_stamp`) and the scenario."""
    directory = Path(directory)
    turns = records_orientations(scenario)
    found = []
    for name, stage, expected, orientations in (
            (SIM_FILE, "simulate", SIM_ARRAYS, SIM_ORIENTATIONS),
            (TRACK_FILE, "track", TRACK_ARRAYS, TRACK_ORIENTATIONS)):
        arrays = _optional_npz(directory, name)
        if arrays is not None:
            expected = {**expected, **orientations} if turns else expected
            runcheck.check_derived(directory / name, arrays, scenario, stamp=stamp, stage=stage,
                                   expected=expected, finite=expected,
                                   quaternions=orientations if turns else ())
        found.append(arrays)
    return found[0], found[1]


def replay_plan(directory: str | Path) -> dict:
    """Replay a run's plan open-loop in MuJoCo; write sim.npz and the ``simulation`` section.

    The scene is the world the plan was made for: agents of the planned mass and the modelled
    obstacles, so the report isolates what physics itself changes (contacts, finite size).
    Disturbances and unmodelled obstacles act in the tracking stage, which also runs the plan
    open loop among them.
    """
    from mascot_mj.physics import scene, simulate  # MuJoCo only in the stages that use it

    with rundir.lock(directory, create=False) as directory:
        scenario, plan = load_run(directory)
        stamp = rundir.plan_stamp(directory)
        nominal = scene.compile_scene(scenario, include_unmodelled=False)
        result = simulate.replay(scenario, plan["controls"], model=nominal)
        report = simulate.simulation_report(scenario, io.unpack_states(plan["states"])[0], result)
        orientations = ({"orientations": result.orientations}
                        if records_orientations(scenario) else {})
        with signals.deferred():
            rundir.clear_derived(directory, "simulation")
            _write_replay(directory, plan, result, report, orientations, stamp=stamp)
    return report


def _write_replay(directory: Path, plan: dict, result, report: dict,
                  orientations: dict[str, np.ndarray], *, stamp: str) -> None:
    contacts = result.contacts
    io.write_npz(
        directory / SIM_FILE,
        states=io.pack_states(result.positions, result.velocities),
        times=result.times,
        deviation=np.linalg.norm(result.positions - io.unpack_states(plan["states"])[0], axis=-1),
        agent_contact_pairs=np.array(sorted(contacts.agent_pairs), dtype=np.int64).reshape(-1, 2),
        obstacle_contact_pairs=np.array(sorted(contacts.obstacle_pairs),
                                        dtype=np.int64).reshape(-1, 2),
        **orientations,
        **{rundir.STAMP_KEY: stamp},
    )
    rundir.write_section(directory, "simulation", report, stamp=stamp)


def write_model(scenario: Scenario, path: str | Path) -> Path:
    """Write the compiled MuJoCo scene of a scenario as MJCF (viewable in MuJoCo's viewer)."""
    if os.fspath(path).strip() == "":
        raise MascotError("the scene file is an empty path; give one, e.g. --out scene.xml")
    from mascot_mj.physics import scene  # MuJoCo only in the stages that use it

    path = Path(path)
    if path.is_dir():
        raise MascotError(f"{path} is a directory; give the scene file to write, e.g. "
                          f"{path / 'scene.xml'}")
    try:
        with io.atomic_path(path) as temporary:
            scene.write_scene_xml(scenario, temporary)
    except OSError as error:
        raise MascotError(f"cannot write {path} ({error.strerror or error}); choose a writable "
                          "place") from None
    return path


def track_plan(directory: str | Path, *, mode: str | None = None, progress: bool = True) -> dict:
    """Track a run's plan in MuJoCo under the scenario's disturbances; write track.npz and the
    ``tracking`` section.

    The same plan is also run open loop under the same disturbances, for comparison
    (``open_loop_terminal_shape_emd``; its states are ``open_loop_states`` in track.npz).
    """
    from mascot_mj.physics import track  # MuJoCo only in the stages that use it

    with rundir.lock(directory, create=False) as directory:
        scenario, plan = load_run(directory)
        stamp = rundir.plan_stamp(directory)
        positions, velocities = io.unpack_states(plan["states"])
        arguments = (scenario, plan["controls"], positions, velocities)
        open_loop = track.track(*arguments, mode="open-loop", progress=False)
        # An open-loop tracking run is that same run: the disturbances are drawn from the seed.
        tracked = (open_loop if (mode or scenario.tracking.mode) == "open-loop"
                   else track.track(*arguments, mode=mode, progress=progress))
        report = track.tracking_report(
            scenario, tracked,
            open_loop_terminal_shape_emd=metrics.terminal_shape_emd(scenario,
                                                                    open_loop.positions[-1]))
        orientations = ({"orientations": tracked.orientations,
                         "open_loop_orientations": open_loop.orientations}
                        if records_orientations(scenario) else {})
        with signals.deferred():
            rundir.clear_derived(directory, "tracking")
            io.write_npz(directory / TRACK_FILE, **track.track_arrays(tracked),
                         open_loop_states=open_loop.states, **orientations,
                         **{rundir.STAMP_KEY: stamp})
            rundir.write_section(directory, "tracking", report, stamp=stamp)
    return report


@dataclass(frozen=True)
class VideoOptions:
    """Overrides of the scenario's ``[video]`` table (:class:`~mascot_mj.scenario.load.Video`) for
    one render; None keeps the scenario's value. ``side_by_side`` adds ``plan_vs_physics.mp4``
    to the videos.

    Checked on construction against the same schema fields, errors naming the command-line
    option (:class:`~mascot_mj.errors.OptionError`, before any work): ``fps`` in
    [:data:`~mascot_mj.scenario.schema.MIN_FPS`, :data:`~mascot_mj.scenario.schema.MAX_FPS`];
    ``width`` and ``height`` even (H.264), at least
    :data:`~mascot_mj.scenario.schema.MIN_FRAME_PIXELS` and at most the offscreen buffer
    (:func:`~mascot_mj.resources.offscreen_buffer`, 1920 x 1080); a side-by-side video is two
    such panels wide.
    """

    fps: float | None = None
    width: int | None = None
    height: int | None = None
    camera: str | None = None
    trail: float | None = None
    samples: int | None = None
    videos: tuple[str, ...] | None = None
    side_by_side: bool = False

    def __post_init__(self):
        try:
            check_video_fields(self._given(), name=lambda key: f"--{key}")
        except ScenarioError as error:
            raise OptionError(str(error)) from None

    def _given(self) -> dict:
        return {key: value for key, value in vars(self).items()
                if value is not None and key != "side_by_side"}

    def settings(self, video: Video) -> Video:
        """The scenario's ``video`` with these overrides."""
        settings = replace(video, **self._given())
        if self.side_by_side and "side-by-side" not in settings.videos:
            settings = replace(settings, videos=(*settings.videos, "side-by-side"))
        return settings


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
    loop among the disturbances, tracked). Videos, those the scenario's ``video.videos`` names
    (``video`` overrides its ``[video]`` table; None skips videos): ``plan.mp4`` (kinematic
    playback of the plan), ``open_loop.mp4`` (the plan's controls in MuJoCo, among the
    disturbances when the tracking stage ran), ``video.mp4`` (the tracked run, else the
    replay) and ``plan_vs_physics.mp4`` (side by side). When no OpenGL context can be created,
    the figures are still written and ``video_error`` says why the videos are not.
    """
    with rundir.lock(directory, create=False) as directory:
        scenario, plan = load_run(directory)
        stamp = rundir.plan_stamp(directory)
        sim, tracked = load_derived(directory, scenario, stamp=stamp)
        outcome = RenderOutcome()
        try:
            _render(directory, scenario, plan, sim, tracked, outcome, video=video,
                    progress=progress)
        finally:
            # Every file written is listed, also after an interrupt, so the next plan clears
            # it (rundir.clear_derived) even if its name is not one of FIGURE_FILES/VIDEO_FILES.
            _record_render(directory, outcome, stamp=stamp)
    return outcome


def _record_render(directory: Path, outcome: RenderOutcome, *, stamp: str) -> None:
    earlier = rundir.current_sections(io.read_report(directory), stamp).get("render", {})
    files = sorted({*earlier.get("files", []), *(Path(path).name for path in outcome.files)})
    rundir.write_section(directory, "render", {"files": files,
                                               "video_error": outcome.video_error}, stamp=stamp)


def _render(directory: Path, scenario: Scenario, plan: dict, sim: dict | None,
            tracked: dict | None, outcome: RenderOutcome, *, video: VideoOptions | None,
            progress: bool) -> None:
    from mascot_mj.media import figures, render  # matplotlib and GL only when rendering

    figures.write_run_figures(scenario, plan, sim, tracked, directory=directory,
                              files=outcome.files)
    if video is not None:
        outcome.video_error = render.write_run_videos(
            scenario, plan, sim, tracked, directory=directory,
            settings=video.settings(scenario.video), files=outcome.files, progress=progress)


SUMMARY_COLUMNS = ("scenario", "formation", "converged", "plan EMD", "replay EMD", "tracked EMD",
                   "open-loop EMD", "resolves", "contacts", "plan sep (m)", "replay sep (m)",
                   "tracked sep (m)", "seconds")


def summary_row(name: str, report: dict, seconds: float) -> tuple[str, ...]:
    """One line of the end-of-run table from a run's report.

    ``formation`` is the terminal shape's feasibility status; ``converged`` the plan's; the
    separations (smallest surface gap between agents, negative when they overlap) are the
    plan's at its control steps and the replay's and the tracked run's at every substep.
    """
    plan, sim, tracked = (report.get(key, {}) for key in ("plan", "simulation", "tracking"))

    def number(section: dict, key: str, fmt: str = ".3g") -> str:
        value = section.get(key)
        return "-" if value is None else format(value, fmt)

    converged = plan.get("converged")
    return (name, plan.get("feasibility", {}).get("terminal", {}).get("status", "-"),
            "-" if converged is None else "yes" if converged else "no",
            number(plan, "terminal_shape_emd"), number(sim, "terminal_shape_emd"),
            number(tracked, "terminal_shape_emd"), number(tracked, "open_loop_terminal_shape_emd"),
            number(tracked, "resolves", "d"), number(tracked or sim, "agent_contacts", "d"),
            number(plan, "min_separation", ".3f"), number(sim, "min_separation", ".3f"),
            number(tracked, "min_separation", ".3f"), f"{seconds:.1f}")


def run(scenario: Scenario, out: str | Path, *, video: VideoOptions | None = VideoOptions(),
        progress: bool = True) -> tuple[dict, RenderOutcome]:
    """Every stage into ``out``: optimise, simulate, track, render; returns the report.

    ``out`` stays locked from the first stage to the last, so no other run can write it in
    between.
    """
    with rundir.lock(out) as out:
        optimise(scenario, out, progress=progress)
        replay_plan(out)
        track_plan(out, progress=progress)
        if scenario.safety is not None:
            check_safety(out)
        outcome = render_run(out, video=video, progress=progress)
        return io.read_report(out), outcome


# ---------------------------------------------------------------------------------------------
# Shows: safety checks and export

#: Stages whose MuJoCo states the safety check and the export read, and their files.
PHYSICS_FILES = {"simulation": SIM_FILE, "tracking": TRACK_FILE}
EXPORT_SOURCES = ("physics", "simulation", "tracking", "plan")


#: Highest ``--rate`` accepted, Hz: show controllers take setpoints at tens of Hz, and a finer
#: grid only interpolates the run's own samples further.
MAX_EXPORT_RATE = 1000.0
#: Most rows (samples x agents) an export writes: its text is built in memory.
MAX_EXPORT_ROWS = 10_000_000


def _source_arrays(directory: Path, source: str, runs: dict[str, dict | None]
                   ) -> dict[str, np.ndarray]:
    """The checked arrays of ``source`` among ``runs`` (plan, simulation, tracking)."""
    if source == "physics":
        source = "tracking" if runs["tracking"] is not None else "simulation"
    if runs[source] is None:
        command = "simulate" if source == "simulation" else "track"
        raise MascotError(f"{directory / PHYSICS_FILES[source]} not found; run mascot-mj "
                          f"{command} {directory} first")
    return runs[source]


def check_safety(directory: str | Path, *, baseline_profile: str = "smooth") -> dict:
    """Check the show limits on a run's plan and on every MuJoCo run it holds (replay, tracked)
    and compare the plan with the straight-line baseline; writes the report's ``safety``
    section (see :func:`mascot_mj.show.safety.safety_report`). The directory is checked as
    :func:`render_run` checks it first: a damaged or foreign plan, sim.npz or track.npz is a
    one-line :class:`~mascot_mj.errors.MascotError` naming the file and the stage to re-run."""
    with rundir.lock(directory, create=False) as directory:
        return _check_safety(directory, baseline_profile=baseline_profile)


def _check_safety(directory: Path, *, baseline_profile: str) -> dict:
    scenario, plan = load_run(directory)
    stamp = rundir.plan_stamp(directory)
    # sim.npz and track.npz pass render's checks (stamp, shapes, finiteness) first.
    derived = dict(zip(PHYSICS_FILES, load_derived(directory, scenario, stamp=stamp),
                       strict=True))
    if scenario.safety is None:
        raise MascotError(f"{directory / io.SCENARIO_FILE} has no [safety] table; add one "
                          "(its defaults are Skybrush Studio's) and re-run")
    dt = scenario.horizon.dt
    runs = {"plan": safety.from_states(plan["times"], plan["states"], dt, plan["controls"])}
    for stage, arrays in derived.items():
        if arrays is not None:
            runs[stage] = safety.from_states(arrays["times"], arrays["states"], dt)
    reference = baseline.straight_line_baseline(scenario, profile=baseline_profile)
    report = safety.safety_report(scenario, runs, reference, baseline_profile=baseline_profile)
    rundir.write_section(directory, "safety", report, stamp=stamp)
    return report


def export_run(directory: str | Path, *, format: str = "csv", source: str = "physics",
               rate: float | None = None, out: str | Path | None = None) -> list[Path]:
    """Export a run's trajectories (:mod:`mascot_mj.show.export`), with the attitudes a physics
    run of a vehicle that turns records (:func:`records_orientations`) in the CSV.

    The run directory is checked as :func:`render_run` checks it (plan, sim.npz and track.npz:
    stamps, shapes, finiteness), and ``out`` against the rules of :mod:`mascot_mj.show.export`
    (never a file of the run, never over a file or into a folder an export did not write),
    before anything is written; errors are one line.

    Parameters
    ----------
    format : str
        ``"csv"`` (default file DIR/trajectories.csv) or ``"skybrush-json"`` (default folder
        DIR/skybrush, one file per drone).
    source : str
        ``"physics"`` (the tracked run when the directory holds one, else the open-loop
        replay), ``"simulation"``, ``"tracking"`` or ``"plan"``.
    rate : float, optional
        Resample at this many Hz, in (0, :data:`MAX_EXPORT_RATE`] (cubic Hermite through
        positions and velocities); at most :data:`MAX_EXPORT_ROWS` samples x agents.
    out : str or Path, optional
        The file (csv) or folder (skybrush-json) to write. Inside the run directory what is
        written is recorded in the report's ``export`` section, so a new plan or physics run
        removes it; outside it nothing is recorded.

    Returns
    -------
    list of Path
        The files written (resolved); each is complete (written aside and renamed into place).
    """
    _check_export_options(format=format, source=source, rate=rate)
    with rundir.lock(directory, create=False) as directory:
        scenario, plan = load_run(directory)
        stamp = rundir.plan_stamp(directory)
        sim, tracked = load_derived(directory, scenario, stamp=stamp)
        arrays = _source_arrays(directory, source,
                                {"plan": plan, "simulation": sim, "tracking": tracked})
        report = io.read_report(directory)
        earlier = rundir.current_sections(report, stamp).get("export", {})
        target = export.destination(directory, format=format, out=out, report=report,
                                    recorded=rundir.recorded_paths(directory, earlier))
        rows = export.sample_count(arrays["times"], rate) * scenario.agents.count
        if rate is not None and rows > MAX_EXPORT_ROWS:
            raise OptionError(f"--rate {rate:g} gives {rows} rows (samples x agents), more than "
                              f"{MAX_EXPORT_ROWS}; choose a lower rate")
        times, positions, velocities = export.resample(
            arrays["times"], *io.unpack_states(arrays["states"]), rate)
        # A plan has no attitude; a physics run of a vehicle that turns has.
        orientations = arrays.get("orientations") if records_orientations(scenario) else None
        if orientations is not None:
            orientations = export.resample_orientations(arrays["times"], orientations, rate)
        with signals.deferred():  # the files and the record of them belong together
            written = export.write(target, times, positions, velocities, orientations)
            _record_export(directory, target, written, earlier, stamp=stamp)
    return written.files


def _check_export_options(*, format: str, source: str, rate: float | None) -> None:
    if format not in export.FORMATS:
        raise OptionError(f"--format must be one of {', '.join(export.FORMATS)}, got {format!r}")
    if source not in EXPORT_SOURCES:
        raise OptionError(f"--source must be one of {', '.join(EXPORT_SOURCES)}, got {source!r}")
    if rate is not None and not (isinstance(rate, (int, float)) and math.isfinite(rate)
                                 and 0 < rate <= MAX_EXPORT_RATE):
        raise OptionError(f"--rate must be a number of Hz in (0, {MAX_EXPORT_RATE:g}], got "
                          f"{rate!r}")


def _record_export(directory: Path, target: export.Destination, written: export.Written,
                   earlier: dict, *, stamp: str) -> None:
    """List an export made inside the run directory in the report's ``export`` section, with
    what earlier exports of this plan left there, so that clearing removes exactly those."""
    if target.entry is None:
        return
    files = {entry for entry in rundir.recorded_paths(directory, earlier)
             if (directory / entry).is_file()}
    folders = {entry for entry in rundir.recorded_paths(directory, earlier, "folders")
               if (directory / entry).is_dir()}
    files.update(rundir.run_path(directory, path) for path in written.files)
    folders.update(rundir.run_path(directory, path) for path in written.folders)
    rundir.write_section(directory, "export", {"files": sorted(files - {None}),
                                               "folders": sorted(folders - {None})},
                         stamp=stamp)
