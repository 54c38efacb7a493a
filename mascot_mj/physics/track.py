"""Closed-loop tracking: follow a plan in MuJoCo under disturbances, re-solving when it diverges.

At each control step the loop applies the plan's control plus PD feedback on the position and
velocity error, clipped to the actuator range::

    u = clip(u_plan + kp (x_plan - x) + kv (v_plan - v), -max_accel, max_accel)

and the scenario's disturbances (:mod:`mascot_mj.physics.disturbances`) act on the simulation
only. It
re-solves the full MASCOT problem (every cost term) from the simulated state over the remaining
horizon, warm-started from the remaining controls, and continues on the new plan:

- ``divergence``: when some agent is farther than ``tracking.threshold`` from the plan, at least
  ``min_interval`` steps after the previous re-solve;
- ``receding``: every ``every`` control steps, whatever the deviation;
- ``open-loop``: never, and without feedback: the plan's controls as they are, which is the
  disturbed open-loop run a tracked run is compared with.

Both closed-loop modes stop re-solving after ``max_resolves``. The simulation waits for each
re-solve; :func:`tracking_report` states how long they took against the simulated time they
cover, so a reader can tell whether the loop would keep up in real time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from mascot_mj import metrics
from mascot_mj.physics.disturbances import Disturbances
from mascot_mj.physics.simulate import ContactLog, Simulator, check_array
from mascot_mj.plan.costs import Problem
from mascot_mj.plan.optimise import solve
from mascot_mj.scenario import Scenario, TrackingOptions

MODES = ("divergence", "receding", "open-loop")


@dataclass(frozen=True)
class Resolve:
    """One re-solve: at control ``step``, a plan of ``controls`` (S - step, N, d) and
    ``positions``, ``velocities`` (S - step + 1, N, d) from the simulated state."""

    step: int
    controls: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    seconds: float
    iterations: int
    converged: bool


@dataclass(frozen=True)
class TrackResult:
    """A tracked (or open-loop) run.

    Attributes
    ----------
    mode : str
        One of :data:`MODES`.
    positions, velocities : np.ndarray
        Simulated states at the control instants, (S + 1, N, d).
    controls : np.ndarray
        Commanded accelerations (S, N, d), inside the actuator range; the actuators also
        receive the disturbances' noise.
    plan_positions, plan_velocities : np.ndarray
        The plan in force at each control instant, (S + 1, N, d): the original plan, replaced
        from each re-solve's step on.
    deviations : np.ndarray
        Largest distance of an agent from the plan in force at each instant (before any
        re-solve there), (S + 1,), m.
    resolves : tuple of Resolve
        In order of time.
    contacts : ContactLog
    saturated_steps : int
        Control steps where some command sat on the actuator bound.
    warnings : dict
        MuJoCo's non-zero warning counters.
    disturbances : Disturbances
    wall_seconds : float
        The whole run, re-solves included.
    dt : float
        Control step, s.
    """

    mode: str
    positions: np.ndarray
    velocities: np.ndarray
    controls: np.ndarray
    plan_positions: np.ndarray
    plan_velocities: np.ndarray
    deviations: np.ndarray
    resolves: tuple[Resolve, ...]
    contacts: ContactLog
    saturated_steps: int
    warnings: dict[str, int]
    disturbances: Disturbances
    wall_seconds: float
    dt: float

    @property
    def states(self) -> np.ndarray:
        """Positions then velocities, (S + 1, N, 2d): the layout of plan.npz."""
        return np.concatenate([self.positions, self.velocities], axis=-1)

    @property
    def resolve_steps(self) -> np.ndarray:
        """Control step of each re-solve, (K,)."""
        return np.array([r.step for r in self.resolves], dtype=int)

    @property
    def resolve_times(self) -> np.ndarray:
        """Simulated time of each re-solve, (K,), s."""
        return self.resolve_steps * self.dt

    @property
    def resolve_seconds(self) -> np.ndarray:
        """Wall-clock time of each re-solve, (K,), s."""
        return np.array([r.seconds for r in self.resolves], dtype=float)

    @property
    def resolve_iterations(self) -> np.ndarray:
        """Optimiser iterations of each re-solve, (K,)."""
        return np.array([r.iterations for r in self.resolves], dtype=int)

    @property
    def in_force_seconds(self) -> np.ndarray:
        """Simulated time each re-solve's plan was followed, up to the next re-solve, (K,), s."""
        steps = len(self.controls)
        ends = np.append(self.resolve_steps[1:], steps)
        return (ends - self.resolve_steps) * self.dt


def _should_resolve(mode: str, options: TrackingOptions, step: int, deviation: float,
                    resolves: list[Resolve]) -> bool:
    """Whether to re-solve at control ``step``, given the deviation (m) seen there."""
    if mode == "open-loop" or len(resolves) >= options.max_resolves or step == 0:
        return False
    if mode == "receding":
        return step % options.every == 0
    last = resolves[-1].step if resolves else -options.min_interval
    return deviation > options.threshold and step - last >= options.min_interval


