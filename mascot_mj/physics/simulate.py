"""Run plans in MuJoCo: open-loop replay, a stepping simulator, and the physics report.

Both paths record contacts with :class:`ContactLog`. :func:`replay` takes the state trajectory
from ``mujoco.rollout.rollout`` and then collides each substep's start configuration: the
contacts ``mj_step`` uses are computed from the configuration at the start of the step, so the
second pass sees exactly what the stepping :class:`Simulator` sees (for a vehicle that needs
feedback to follow an acceleration, such as a quadrotor, it steps a :class:`Simulator`
instead). Both also measure separation and obstacle clearance (:class:`SeparationLog`) at every
simulator substep, where contacts are checked, not only at the control steps a plan is sampled
at.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import mujoco
import mujoco.rollout
import numpy as np

from mascot_mj import metrics
from mascot_mj.physics.scene import SceneIndex, compile_scene
from mascot_mj.scenario import Obstacle, Scenario, memory

FULL_PHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS
#: Downward speed (m/s) at the start of a simulator step in which an agent touches the floor
#: above which the contact counts as a crash: the speed of a free fall from 1.3 cm
#: (``sqrt(2 g h)``), so a touch-down any harder than a drop of about half a Crazyflie's
#: radius counts.
CRASH_SPEED = 0.5


def _smaller(current: float | None, new: float | None) -> float | None:
    return new if current is None else current if new is None else min(current, new)


@dataclass
class SeparationLog:
    """Smallest agent separation and obstacle clearance over every instant recorded.

    Attributes
    ----------
    radius : float
        Agent radius, m.
    obstacles : tuple of Obstacle
        Obstacles the clearance is measured to.
    min_separation : float or None
        Smallest centre distance minus two radii, m; None for one agent or before a record.
    obstacle_clearance : float or None
        Smallest agent-surface to obstacle-surface gap, m; None without obstacles.
    """

    radius: float
    obstacles: tuple[Obstacle, ...]
    min_separation: float | None = None
    obstacle_clearance: float | None = None

    def record(self, positions: np.ndarray) -> None:
        """Take positions (T, N, d) at T consecutive instants into account.

        O(N log N) per instant (:func:`~mascot_mj.metrics.min_centre_distance`), so it can run
        at every substep of thousands of agents.
        """
        self.min_separation = _smaller(self.min_separation,
                                       metrics.min_separation(positions, self.radius))
        self.obstacle_clearance = _smaller(
            self.obstacle_clearance,
            metrics.obstacle_clearance(positions, self.obstacles, self.radius))

    def summary(self) -> dict:
        """Report entries ``min_separation`` and ``obstacle_clearance``."""
        return {"min_separation": self.min_separation,
                "obstacle_clearance": self.obstacle_clearance}


@dataclass
class VehicleLog:
    """Per-agent figures of the vehicles over every simulator step recorded.

    Attributes
    ----------
    max_tilt : np.ndarray
        (N,) largest tilt of each agent's body z axis from the world's, rad
        (:func:`~mascot_mj.metrics.tilt_angles`; 0 for a vehicle that never turns, whose
        attitudes are not recorded).
    saturated_substeps : np.ndarray
        (N,) simulator steps whose command put one of the agent's actuators at its bound
        (:meth:`~mascot_mj.physics.agent_models.AgentModel.saturated_agents`).
    substeps : int
        Simulator steps recorded.
    """

    max_tilt: np.ndarray
    saturated_substeps: np.ndarray
    substeps: int = 0

    @classmethod
    def empty(cls, count: int) -> VehicleLog:
        """The log of ``count`` agents before any step."""
        return cls(max_tilt=np.zeros(count), saturated_substeps=np.zeros(count, dtype=np.int64))

    def record_attitudes(self, orientations: np.ndarray) -> None:
        """Take orientations (T, N, 4) at T instants into account."""
        self.max_tilt = np.maximum(self.max_tilt, metrics.tilt_angles(orientations).max(axis=0))

    def record_saturation(self, saturated: np.ndarray, substeps: int = 1) -> None:
        """Count ``substeps`` simulator steps with saturated agents ``saturated`` (N,) bool."""
        self.substeps += substeps
        self.saturated_substeps = self.saturated_substeps + substeps * saturated

    @property
    def saturated_fraction(self) -> np.ndarray:
        """(N,) share of the simulator steps recorded with an actuator at its bound."""
        return self.saturated_substeps / max(self.substeps, 1)


@dataclass
class ContactLog:
    """Contacts, and the closest approaches, seen while simulating.

    Attributes
    ----------
    agent_pairs : dict
        ``(i, j)`` with i < j -> time (s) of the first substep where agents i and j touched.
    obstacle_pairs : dict
        ``(agent, k)`` -> first time agent touched ``scenario.obstacles[k]``.
    ground_agents : dict
        agent -> first time it touched the floor (``arena.ground``).
    impact_speeds : dict
        agent -> largest downward speed (m/s) it had at the start of a step in which it touched
        the floor; only recorded where the simulator passes vertical speeds (3D scenes).
    crash_times : dict
        agent -> first time it touched the floor faster than :data:`CRASH_SPEED`.
    max_penetration : float
        Deepest overlap of any recorded contact, m (MuJoCo's contacts are soft).
    separation : SeparationLog or None
        Smallest separation and clearance at every substep, where the simulator fills it in.
    """

    agent_pairs: dict[tuple[int, int], float] = field(default_factory=dict)
    obstacle_pairs: dict[tuple[int, int], float] = field(default_factory=dict)
    ground_agents: dict[int, float] = field(default_factory=dict)
    impact_speeds: dict[int, float] = field(default_factory=dict)
    crash_times: dict[int, float] = field(default_factory=dict)
    max_penetration: float = 0.0
    separation: SeparationLog | None = None

    def record(self, index: SceneIndex, data: mujoco.MjData, when: float,
               vertical_speeds: np.ndarray | None = None) -> None:
        """Add the contacts in ``data.contact`` (from the step that started at ``when``);
        ``vertical_speeds`` (N,), m/s, upward positive, are the agents' at that start, which
        a floor contact's impact speed is read from (None: not recorded)."""
        if data.ncon == 0:
            return
        when = float(when)
        geoms = data.contact.geom
        agents = index.geom_agent[geoms]
        obstacles = index.geom_obstacle[geoms]
        both = (agents >= 0).all(axis=1)
        for i, j in np.sort(agents[both], axis=1):
            self.agent_pairs.setdefault((int(i), int(j)), when)
        # An agent against an obstacle: one column is an agent, the other an obstacle.
        against = ((agents >= 0) & (obstacles[:, ::-1] >= 0)).any(axis=1)
        for agent, obstacle in zip(agents[against].max(axis=1), obstacles[against].max(axis=1),
                                   strict=True):
            self.obstacle_pairs.setdefault((int(agent), int(obstacle)), when)
        on_floor = ((agents >= 0) & (geoms[:, ::-1] == index.floor)).any(axis=1)
        for agent in agents[on_floor].max(axis=1):
            self.ground_agents.setdefault(int(agent), when)
            if vertical_speeds is not None:
                self._impact(int(agent), float(-vertical_speeds[agent]), when)
        physical = both | against | on_floor
        if physical.any():
            self.max_penetration = max(self.max_penetration,
                                       float(-data.contact.dist[physical].min()))

    def _impact(self, agent: int, downward: float, when: float) -> None:
        self.impact_speeds[agent] = max(self.impact_speeds.get(agent, 0.0), downward)
        if downward > CRASH_SPEED:
            self.crash_times.setdefault(agent, when)

    @property
    def first_time(self) -> float | None:
        """Time of the first contact of any kind, s; None without contacts."""
        times = [*self.agent_pairs.values(), *self.obstacle_pairs.values(),
                 *self.ground_agents.values()]
        return min(times) if times else None

    def summary(self) -> dict:
        """Report entries: counts and sorted lists of the distinct pairs, first time, depth and,
        with a separation log, ``min_separation`` and ``obstacle_clearance`` over every substep
        (a report spreads this after the control-step figures, so these replace them)."""
        return {
            "agent_contacts": len(self.agent_pairs),
            "agent_contact_pairs": [list(pair) for pair in sorted(self.agent_pairs)],
            "obstacle_contacts": len(self.obstacle_pairs),
            "obstacle_contact_pairs": [list(pair) for pair in sorted(self.obstacle_pairs)],
            "ground_contacts": len(self.ground_agents),
            "ground_contact_agents": sorted(self.ground_agents),
            "first_contact_time": self.first_time,
            "max_penetration": self.max_penetration,
            **(self.separation.summary() if self.separation is not None else {}),
        }


def check_array(name: str, array, shape: tuple[int | None, ...]) -> np.ndarray:
    """``array`` as floats, checked against ``shape`` (None: any positive length)."""
    array = np.asarray(array, dtype=float)
    if array.ndim != len(shape) or any(n == 0 if want is None else n != want
                                       for n, want in zip(array.shape, shape, strict=True)):
        wanted = ", ".join("S" if want is None else str(want) for want in shape)
        raise ValueError(f"{name} must have shape ({wanted}), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite")
    return array


def mujoco_warnings(data: mujoco.MjData) -> dict[str, int]:
    """MuJoCo's warning counters that are non-zero, by name (e.g. ``mjWARN_CONTACTFULL``)."""
    return {mujoco.mjtWarning(i).name: int(data.warning[i].number)
            for i in range(mujoco.mjtWarning.mjNWARNING.value) if data.warning[i].number}


class Simulator:
    """Step a scene one control step at a time, for closed-loop control and disturbances.

    Parameters
    ----------
    scenario : Scenario
        The problem (agents, horizon).
    model : mujoco.MjModel, optional
        The scene; default :func:`~mascot_mj.physics.scene.compile_scene` of ``scenario``. Pass
        ``compile_scene(scenario, mass_scale=...)`` for a mass mismatch.

    Notes
    -----
    Starts at the scenario's start positions, at rest. ``contacts`` (with the separation and
    obstacle clearance measured after every simulator substep, to every obstacle of the
    scenario, and, in 3D, each floor contact's impact speed), ``saturated_steps`` and
    ``vehicle`` (:class:`VehicleLog`: tilt and per-agent saturation at every substep)
    accumulate until :meth:`reset`.
    """

    def __init__(self, scenario: Scenario, *, model: mujoco.MjModel | None = None):
        self.scenario = scenario
        self.model = compile_scene(scenario) if model is None else model
        self.index = SceneIndex.from_model(self.model, scenario)
        self.data = mujoco.MjData(self.model)
        self.contacts = ContactLog()
        self.saturated_steps = 0
        self.vehicle = VehicleLog.empty(scenario.agents.count)
        self.reset()

    @property
    def shape(self) -> tuple[int, int]:
        """Shape (N, d) of positions, velocities, controls and forces."""
        return self.scenario.agents.count, self.scenario.dimension

    @property
    def positions(self) -> np.ndarray:
        """Current positions (N, d), world coordinates."""
        return self.index.agents.positions(self.data.qpos)

    @property
    def velocities(self) -> np.ndarray:
        """Current velocities (N, d)."""
        return self.index.agents.velocities(self.data.qvel)

    @property
    def orientations(self) -> np.ndarray:
        """Current orientation quaternions (N, 4), w x y z, body to world."""
        return self.index.agents.orientations(self.data.qpos)

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return float(self.data.time)

    @property
    def warnings(self) -> dict[str, int]:
        """MuJoCo's non-zero warning counters since the last reset."""
        return mujoco_warnings(self.data)

    def reset(self, *, positions: np.ndarray | None = None,
              velocities: np.ndarray | None = None) -> None:
        """Go back to time 0; clear the contact, separation and vehicle logs, the saturation
        count and the warnings.

        Parameters
        ----------
        positions, velocities : np.ndarray, optional
            New state (N, d); default the scenario's start, at rest.
        """
        mujoco.mj_resetData(self.model, self.data)
        start = self.scenario.agents.start if positions is None else positions
        self.index.agents.set_state(
            self.data, check_array("positions", start, self.shape),
            None if velocities is None else check_array("velocities", velocities, self.shape))
        self.contacts = ContactLog(separation=SeparationLog(self.scenario.agents.radius,
                                                            self.scenario.obstacles))
        self.contacts.separation.record(self.positions[None])
        self.saturated_steps = 0
        self.vehicle = VehicleLog.empty(self.scenario.agents.count)
        if self.index.agents.turns:
            self.vehicle.record_attitudes(self.orientations[None])

    def step(self, controls: np.ndarray, *, forces: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Advance one control step (``horizon.substeps`` simulator steps).

        Parameters
        ----------
        controls : np.ndarray
            Accelerations (N, d), m/s^2, held over the step; the agent model turns them into
            actuator controls before every substep, which MuJoCo clips to their ctrlrange.
        forces : np.ndarray, optional
            External forces (N, d), N, on each agent, held over the step (pushes, wind).

        Returns
        -------
        positions, velocities : np.ndarray
            The state (N, d) at the end of the step, new arrays.
        """
        controls = check_array("controls", controls, self.shape)
        agents = self.index.agents
        agents.push(self.data, None if forces is None else check_array("forces", forces,
                                                                         self.shape))
        substeps = self.scenario.horizon.substeps
        substep_positions = np.empty((substeps, *self.shape))
        substep_orientations = np.empty((substeps, self.shape[0], 4))
        saturated = False
        for substep in range(substeps):
            # Before every substep: a vehicle's inner loop (a quadrotor's attitude control)
            # runs at the simulator's rate; a point mass gets the same ctrl each time.
            agents.command(self.data, controls)
            saturated_agents = agents.saturated_agents(self.model, self.data)
            self.vehicle.record_saturation(saturated_agents)
            saturated |= bool(saturated_agents.any())
            started = self.data.time
            vertical = self._vertical_speeds()
            mujoco.mj_step(self.model, self.data)
            self.contacts.record(self.index, self.data, started, vertical)
            substep_positions[substep] = self.positions
            if agents.turns:
                substep_orientations[substep] = self.orientations
        self.contacts.separation.record(substep_positions)
        if agents.turns:
            self.vehicle.record_attitudes(substep_orientations)
        self.saturated_steps += saturated
        # Copies: an agent model may read its state as views of data.qpos / data.qvel.
        return self.positions.copy(), self.velocities.copy()

    def _vertical_speeds(self) -> np.ndarray | None:
        """The agents' vertical velocities (N,), m/s, in a 3D scene; None in a planar one,
        whose agents have no vertical motion to crash with."""
        return self.velocities[:, 2] if self.shape[1] == 3 else None


@dataclass(frozen=True)
class Replay:
    """An open-loop replay.

    ``positions``, ``velocities`` (S + 1, N, d) and ``orientations`` (S + 1, N, 4; w x y z,
    body to world) at the control instants ``times`` (S + 1,);
    ``saturated_steps`` counts control steps MuJoCo clipped (or that sat on the bound);
    ``vehicle`` holds the per-agent tilt and saturation of every simulator step;
    ``warnings`` holds MuJoCo's non-zero warning counters (after one, rollout freezes the state);
    ``contacts.separation`` holds separation and clearance (to every obstacle of the scenario)
    over all S x substeps + 1 simulator states; ``wall_seconds`` includes compiling the scene
    when no model was given.
    """

    positions: np.ndarray
    velocities: np.ndarray
    orientations: np.ndarray
    times: np.ndarray
    contacts: ContactLog
    saturated_steps: int
    vehicle: VehicleLog
    warnings: dict[str, int]
    wall_seconds: float


def replay(scenario: Scenario, controls: np.ndarray, *, model: mujoco.MjModel | None = None
           ) -> Replay:
    """Replay open-loop accelerations in MuJoCo from the scenario's start, at rest.

    For a vehicle whose :meth:`~mascot_mj.physics.agent_models.AgentModel.open_loop_controls`
    is None (it needs feedback to stay up), "open loop" is its inner loop alone: a
    :class:`Simulator` steps through the accelerations, without feedback on position or
    velocity. Otherwise ``mujoco.rollout`` replays the actuator controls.

    Parameters
    ----------
    scenario : Scenario
        The problem (start, horizon).
    controls : np.ndarray
        Accelerations (S, N, d), each held over ``horizon.substeps`` simulator steps.
    model : mujoco.MjModel, optional
        The scene; default :func:`~mascot_mj.physics.scene.compile_scene` of ``scenario``.

    Returns
    -------
    Replay
        The states at the control instants, with the contacts, separation and warnings of
        every simulator step.
    """
    started = time.perf_counter()
    simulator = Simulator(scenario, model=model)
    model, data, index = simulator.model, simulator.data, simulator.index
    count, d = simulator.shape
    controls = check_array("controls", controls, (None, count, d))
    substeps = scenario.horizon.substeps

    ctrl = index.agents.open_loop_controls(model, controls)
    if ctrl is None:
        return _stepped_replay(simulator, controls, started)
    rollout_data = mujoco.MjData(model)
    saturated_steps = _record_saturation(simulator, ctrl)
    state = np.empty(mujoco.mj_stateSize(model, FULL_PHYSICS))
    mujoco.mj_getState(model, data, state, FULL_PHYSICS)
    # Control instants only: every substep's state of thousands of agents over a long show
    # would not fit in memory, so the rollout goes in chunks of control steps.
    sampled = [(state[0], data.qvel.copy(), data.qpos.copy())]
    chunk = max(1, memory.REPLAY_CHUNK_BYTES // (8 * substeps * len(state)))
    warnings: dict[str, int] = {}
    for first in range(0, len(ctrl), chunk):
        part = ctrl[first:first + chunk]
        if warnings:  # rollout freezes the state after a warning: so does every later chunk
            sampled.extend([sampled[-1]] * len(part))
            continue
        times, qpos, qvel, state = _rolled_out(model, state, rollout_data,
                                               np.repeat(part, substeps, axis=0))
        _record_substeps(simulator, times, qpos, qvel)
        kept = slice(substeps, None, substeps)  # copies: a view would keep the chunk alive
        sampled.extend(zip(times[kept].copy(), qvel[kept].copy(), qpos[kept].copy(), strict=True))
        warnings = mujoco_warnings(rollout_data)
    times, qvel, qpos = (np.array(column) for column in zip(*sampled, strict=True))
    return Replay(
        positions=index.agents.positions(qpos), velocities=index.agents.velocities(qvel),
        orientations=index.agents.orientations(qpos), times=times,
        contacts=simulator.contacts, saturated_steps=saturated_steps,
        vehicle=simulator.vehicle, warnings=warnings, wall_seconds=time.perf_counter() - started)


def _record_saturation(simulator: Simulator, ctrl: np.ndarray) -> int:
    """Log the saturated agents of actuator controls ``ctrl`` (S, nu), each held over a control
    step's substeps; return the control steps with a saturated agent."""
    model, data, index = simulator.model, simulator.data, simulator.index
    substeps, saturated_steps = simulator.scenario.horizon.substeps, 0
    for step_ctrl in ctrl:
        data.ctrl[:] = step_ctrl
        saturated = index.agents.saturated_agents(model, data)
        simulator.vehicle.record_saturation(saturated, substeps)
        saturated_steps += bool(saturated.any())
    return saturated_steps


def _record_substeps(simulator: Simulator, times: np.ndarray, qpos: np.ndarray,
                     qvel: np.ndarray) -> None:
    """Contacts, separation and attitudes of a rollout's substep states (times (T + 1,),
    ``qpos`` (T + 1, nq), ``qvel`` (T + 1, nv), the chunk's start first and already recorded)."""
    model, data, index = simulator.model, simulator.data, simulator.index
    vertical = (index.agents.velocities(qvel)[..., 2] if simulator.shape[1] == 3
                else [None] * len(qvel))
    for step in range(len(times) - 1):
        data.qpos[:] = qpos[step]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        simulator.contacts.record(index, data, times[step], vertical[step])
    simulator.contacts.separation.record(index.agents.positions(qpos[1:]))
    if index.agents.turns:
        simulator.vehicle.record_attitudes(index.agents.orientations(qpos[1:]))


def _rolled_out(model: mujoco.MjModel, initial: np.ndarray, rollout_data: mujoco.MjData,
                ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``mujoco.rollout`` of ``ctrl`` (T, nu), one row per simulator step, from the full-physics
    state ``initial``: the times (T + 1,), ``qpos`` (T + 1, nq) and ``qvel`` (T + 1, nv), the
    start included, and the last full-physics state. ``rollout_data`` is left with the
    rollout's warnings."""
    states, _ = mujoco.rollout.rollout(model, rollout_data, initial, ctrl[None])
    states = np.concatenate([initial[None], states[0]])
    # Full-physics states concatenate time, qpos, qvel, ... in mjtState bit order.
    qpos_at = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME)
    qvel_at = qpos_at + model.nq
    return (states[:, 0], states[:, qpos_at:qvel_at], states[:, qvel_at:][:, :model.nv],
            states[-1].copy())


def _stepped_replay(simulator: Simulator, controls: np.ndarray, started: float) -> Replay:
    """The open-loop replay of a vehicle that needs feedback to follow an acceleration at all
    (a quadrotor): the simulator steps through the plan's accelerations (S, N, d), which the
    vehicle's inner loop realises, with no feedback on position or velocity."""
    states = [(simulator.positions.copy(), simulator.velocities.copy(),
               simulator.orientations.copy(), simulator.time)]
    for accelerations in controls:
        states.append((*simulator.step(accelerations), simulator.orientations.copy(),
                       simulator.time))
    positions, velocities, orientations, times = (np.array(column)
                                                  for column in zip(*states, strict=True))
    return Replay(positions=positions, velocities=velocities, orientations=orientations,
                  times=times, contacts=simulator.contacts,
                  saturated_steps=simulator.saturated_steps, vehicle=simulator.vehicle,
                  warnings=simulator.warnings, wall_seconds=time.perf_counter() - started)


def simulation_report(scenario: Scenario, plan_positions: np.ndarray, replay: Replay) -> dict:
    """How the physics departed from the plan; every value a plain JSON type.

    Parameters
    ----------
    scenario : Scenario
        The problem (terminal shape and placement, radius, obstacles).
    plan_positions : np.ndarray
        The optimiser's positions (S + 1, N, d).
    replay : Replay
        The MuJoCo replay of the plan's controls.

    Returns
    -------
    dict
        The deviation from the plan (``max_deviation``, ``terminal_deviation``, m); the
        :func:`~mascot_mj.metrics.outcome` figures of the replay, with ``min_separation`` and
        ``obstacle_clearance`` over every simulator substep (hidden obstacles included), and
        the plan's own ``plan_terminal_shape_emd``; the contacts (:meth:`ContactLog.summary`);
        ``saturated_steps``, ``mujoco_warnings`` and ``wall_seconds`` (the replay's, s);
        ``vehicle`` (:func:`vehicle_report`, against the plan). The user guide's Physics page
        describes each key.
    """
    plan_positions = check_array("plan_positions", plan_positions, replay.positions.shape)
    deviation = np.linalg.norm(replay.positions - plan_positions, axis=-1)
    return {
        "max_deviation": float(deviation.max()),
        "terminal_deviation": float(deviation[-1].max()),
        **metrics.outcome(scenario, replay.positions),
        "plan_terminal_shape_emd": metrics.terminal_shape_emd(scenario, plan_positions[-1]),
        **replay.contacts.summary(),
        "saturated_steps": replay.saturated_steps,
        "mujoco_warnings": replay.warnings,
        "wall_seconds": replay.wall_seconds,
        "vehicle": vehicle_report(scenario, replay.positions, plan_positions, replay.vehicle,
                                  replay.contacts),
    }


def vehicle_report(scenario: Scenario, positions: np.ndarray, plan_positions: np.ndarray,
                   vehicle: VehicleLog, contacts: ContactLog) -> dict:
    """The ``vehicle`` entry of the simulation and tracking reports: the agent model
    (``model``) and, per agent and for the worst agent, how a run of positions (S + 1, N, d)
    followed ``plan_positions`` (S + 1, N, d), how far the vehicles tilted, how often an
    actuator saturated and whether they crashed (:func:`~mascot_mj.metrics.vehicle_figures`,
    with :data:`CRASH_SPEED`)."""
    count = scenario.agents.count
    impacts = np.zeros(count)
    for agent, speed in contacts.impact_speeds.items():
        impacts[agent] = speed
    return {"model": scenario.agents.model,
            **metrics.vehicle_figures(positions, plan_positions, max_tilt=vehicle.max_tilt,
                                      saturated_fraction=vehicle.saturated_fraction,
                                      impact_speeds=impacts, crash_times=contacts.crash_times,
                                      crash_speed=CRASH_SPEED)}
