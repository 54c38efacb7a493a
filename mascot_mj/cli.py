"""``mascot-mj``: optimise, simulate, track and render MASCOT scenarios from the shell.

Exit status: 0 on success, 2 for a user mistake (one line on stderr naming what to fix),
130 when interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mascot_mj import pipeline
from mascot_mj.errors import MascotError
from mascot_mj.resources import shipped_scenarios
from mascot_mj.schema import schema_rows

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _first_line(text: str) -> str:
    return text.strip().splitlines()[0] if text.strip() else ""


def _cmd_list(_args) -> int:
    for name, path in shipped_scenarios().items():
        scenario = pipeline.load(path)
        print(f"{name:24s} {_first_line(scenario.description)}")
    return 0


def _cmd_schema(_args) -> int:
    for field, kind, unit, default, doc in schema_rows():
        print(f"{field:48s} {kind:7s} {unit:6s} {default:24s} {doc}")
    return 0


def _overrides(args) -> dict:
    pairs = {"optimiser.iterations": args.iterations, "optimiser.method": args.method,
             "optimiser.device": args.device, "seed": args.seed}
    return {key: value for key, value in pairs.items() if value is not None}


def _cmd_optimise(args) -> int:
    scenario = pipeline.load(args.scenario, overrides=_overrides(args))
    solution = pipeline.optimise(scenario, args.out, progress=not args.quiet)
    report = pipeline.io.read_report(Path(args.out))["plan"]
    status = "converged" if solution.converged else "stopped at the iteration cap"
    print(f"{scenario.name}: J = {solution.costs['total']:.6g} after {solution.iterations} "
          f"{solution.method} iterations ({status}, {solution.wall_seconds:.2f} s)")
    for key in ("terminal_shape_emd", "split_fractions", "min_separation", "obstacle_clearance",
                "role_switches", "max_control"):
        print(f"  {key:20s} {report[key]}")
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


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mascot-mj", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("list", help="shipped scenarios, one line each").set_defaults(
        run=_cmd_list)
    commands.add_parser("schema", help="every scenario field with unit and default"
                        ).set_defaults(run=_cmd_schema)
    optimise = commands.add_parser("optimise", help="solve a scenario into a run directory")
    optimise.add_argument("scenario", help="shipped name (mascot-mj list) or path to a .toml")
    optimise.add_argument("--out", required=True, type=Path, help="run directory to write")
    optimise.add_argument("--iterations", type=int, help="override optimiser.iterations")
    optimise.add_argument("--method", choices=("gd", "adam", "lbfgs"),
                          help="override optimiser.method")
    optimise.add_argument("--device", help="override optimiser.device (cpu, cuda, ...)")
    optimise.add_argument("--seed", type=int, help="override seed")
    optimise.add_argument("--quiet", action="store_true", help="no progress bar")
    optimise.set_defaults(run=_cmd_optimise)
    simulate = commands.add_parser("simulate", help="replay a run's plan open-loop in MuJoCo")
    simulate.add_argument("directory", type=Path, help="run directory written by optimise")
    simulate.set_defaults(run=_cmd_simulate)
    model = commands.add_parser("model", help="write a scenario's MuJoCo scene as MJCF")
    model.add_argument("scenario", help="shipped name or path to a .toml")
    model.add_argument("--out", required=True, type=Path, help="scene.xml to write")
    model.set_defaults(run=_cmd_model)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.run(args)
    except MascotError as error:
        print(f"mascot-mj: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        print("mascot-mj: interrupted; files already written are complete, none is partial",
              file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