def _resolve(scenario: Scenario, step: int, positions: np.ndarray, velocities: np.ndarray,
             warm_start: np.ndarray) -> Resolve:
    """The full MASCOT problem from state (N, d) over the remaining steps, warm-started from
    ``warm_start`` (S - step, N, d); timed from building the problem to the solution."""
    started = time.perf_counter()
    problem = Problem(scenario, positions=positions, velocities=velocities,
                      steps=scenario.horizon.steps - step)
    solution = solve(problem, initial_controls=warm_start,
                     iterations=scenario.tracking.iterations, progress=False)
    if solution.interrupted:
        raise KeyboardInterrupt  # solve keeps Ctrl-C's best iterate; the tracking run stops
    return Resolve(step=step, controls=solution.controls, positions=solution.positions,
                   velocities=solution.velocities, seconds=time.perf_counter() - started,
                   iterations=solution.iterations, converged=solution.converged)


def track(scenario: Scenario, plan_controls: np.ndarray, plan_positions: np.ndarray,
          plan_velocities: np.ndarray, *, mode: str | None = None,
          progress: bool = True) -> TrackResult:
    """Run a plan in MuJoCo under the scenario's disturbances, closing the loop.

    Parameters
    ----------
    scenario : Scenario
        The problem, its ``[tracking]`` options and ``[[disturbances]]``.
    plan_controls : np.ndarray
        The plan's accelerations (S, N, d).
    plan_positions, plan_velocities : np.ndarray
        The plan's states (S + 1, N, d), from the scenario's start at rest.
    mode : str, optional
        ``"divergence"``, ``"receding"`` or ``"open-loop"``; default ``tracking.mode``.
    progress : bool
        Show a tqdm bar over the control steps.

    Returns
    -------
    TrackResult
    """
    mode = scenario.tracking.mode if mode is None else mode
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    started = time.perf_counter()
    options = scenario.tracking
    steps, count, d = scenario.horizon.steps, scenario.agents.count, scenario.dimension
    controls = check_array("plan_controls", plan_controls, (steps, count, d)).copy()
    plan_x = check_array("plan_positions", plan_positions, (steps + 1, count, d)).copy()
    plan_v = check_array("plan_velocities", plan_velocities, (steps + 1, count, d)).copy()
    kp, kv = ((0.0, 0.0) if mode == "open-loop"
              else (options.position_gain, options.velocity_gain))
    bound = scenario.agents.max_accel

    disturbances = Disturbances.of(scenario)
    simulator = Simulator(scenario, model=disturbances.model(scenario))
    positions, velocities = [simulator.positions.copy()], [simulator.velocities.copy()]
    commands = np.empty_like(controls)
    deviations = np.empty(steps + 1)
    resolves: list[Resolve] = []
    bar = tqdm(range(steps), desc=f"track {scenario.name} ({mode})",
               disable=None if progress else True, leave=False)
    for step in bar:
        x, v = positions[-1], velocities[-1]
        deviations[step] = np.linalg.norm(x - plan_x[step], axis=-1).max()
        if _should_resolve(mode, options, step, deviations[step], resolves):
            resolve = _resolve(scenario, step, x, v, controls[step:])
            resolves.append(resolve)
            controls[step:], plan_x[step:], plan_v[step:] = (
                resolve.controls, resolve.positions, resolve.velocities)
            bar.set_postfix(resolves=len(resolves))
        command = controls[step] + kp * (plan_x[step] - x) + kv * (plan_v[step] - v)
        commands[step] = np.clip(command, -bound, bound)
        simulator.step(commands[step] + disturbances.noise[step],
                       forces=disturbances.forces[step])
        positions.append(simulator.positions.copy())
        velocities.append(simulator.velocities.copy())
    bar.close()
    deviations[steps] = np.linalg.norm(positions[-1] - plan_x[steps], axis=-1).max()
    return TrackResult(
        mode=mode, positions=np.array(positions), velocities=np.array(velocities),
        controls=commands, plan_positions=plan_x, plan_velocities=plan_v,
        deviations=deviations, resolves=tuple(resolves), contacts=simulator.contacts,
        saturated_steps=simulator.saturated_steps, warnings=simulator.warnings,
        disturbances=disturbances, wall_seconds=time.perf_counter() - started,
        dt=scenario.horizon.dt)


