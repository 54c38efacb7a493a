"""The stages of a run on a directory, as a Python API that the CLI is a thin shell over.

>>> from mascot_mj import pipeline
>>> scenario = pipeline.load("split", overrides={"optimiser.iterations": 5})
>>> solution = pipeline.optimise(scenario, "runs/split", progress=False)  # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mascot_mj import io, metrics, scene, simulate
from mascot_mj.costs import TERMS, Problem
from mascot_mj.errors import MascotError
from mascot_mj.optimise import Solution, solve
from mascot_mj.scenario import Scenario, load_scenario

PLAN_FILE = "plan.npz"
SIM_FILE = "sim.npz"


def load(source: str | Path, *, overrides: dict | None = None) -> Scenario:
    """Load a shipped name or a TOML file, with dotted-key overrides (``"optimiser.method"``)."""
    return load_scenario(source, overrides=overrides)


def states(positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """Stack positions and velocities (T, N, d) into the plan layout (T, N, 2d)."""
    return np.concatenate([positions, velocities], axis=-1)


def plan_report(scenario: Scenario, solution: Solution, problem: Problem,
                assignment: np.ndarray) -> dict:
    """The ``plan`` section of report.json."""
    final = solution.positions[-1]
    report = {
        "terminal_shape_emd": metrics.terminal_shape_emd(problem, final),
        "split_fractions": metrics.split_fractions(final, scenario.terminal.shape),
        "terminal_weights": scenario.terminal.shape.weights.tolist(),
        "min_separation": metrics.min_separation(solution.positions, scenario.agents.radius),
        "obstacle_clearance": metrics.obstacle_clearance(
            solution.positions, scenario.modelled_obstacles, scenario.agents.radius),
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
    if scenario.terminal.placement == "mean":
        report["terminal_mean_error"] = metrics.terminal_mean_error(
            final, scenario.terminal.mean_target)
    return report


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
    io.update_report(out, "plan", plan_report(scenario, solution, problem, assignment))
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

    The scene is the scenario's physical world: agents, every obstacle (unmodelled ones too),
    nominal masses. Disturbances act only in the tracking stage.
    """
    scenario, plan = load_run(directory)
    result = simulate.replay(scenario, plan["controls"])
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
