"""``mascot-mj``: optimise, simulate, track and render MASCOT scenarios from the shell.

Exit status: 0 on success, 1 when ``check`` finds a failed limit, 2 for a user mistake (one
line on stderr naming what to fix), 3 when every output but the videos was written because no
OpenGL context could be created, 130 when interrupted by SIGINT (Ctrl-C) or SIGTERM.
``mascot-mj sweep`` exits 1 when a case failed with ``--strict``, or when every case it ran
failed.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import NoReturn

from mascot_mj import signals
from mascot_mj.errors import MascotError
from mascot_mj.resources import shipped_scenarios

EXIT_LIMIT = 1
EXIT_USAGE = 2
EXIT_NO_VIDEO = 3
EXIT_INTERRUPTED = 130


def _first_line(text: str) -> str:
    return text.strip().splitlines()[0] if text.strip() else ""


def _cmd_list(_args) -> int:
    for name, path in shipped_scenarios().items():
        scenario = pipeline.load(path)
        print(f"{name:24s} {_first_line(scenario.description)}")
    return 0


def _cmd_schema(args) -> int:
    if args.json:
        import json

        from mascot_mj.scenario.json_schema import json_schema

        print(json.dumps(json_schema(), indent=1))
        return 0
    if args.markdown:
        print(schema_markdown(), end="")
        return 0
    for field, kind, unit, default, doc in schema_rows():
        print(f"{field:48s} {kind:7s} {unit:6s} {default:24s} {doc}")
    return 0


def _overrides(args) -> dict:
    pairs = {"optimiser.iterations": args.iterations, "optimiser.method": args.method,
             "optimiser.device": args.device, "seed": args.seed}
    return {key: value for key, value in pairs.items() if value is not None}


#: Lists longer than this are summarised in printed summaries (report.json keeps them whole).
SHOWN_ITEMS = 6


def _compact(value) -> str:
    """A report value for a one-line summary: numbers to 4 significant digits, a long list as
    its first items, its length and its range."""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        shown = ", ".join(_compact(item) for item in value[:SHOWN_ITEMS])
        if len(value) <= SHOWN_ITEMS:
            return f"[{shown}]"
        numbers = [item for item in value if isinstance(item, (int, float))]
        extent = f", min {min(numbers):.4g}, max {max(numbers):.4g}" if numbers else ""
        return f"[{shown}, ...] ({len(value)} values{extent})"
    return str(value)


#: Feasibility warnings printed at most; the rest are counted (report.json has them all).
MAX_FEASIBILITY_WARNINGS = 10


def _warn_feasibility(plan_report: dict) -> None:
    """One warning line per formation whose agents must overlap at their targets or that they
    cannot reach, at most :data:`MAX_FEASIBILITY_WARNINGS` of them."""
    warnings = [check["warning"] for check in plan_report.get("feasibility", {}).values()
                if check.get("warning")]
    for warning in warnings[:MAX_FEASIBILITY_WARNINGS]:
        print(f"mascot-mj: warning: {warning}", file=sys.stderr)
    if len(warnings) > MAX_FEASIBILITY_WARNINGS:
        print(f"mascot-mj: warning: {len(warnings) - MAX_FEASIBILITY_WARNINGS} more formation "
              "warnings in report.json (plan.feasibility)", file=sys.stderr)


def _cmd_optimise(args) -> int:
    scenario = pipeline.load(args.scenario, overrides=_overrides(args))
    solution = pipeline.optimise(scenario, args.out, progress=not args.quiet)
    report = pipeline.io.read_report(Path(args.out))["plan"]
    status = "converged" if solution.converged else f"not converged: {solution.stop_reason}"
    print(f"{scenario.name}: J = {solution.costs['total']:.6g} after {solution.iterations} "
          f"{solution.method} iterations ({status}, {solution.wall_seconds:.2f} s)")
    print(f"  {'relative_gradient':20s} {solution.relative_gradient:.3g} (gtol {solution.gtol:g})")
    if solution.constraints is not None:
        constraints = solution.constraints
        print(f"  {'violation':20s} {constraints['violation']:.3g} (tolerance "
              f"{constraints['tolerance']:g}, {constraints['outer_iterations']} outer "
              "iterations)")
    for key in ("terminal_shape_emd", "split_fractions", "min_separation", "obstacle_clearance",
                "role_switches", "max_control"):
        print(f"  {key:20s} {_compact(report[key])}")
    print(f"  {'formation':20s} {report['feasibility']['terminal']['status']}")
    _warn_feasibility(report)
    print(f"  wrote {args.out}/plan.npz, scenario.toml, report.json")
    return 0


def _cmd_simulate(args) -> int:
    report = pipeline.replay_plan(args.directory)
    print(f"open-loop replay in MuJoCo: max deviation {report['max_deviation']:.3g} m, "
          f"terminal shape EMD {report['terminal_shape_emd']:.4g} (plan "
          f"{report['plan_terminal_shape_emd']:.4g}), {report['agent_contacts']} agent pairs and "
          f"{report['obstacle_contacts']} agent-obstacle pairs touched, "
          f"{report['saturated_steps']} saturated steps")
    print(f"  wrote {args.directory}/sim.npz, report.json")
    return 0


def _cmd_model(args) -> int:
    path = pipeline.write_model(pipeline.load(args.scenario), args.out)
    print(f"wrote {path}; view it with: python -m mujoco.viewer --mjcf {path}")
    return 0


def _cmd_track(args) -> int:
    report = pipeline.track_plan(args.directory, mode=args.mode, progress=not args.quiet)
    print(f"tracking ({report['mode']}): {report['resolves']} re-solves taking "
          f"{report['solve_seconds']['total']:.2f} s for {report['simulated_seconds']:.2f} s "
          f"simulated; terminal shape EMD {report['terminal_shape_emd']:.4g} (open loop under "
          f"the same disturbances {report['open_loop_terminal_shape_emd']:.4g}), max deviation "
          f"{report['max_deviation']:.3g} m, {report['agent_contacts']} agent pairs touched")
    print(f"  latency {report['latency']}: worst {report['max_latency_steps']} control steps, "
          f"compute/simulated up to {report['max_resolve_seconds_per_simulated_second']:.2f}, "
          f"{report['dropped_resolves']} dropped; {len(report['discoveries'])} obstacles "
          "discovered")
    print(f"  wrote {args.directory}/track.npz, report.json")
    return 0


def _video_options(args) -> pipeline.VideoOptions | None:
    if args.no_video:
        return None
    return pipeline.VideoOptions(fps=args.fps, width=args.width, height=args.height,
                                 camera=args.camera, trail=args.trail, samples=args.samples,
                                 videos=args.videos, side_by_side=args.side_by_side)


def _report_render(outcome: pipeline.RenderOutcome) -> int:
    for path in outcome.files:
        print(f"  wrote {path}")
    if outcome.video_error:
        print(f"mascot-mj: warning: videos skipped: {outcome.video_error}", file=sys.stderr)
        return EXIT_NO_VIDEO
    return 0


def _cmd_render(args) -> int:
    return _report_render(pipeline.render_run(args.directory, video=_video_options(args),
                                              progress=not args.quiet))


def _print_table(rows: list[tuple[str, ...]]) -> None:
    table = [pipeline.SUMMARY_COLUMNS, *rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    for row in table:
        print("  ".join(cell.ljust(width) if i == 0 else cell.rjust(width)
                        for i, (cell, width) in enumerate(zip(row, widths, strict=True))))


def _cmd_run(args) -> int:
    names = list(shipped_scenarios()) if args.scenario == "all" else [args.scenario]
    # Every scenario, option and output directory is validated before anything is written.
    scenarios = [pipeline.load(name, overrides=_overrides(args)) for name in names]
    video = _video_options(args)
    outs = [Path(args.out) / scenario.name if args.scenario == "all" else args.out
            for scenario in scenarios]
    for out in (args.out, *outs):
        rundir.check_writable(out)
    rows, status = [], 0
    for scenario, out in zip(scenarios, outs, strict=True):
        started = time.perf_counter()
        report, outcome = pipeline.run(scenario, out, video=video, progress=not args.quiet)
        rows.append(pipeline.summary_row(scenario.name, report, time.perf_counter() - started))
        _warn_feasibility(report.get("plan", {}))
        status = max(status, _report_render(outcome) if outcome.video_error else 0)
        print(f"{scenario.name}: wrote {out}/")
    _print_table(rows)
    return status


def _cmd_check(args) -> int:
    from mascot_mj.show.safety import table

    report = pipeline.check_safety(args.directory)
    rows = table(report)
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)))
    comparison = report["comparison"]
    print(f"plan vs straight-line baseline ({comparison['baseline_profile']}):")
    for key, value in comparison["plan"].items():
        other = comparison["baseline"].get(key)
        print(f"  {key:14s} plan {value:.4g}   baseline {other:.4g}")
    print("all limits pass" if report["pass"] else
          "limits FAIL: " + ", ".join(report["failures"]))
    return 0 if report["pass"] else EXIT_LIMIT


def _cmd_export(args) -> int:
    paths = pipeline.export_run(args.directory, format=args.format, source=args.source,
                                rate=args.rate, out=args.out)
    where = paths[0] if len(paths) == 1 else f"{len(paths)} files in {paths[0].parent}"
    print(f"wrote {where}")
    return 0


def _add_show_commands(commands) -> None:
    check = commands.add_parser("check", help="show safety limits on a run's plan and MuJoCo "
                                "runs (exit 1 when a limit fails)")
    check.add_argument("directory", type=Path, help="run directory")
    check.set_defaults(run=_cmd_check)
    export = commands.add_parser("export", help="trajectories as CSV or Skybrush JSON")
    export.add_argument("directory", type=Path, help="run directory")
    from mascot_mj.show.export import FORMATS

    export.add_argument("--format", choices=FORMATS, default=FORMATS[0])
    export.add_argument("--source", choices=pipeline.EXPORT_SOURCES, default="physics",
                        help="physics (tracked run, else the replay; default), simulation, "
                        "tracking or plan")
    export.add_argument("--rate", type=float, help="resample at this many Hz, at most "
                        f"{pipeline.MAX_EXPORT_RATE:g}")
    # A string, not a Path: Path("") is ".", and an empty --out must be refused, not read as
    # the current directory.
    export.add_argument("--out", help="file (csv) or folder (skybrush-json): new, or an earlier "
                        "export (never a run file or a folder holding other files); default "
                        "DIR/trajectories.csv or DIR/skybrush")
    export.set_defaults(run=_cmd_export)


def _cmd_sweep(args) -> int:
    from mascot_mj.sweep import executors, run, spec  # dask and the sweep machinery on demand

    sweep, warnings = spec.load_sweep(args.sweep)
    run.check_folder(args.out)  # before a cluster is started or reached, or the folder made
    executors.check_timeout(args.scheduler_timeout)
    for warning in warnings:
        print(f"mascot-mj: warning: {warning}", file=sys.stderr)
    with run.locked(args.out), executors.make_executor(
            args.executor, workers=args.workers, scheduler=args.scheduler,
            timeout=args.scheduler_timeout) as executor:
        print(f"{len(sweep.cases)} cases of {sweep.scenario} on {executor.description}",
              file=sys.stderr)
        outcome = run.run_sweep(sweep, args.out, executor=executor, force=args.force,
                                progress=not args.quiet)
    print(f"sweep: {len(outcome.ok)} computed, {len(outcome.skipped)} already complete, "
          f"{len(outcome.failed)} failed; wrote {args.out}/{run.RESULTS_FILE} and "
          f"{run.SUMMARY_FILE}")
    for case_id in outcome.failed:
        print(f"  failed: {case_id} (traceback in {args.out}/{run.ERRORS}/{case_id}.txt)")
    return run.exit_status(outcome, strict=args.strict)


def _add_sweep_parser(commands) -> None:
    from mascot_mj.sweep.executors import (  # light: no dask, no torch
        EXECUTORS,
        MAX_SCHEDULER_TIMEOUT,
    )

    sweep = commands.add_parser("sweep", help="run a scenario over a grid of fields and seeds, "
                                "locally or on a Dask cluster")
    sweep.add_argument("sweep", type=Path, help="sweep file (.toml; see the sweeps guide)")
    # A string, not a Path: Path("") is ".", and an empty --out must be refused.
    sweep.add_argument("--out", required=True, help="sweep folder to write: new, or one "
                       "mascot-mj sweep wrote (never a run directory)")
    sweep.add_argument("--executor", choices=EXECUTORS.names(), default="local",
                       help="; ".join(f"{name}: {cls.help}" for name, cls in EXECUTORS.items())
                       + " (default local)")
    sweep.add_argument("--workers", type=int, help="worker processes (default: number of cores)")
    sweep.add_argument("--scheduler", help="address of a running Dask scheduler, "
                       "tcp://HOST:PORT (implies the dask executor)")
    sweep.add_argument("--scheduler-timeout", type=float, default=10.0,
                       help="seconds to wait for --scheduler to answer (10; at most "
                       f"{MAX_SCHEDULER_TIMEOUT:g})")
    sweep.add_argument("--force", action="store_true", help="recompute complete cases too")
    sweep.add_argument("--strict", action="store_true",
                       help="exit 1 if any case failed (default: only if all did)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar or lines")
    sweep.set_defaults(run=_cmd_sweep)


def _add_solve_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--iterations", type=int, help="override optimiser.iterations")
    parser.add_argument("--method", choices=SCHEMA["optimiser"]["method"].choices,
                        help="override optimiser.method")
    parser.add_argument("--device", help="override optimiser.device (cpu, cuda, ...)")
    parser.add_argument("--seed", type=int, help="override seed")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _video_list(text: str) -> tuple[str, ...]:
    return tuple(item.strip() for item in text.split(",") if item.strip())


def _add_video_options(parser: argparse.ArgumentParser) -> None:
    video = SCHEMA["video"]
    parser.add_argument("--no-video", action="store_true", help="figures only")
    for name, kind in (("fps", float), ("width", int), ("height", int), ("trail", float),
                       ("samples", int)):
        field = video[name]
        unit = f", {field.unit}" if field.unit else ""
        parser.add_argument(f"--{name}", type=kind, help=f"override video.{name}: {field.doc}"
                            f"{unit} (scenario's value; default {field.default:g})")
    parser.add_argument("--camera", choices=CAMERAS, help="override video.camera (scenario's "
                        f"value; default {video['camera'].default})")
    parser.add_argument("--videos", type=_video_list, help="override video.videos: a comma-"
                        f"separated list of {', '.join(VIDEO_KINDS)} (scenario's value; default "
                        f"{','.join(video['videos'].default)})")
    parser.add_argument("--side-by-side", action="store_true",
                        help="also plan_vs_physics.mp4: the plan and the physics side by side")


def _import_stages() -> None:
    """Import the stages, and what the parser reads from the schema, into this module.

    Not at this module's import: :func:`main` installs its signal handlers first, since torch
    alone takes seconds to import and an interruption meanwhile must end like any other (one
    line, exit 130), not in Python's default traceback or silent death.
    """
    global pipeline, rundir, CAMERAS, SCHEMA, VIDEO_KINDS, schema_markdown, schema_rows
    from mascot_mj import pipeline, rundir
    from mascot_mj.scenario.schema import (
        CAMERAS,
        SCHEMA,
        VIDEO_KINDS,
        schema_markdown,
        schema_rows,
    )


def _parser() -> argparse.ArgumentParser:
    _import_stages()
    parser = argparse.ArgumentParser(prog="mascot-mj", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("list", help="shipped scenarios, one line each").set_defaults(
        run=_cmd_list)
    schema = commands.add_parser("schema", help="every scenario field with unit and default")
    form = schema.add_mutually_exclusive_group()
    form.add_argument("--markdown", action="store_true",
                      help="as a Markdown table (the scenario reference page)")
    form.add_argument("--json", action="store_true", help="as a JSON Schema, for editors")
    schema.set_defaults(run=_cmd_schema)
    optimise = commands.add_parser("optimise", help="solve a scenario into a run directory")
    optimise.add_argument("scenario", help="shipped name (mascot-mj list) or path to a .toml")
    optimise.add_argument("--out", required=True, help="run directory to write")
    _add_solve_options(optimise)
    optimise.set_defaults(run=_cmd_optimise)
    simulate = commands.add_parser("simulate", help="replay a run's plan open-loop in MuJoCo")
    simulate.add_argument("directory", type=Path, help="run directory written by optimise")
    simulate.set_defaults(run=_cmd_simulate)
    model = commands.add_parser("model", help="write a scenario's MuJoCo scene as MJCF")
    model.add_argument("scenario", help="shipped name or path to a .toml")
    model.add_argument("--out", required=True, help="scene.xml to write")
    model.set_defaults(run=_cmd_model)
    track = commands.add_parser("track", help="follow a run's plan in MuJoCo, re-solving when "
                                "the simulation diverges")
    track.add_argument("directory", type=Path, help="run directory written by optimise")
    track.add_argument("--mode", choices=SCHEMA["tracking"]["mode"].choices,
                       help="override tracking.mode")
    track.add_argument("--quiet", action="store_true", help="no progress bar")
    track.set_defaults(run=_cmd_track)
    render = commands.add_parser("render", help="figures and videos of a run directory")
    render.add_argument("directory", type=Path, help="run directory")
    render.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_video_options(render)
    render.set_defaults(run=_cmd_render)
    run = commands.add_parser("run", help="optimise, simulate, track and render a scenario")
    run.add_argument("scenario", help="shipped name, path to a .toml, or all (every shipped "
                     "scenario into OUT/NAME)")
    run.add_argument("--out", required=True, help="run directory to write")
    _add_solve_options(run)
    _add_video_options(run)
    run.set_defaults(run=_cmd_run)
    _add_show_commands(commands)
    _add_sweep_parser(commands)
    return parser


def _interrupted(error: BaseException | None) -> int:
    signum = signals.received()
    by = f" by {signal.Signals(signum).name}" if signum else ""
    # A KeyboardInterrupt raised again by a stage says what it kept (the best plan so far).
    kept = f"{error}; " if isinstance(error, KeyboardInterrupt) and str(error) else ""
    print(f"mascot-mj: interrupted{by}; {kept}files already written are complete, none is "
          "partial", file=sys.stderr)
    return EXIT_INTERRUPTED


def _command(argv: list[str] | None) -> int:
    """Parse ``argv`` and run its command; a user mistake or an interruption ends in one line."""
    try:
        args = _parser().parse_args(argv)
        return args.run(args)
    except MascotError as error:
        if signals.received():
            return _interrupted(error)
        print(f"mascot-mj: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as error:
        return _interrupted(error)
    except Exception as error:
        # The same Ctrl-C reaches child processes (the video encoder), whose death then
        # surfaces here as their caller's error (RuntimeError, BrokenPipeError) instead.
        if signals.received():
            return _interrupted(error)
        if isinstance(error, BrokenPipeError):
            return 0
        raise


def main(argv: list[str] | None = None) -> int:
    """The ``mascot-mj`` command; returns the exit status (see :func:`program`)."""
    # The handlers go in before anything heavy is imported (see _import_stages). SIGTERM stops
    # a command as Ctrl-C does.
    try:
        with signals.handled():
            status = _command(argv)
    except KeyboardInterrupt as error:  # came after the command's own handling
        status = _interrupted(error)
    if signals.received() and status != EXIT_INTERRUPTED:
        # The signal came, but its KeyboardInterrupt never reached _command: library code
        # caught it, or it came as the handlers were being restored.
        status = _interrupted(None)
    if status == EXIT_INTERRUPTED:
        _forget_unhandled_interrupt()
    return status


def program() -> NoReturn:
    """``mascot-mj`` as a program (``python -m mascot_mj``): :func:`main` on the command line,
    then exit with its status.

    Once the command has ended, SIGINT and SIGTERM are ignored: its status is decided and its
    files written, and while the interpreter shuts down (joining threads, freeing torch)
    Python's default handling would print a traceback or end the process by the signal,
    silently.
    """
    status = main()
    for signum in signals.TERMINATING:
        signal.signal(signum, signal.SIG_IGN)
    sys.exit(status)


def _forget_unhandled_interrupt() -> None:
    """Keep the exit status 130 that :func:`main` decides on for an interrupt.

    A KeyboardInterrupt that leaves code which C code ran through ``PyRun_String`` (as some
    extensions do while they are imported) marks it unhandled, even once this program has
    handled it, and CPython then ends the process by SIGINT at exit (status -2) instead of
    130. Each ``PyRun_String`` call clears that mark as it starts: an empty one clears it.
    """
    import ctypes  # only here: nothing else needs it

    if hasattr(ctypes, "pythonapi"):
        ctypes.pythonapi.PyRun_SimpleString(b"")


if __name__ == "__main__":
    program()