def tracking_report(scenario: Scenario, result: TrackResult, *,
                    open_loop_terminal_shape_emd: float) -> dict:
    """The ``tracking`` section of report.json; every value a plain JSON type.

    Parameters
    ----------
    scenario : Scenario
        The problem the run tracked.
    result : TrackResult
        The run.
    open_loop_terminal_shape_emd : float
        Terminal EMD of the same plan run open-loop under the same disturbances (m^2), for
        comparison: :func:`~mascot_mj.metrics.terminal_shape_emd` of the final positions of
        ``track(..., mode="open-loop")``.

    Returns
    -------
    dict
        ``mode``; ``resolves`` (count), ``resolve_times`` (s), ``resolve_iterations``,
        ``resolve_converged``; ``max_deviation`` (m, from the plan in force, before re-solving)
        and ``terminal_deviation``; ``terminal_shape_emd`` and ``open_loop_terminal_shape_emd``
        (m^2); ``split_fractions`` (fraction of agents nearest each point of the terminal shape,
        placed as the agents must end) and ``terminal_weights``; ``terminal_mean_error`` (m,
        placement = "mean" only); ``agent_contacts``, ``agent_contact_pairs``,
        ``obstacle_contacts``, ``obstacle_contact_pairs`` (hidden obstacles included),
        ``max_penetration`` (m); ``min_separation`` (m, None for one agent);
        ``obstacle_clearance`` over the run and ``final_obstacle_clearance`` at T (smallest
        surface gap to any obstacle, m, None without obstacles); ``saturated_steps``;
        ``solve_seconds`` (``total`` and ``per_resolve``, wall-clock s);
        ``resolve_horizon_seconds`` (the remaining horizon each re-solve planned over) and
        ``resolve_in_force_seconds`` (simulated time its plan was followed);
        ``max_resolve_seconds_per_simulated_second`` (the largest ratio of a re-solve's wall time
        to its plan's time in force: above 1 a real-time loop could not have had that plan
        ready before the next one was due; 0 without re-solves); ``real_time_ratio`` (total
        solve seconds per simulated second of the horizon); ``max_latency_steps`` (control
        steps of the longest re-solve, which a real-time loop would run on the stale plan);
        ``simulated_seconds``, ``wall_seconds``, ``mujoco_warnings``.
    """
    final = result.positions[-1]
    horizon = scenario.horizon
    seconds = result.resolve_seconds
    in_force = result.in_force_seconds
    return {
        "mode": result.mode,
        "resolves": len(result.resolves),
        "resolve_times": result.resolve_times.tolist(),
        "resolve_iterations": result.resolve_iterations.tolist(),
        "resolve_converged": [r.converged for r in result.resolves],
        "max_deviation": float(result.deviations.max()),
        "terminal_deviation": float(result.deviations[-1]),
        **metrics.outcome(scenario, result.positions),
        "open_loop_terminal_shape_emd": float(open_loop_terminal_shape_emd),
        **result.contacts.summary(),
        "final_obstacle_clearance": metrics.obstacle_clearance(final[None], scenario.obstacles,
                                                               scenario.agents.radius),
        "saturated_steps": result.saturated_steps,
        "solve_seconds": {"total": float(seconds.sum()), "per_resolve": seconds.tolist()},
        "resolve_horizon_seconds": ((horizon.steps - result.resolve_steps)
                                    * horizon.dt).tolist(),
        "resolve_in_force_seconds": in_force.tolist(),
        "max_resolve_seconds_per_simulated_second": float((seconds / in_force).max(initial=0.0)),
        "real_time_ratio": float(seconds.sum() / horizon.duration),
        "max_latency_steps": int(math.ceil(seconds.max(initial=0.0) / horizon.dt)),
        "simulated_seconds": horizon.duration,
        "wall_seconds": result.wall_seconds,
        "mujoco_warnings": result.warnings,
    }


def track_arrays(result: TrackResult) -> dict[str, np.ndarray]:
    """The arrays of track.npz.

    ``states`` (S + 1, N, 2d) simulated, ``controls`` (S, N, d) commanded, ``times`` (S + 1,),
    ``deviations`` (S + 1,), ``plan_states`` (S + 1, N, 2d) the plan in force at each instant,
    ``forces`` (S, N, d) and ``noise`` (S, N, d) the disturbances met; per re-solve k:
    ``resolve_steps``, ``resolve_times``, ``resolve_seconds``, ``resolve_iterations`` (K,), and
    the plan it produced as ``resolve_plan_states`` (K, S + 1, N, 2d) and
    ``resolve_plan_controls`` (K, S, N, d), NaN before its step.
    """
    steps, count, d = result.controls.shape
    plan_states = np.full((len(result.resolves), steps + 1, count, 2 * d), np.nan)
    plan_controls = np.full((len(result.resolves), steps, count, d), np.nan)
    for k, resolve in enumerate(result.resolves):
        plan_states[k, resolve.step:] = np.concatenate([resolve.positions, resolve.velocities],
                                                       axis=-1)
        plan_controls[k, resolve.step:] = resolve.controls
    return {
        "states": result.states,
        "controls": result.controls,
        "times": np.arange(steps + 1) * result.dt,
        "deviations": result.deviations,
        "plan_states": np.concatenate([result.plan_positions, result.plan_velocities], axis=-1),
        "forces": result.disturbances.forces,
        "noise": result.disturbances.noise,
        "resolve_steps": result.resolve_steps,
        "resolve_times": result.resolve_times,
        "resolve_seconds": result.resolve_seconds,
        "resolve_iterations": result.resolve_iterations,
        "resolve_plan_states": plan_states,
        "resolve_plan_controls": plan_controls,
    }
