"""Declarative schema of scenario files: every field with its type, unit, default and meaning.

The loader (:mod:`mascot_mj.scenario`) validates against it, ``mascot-mj schema`` prints it, and
the documentation's scenario reference is generated from it, so the three never disagree.
"""

from __future__ import annotations

import math
from typing import Any

from mascot_mj.scenario.fields import MAX_MAGNITUDE, Field
from mascot_mj.scenario.vehicle_kinds import DEFAULT_VEHICLE, VEHICLES

#: Cameras of the arena (models/arena.xml) a video can be seen from.
CAMERAS = ("top", "perspective")
#: Videos a render stage can write (``video.videos``).
VIDEO_KINDS = ("plan", "open-loop", "physics", "side-by-side")
#: Highest frame rate accepted: beyond it frames only cost time (displays show at most 240).
MAX_FPS = 240.0
#: Lowest frame rate accepted: below one frame a second a video shows no motion, and ffmpeg's
#: MP4 muxer refuses rates far below it (at 1e-6 frames a second the duration overflows).
MIN_FPS = 1.0
#: Smallest frame side accepted, pixels (the caption needs about 10 pixels of height).
MIN_FRAME_PIXELS = 16
#: Most multisamples per pixel MuJoCo's offscreen buffer is asked for.
MAX_SAMPLES = 16


def _learning_rate(table: dict, _dim: int) -> float:
    """gd 1.0, adam 0.05, lbfgs 1.0"""
    return {"gd": 1.0, "adam": 0.05, "lbfgs": 1.0}[table["method"]]


#: Step rules each optimiser method can use; the first is its default.
LINE_SEARCHES = {"lbfgs": ("strong-wolfe",), "gd": ("armijo", "none"), "adam": ("none",)}


def _line_search(table: dict, _dim: int) -> str:
    """lbfgs strong-wolfe, gd armijo, adam none"""
    return LINE_SEARCHES[table["method"]][0]


def _decay(table: dict, _dim: int) -> float:
    """adam 0.998, else 1.0"""
    return 0.998 if table["method"] == "adam" else 1.0


def cost_fields() -> dict[str, Field]:
    """The ``[costs]`` table: each registered cost term's weight, then its options."""
    from mascot_mj.plan.terms import cost_fields as fields  # terms declare theirs from here

    return fields()


def transport_fields() -> dict[str, Field]:
    """The ``[transport]`` table: ``solver``, then the options of each registered solver."""
    # The solvers declare the field that chooses among them, and their options.
    from mascot_mj.plan.transport import SOLVER_FIELD, SOLVERS

    fields = {"solver": SOLVER_FIELD}
    for _, cls in SOLVERS.items():
        fields.update(cls.options)
    return fields


def layout_fields() -> dict[str, dict[str, Field]]:
    """Fields of each registered start layout."""
    from mascot_mj.scenario.layouts import LAYOUTS  # which declares its fields from here

    return {name: layout.fields for name, layout in LAYOUTS.items()}


def shape_fields() -> dict[str, dict[str, Field]]:
    """Fields of each registered shape kind (terminal, running and keyframe targets)."""
    from mascot_mj.scenario.shape_kinds import SHAPES  # which declares its fields from here

    return {name: kind.fields for name, kind in SHAPES.items()}


def obstacle_fields() -> dict[str, dict[str, Field]]:
    """Fields of each registered obstacle kind (besides the common ``modelled``)."""
    from mascot_mj.scenario.obstacles import OBSTACLES  # which declares its fields from here

    return {name: kind.fields for name, kind in OBSTACLES.items()}


OBSTACLE_COMMON = {
    "modelled": Field("bool", True, doc="false: present in MuJoCo only, the optimiser never sees "
                      "it (an unmodelled obstacle)"),
}

DISTURBANCE_COMMON = {
    "agents": Field("indices", None, doc="agents it acts on (0-based); unset means all"),
}


def _threshold(table: dict, _dim: int) -> float:
    """agents.radius"""
    return table["agents.radius"]


def _natural_frequency(table: dict) -> float:
    # A deviation of one threshold may take at most half the actuator bound, and the loop stays
    # well resolved by the control step (omega dt <= 1/4).
    return min(0.25 / table["horizon.dt"],
               math.sqrt(table["agents.max_accel"] / (2.0 * table["threshold"])))


def _position_gain(table: dict, _dim: int) -> float:
    """omega^2, omega = min(1 / (4 dt), sqrt(max_accel / (2 threshold)))"""
    return _natural_frequency(table) ** 2


def _velocity_gain(table: dict, _dim: int) -> float:
    """2 omega (critically damped)"""
    return 2.0 * _natural_frequency(table)


def _sense_obstacles(table: dict, _dim: int) -> bool:
    """true when some obstacle has modelled = false"""
    return table["obstacles.unmodelled"]


#: Skybrush Studio's default horizontal speed (m/s) and acceleration (m/s^2) limits.
SKYBRUSH_SPEED_XY = 10.0
SKYBRUSH_ACCEL = 4.0


def _safety_speed(table: dict, _dim: int) -> float:
    """10 (Skybrush default), or the vehicle's top speed if lower"""
    bound = table["vehicle.speed_bound"]
    return SKYBRUSH_SPEED_XY if bound is None else min(SKYBRUSH_SPEED_XY, bound)


def _safety_accel(table: dict, _dim: int) -> float:
    """4 (Skybrush default), or the vehicle's sustained acceleration if lower"""
    bound = table["vehicle.acceleration_bound"]
    return SKYBRUSH_ACCEL if bound is None else min(SKYBRUSH_ACCEL, bound)


def _max_formation_error(table: dict, _dim: int) -> float:
    """half of safety.min_distance"""
    # An agent further than that from its place is about as near a neighbour's place.
    return table["min_distance"] / 2.0


def _sensing_rays(_table: dict, dim: int) -> int:
    """64 in 2D, 256 in 3D"""
    return 64 if dim == 2 else 256


#: Weights of the terms that pull the agents to their formation, whose largest sets the default
#: weight of discovered obstacles.
FORMATION_WEIGHTS = ("costs.terminal_shape", "costs.terminal_mean", "costs.running_shape")


def _discovered_obstacle_weight(table: dict, _dim: int) -> float:
    """costs.obstacle if > 0, else 10 x the largest of costs.terminal_shape, terminal_mean and
    running_shape (10 when all are 0; at most 1e9)"""
    # The value is written into the run's resolved scenario and must pass the field's own range
    # there: > 0 (a problem with no formation term gets 10 x the default terminal_shape weight,
    # 1) and no larger than any number a scenario may hold.
    formation = max(table[key] for key in FORMATION_WEIGHTS)
    return table["costs.obstacle"] or min(10.0 * (formation or 1.0), MAX_MAGNITUDE)


#: Top-level fields and tables. A dict value is a sub-table.
SCHEMA: dict[str, Any] = {
    "extends": Field("str", None, doc="a shipped scenario's name, or a TOML file (relative to "
                     "this one), whose tables this file's amend: a table is merged field by "
                     "field, a shape or start layout (a table with kind or layout) and a list "
                     "replace the base's whole; name and description are never inherited. The "
                     "resolved scenario holds the merged tables, not this field"),
    "name": Field("str", None, doc="scenario name; unset means the file's stem"),
    "description": Field("str", "", doc="what the scenario demonstrates"),
    "seed": Field("int", 0, doc="seeds random start layouts and disturbances", minimum=0),
    "dimension": Field("int", 2, doc="spatial dimension d", choices=(2, 3)),
    "agents": {
        "count": Field("int", doc="number of agents N", minimum=1),
        "radius": Field("float", 0.05, "m", "radius of each agent's sphere geom",
                        minimum=0, strict_minimum=True),
        "mass": Field("float", 1.0, "kg", minimum=0, strict_minimum=True),
        "max_accel": Field("float", 10.0, "m/s^2", "actuator bound per axis: |u_k| < max_accel "
                           "(MuJoCo ctrlrange)", minimum=0, strict_minimum=True),
        "model": Field("str", DEFAULT_VEHICLE, doc="the vehicle MuJoCo simulates in each "
                       "agent's place and the tracker drives (the optimiser plans a double "
                       "integrator whatever it is)", choices=VEHICLES),
        "start": "start-layout",
    },
    "horizon": {
        "duration": Field("float", unit="s", doc="horizon T", minimum=0, strict_minimum=True),
        "steps": Field("int", doc="control steps S (controls are held over each step)",
                       minimum=1),
        "substeps": Field("int", 1, doc="simulator steps per control step (MuJoCo timestep = "
                          "T / (S * substeps))", minimum=1),
        "integrator": Field("str", "semi-implicit", doc="the optimiser's dynamics: MuJoCo's "
                            "semi-implicit Euler, or the paper's forward Euler",
                            choices=("semi-implicit", "forward-euler")),
    },
    "terminal": {
        "placement": Field("str", "absolute", doc="absolute: agents reach the shape where it "
                           "is; mean: shape is matched mean-centred and only the agents' mean "
                           "must reach mean_target", choices=("absolute", "mean")),
        "mean_target": Field("vector", None, "m", "target of the agents' mean (placement = "
                             "mean); unset means the shape's weighted centroid"),
        "shape": "shape",
    },
    "running": {
        "normalise": Field("str", "none", doc="box: divide mean-centred positions and "
                           "references by their bounding box's largest side",
                           choices=("none", "box")),
        "shape": "optional-shape",
    },
    "costs": "cost-terms",
    "optimiser": {
        "method": Field("str", "lbfgs", doc="lbfgs (strong-Wolfe line search), gd (the paper's "
                        "gradient descent), adam (exponential decay)",
                        choices=("lbfgs", "gd", "adam")),
        "iterations": Field("int", 600, doc="maximum iterations", minimum=1),
        "learning_rate": Field("float", _learning_rate, doc="gd: first trial step (with "
                               "line_search none: every step) on the objective scaled so its "
                               "initial gradient's largest entry is 1; adam: step size; lbfgs: "
                               "unused (its line search picks the steps)",
                               minimum=0, strict_minimum=True),
        "decay": Field("float", _decay, doc="learning rate factor per iteration", minimum=0,
                       strict_minimum=True, maximum=1),
        "ftol": Field("float", 1e-9, doc="stop as stalled (tolerance) when |dJ| <= ftol |J| "
                      "...", minimum=0),
        "xtol": Field("float", 1e-7, doc="... and |du| <= xtol |u| in one iteration (in "
                      "one inner solve at gtol, for a solve in several); converged or not is "
                      "decided by gtol", minimum=0),
        "gtol": Field("float", 1e-6, doc="converged only when max |dJ/dtheta| * max_accel <= "
                      "gtol J at the returned controls (u = max_accel tanh(theta / max_accel))",
                      minimum=0, strict_minimum=True),
        "line_search": Field("str", _line_search, doc="step rule: lbfgs strong-wolfe "
                             "(scipy's L-BFGS-B), gd armijo backtracking (or none: the fixed "
                             "learning_rate of the paper), adam none",
                             choices=("strong-wolfe", "armijo", "none")),
        "history_size": Field("int", 20, doc="L-BFGS memory", minimum=1),
        "inner_iterations": Field("int", 0, doc="iteration cap of each inner solve of a solve "
                                  "in several (constraints, held plans, a preconditioner); 0: "
                                  "none, each ends at its tolerance. Where the iteration cap "
                                  "ends a solve before it converges, it makes room for "
                                  "multiplier updates and fresh plans", minimum=0),
        "preconditioner": Field("str", "none", doc="none, or dynamics: optimise in "
                                "coordinates where the quadratic terms (shapes, velocities, "
                                "holds, effort) have unit curvature through the double "
                                "integrator (for long horizons and shows)",
                                choices=("none", "dynamics")),
        "plans": Field("str", "fresh", doc="fresh: every transport plan solved at every "
                       "evaluation; held: held fixed through each inner solve and solved afresh "
                       "between them (a majorise-minimise step; converged is tested on fresh "
                       "plans)", choices=("fresh", "held")),
        "constraints": Field("str", "penalty", doc="how the safety limits and obstacle "
                             "clearance are held: penalty (the paper's weighted penalties), or "
                             "augmented-lagrangian (constraints, each weight the initial "
                             "penalty parameter: converged also needs every violation within "
                             "constraint_tolerance)", choices=("penalty", "augmented-lagrangian")),
        "constraint_tolerance": Field("float", 1e-3, doc="augmented-lagrangian: largest "
                                      "violation of a constraint (inside its margin) as a "
                                      "fraction of its limit (of obstacle_margin for obstacles) "
                                      "a converged plan may have", minimum=0,
                                      strict_minimum=True),
        "threads": Field("int", 0, doc="torch intra-op threads during a solve; 0: one thread "
                         "below 200 agents (parallel regions on such small tensors save nothing "
                         "and stall behind any other load on the cores), torch's setting above",
                         minimum=0),
        "device": Field("str", "cpu", doc="torch device (cpu, cuda, cuda:1, ...)"),
        "dtype": Field("str", "float64", doc="torch dtype", choices=("float64", "float32")),
        "initial": Field("str", "zeros", doc="initial controls: zeros, or straight-lines (the "
                         "synchronised straight-line baseline through the keyframes, for shows)",
                         choices=("zeros", "straight-lines")),
    },
    "transport": "transport-solvers",
    "tracking": {
        "mode": Field("str", "divergence", doc="divergence: re-solve when the simulation "
                      "drifts from the plan; receding: re-solve every `every` steps; "
                      "open-loop: apply the plan unchanged, no feedback (the comparison run)",
                      choices=("divergence", "receding", "open-loop")),
        "threshold": Field("float", _threshold, "m", "divergence: re-solve when some agent is "
                           "farther than this from the plan", minimum=0, strict_minimum=True),
        "min_interval": Field("int", 10, "steps", "divergence: fewest control steps from a "
                              "re-solve's take-over to the next re-solve", minimum=1),
        "max_resolves": Field("int", 10, doc="most re-solves in one run (0: feedback only)",
                              minimum=0),
        "every": Field("int", 10, "steps", "receding: re-solve every this many control steps",
                       minimum=1),
        "iterations": Field("int", 200, doc="optimiser iteration cap of each re-solve (warm-"
                            "started from the remaining controls)", minimum=1),
        "position_gain": Field("float", _position_gain, "1/s^2", "feedback on position error: "
                               "u = u_plan + kp (x_plan - x) + kv (v_plan - v), clipped to "
                               "max_accel", minimum=0),
        "velocity_gain": Field("float", _velocity_gain, "1/s", "feedback on velocity error kv",
                               minimum=0),
        "latency": Field("float-or-choice", "none", "s", "when a re-solve's plan takes over: "
                         "none: at once, the simulation waits for it; wall: after its measured "
                         "wall-clock time, the plan in force (with feedback) running meanwhile; a "
                         "number: after that many seconds (a modelled, reproducible compute "
                         "time). Delayed re-solves plan from the state predicted for the take-over",
                         choices=("none", "wall"), minimum=0),
        "solve_budget": Field("float", None, "s", "wall-clock budget of each re-solve (the "
                              "iterate reached when it runs out is used); unset means no budget",
                              minimum=0, strict_minimum=True),
        "horizon": Field("float", None, "s", "receding horizon of each re-solve, shorter than "
                         "what remains (terminal costs only on a horizon that reaches T; see "
                         "README); unset means the remaining horizon", minimum=0,
                         strict_minimum=True),
        "sense_obstacles": Field("bool", _sense_obstacles, doc="discover obstacles the plan "
                                 "does not know by MuJoCo ray casts and contacts, and add them to "
                                 "later re-solves"),
        "sensing_range": Field("float", 1.0, "m", "ray length from each agent's centre (0: "
                               "contacts only)", minimum=0),
        "sensing_rays": Field("int", _sensing_rays, doc="rays per agent and control step, spread "
                              "evenly over the circle (2D) or sphere (3D)", minimum=1),
        "discovered_obstacle_weight": Field("float", _discovered_obstacle_weight,
                                            doc="obstacle cost weight of re-solves that know "
                                            "discovered obstacles", minimum=0,
                                            strict_minimum=True),
    },
    "obstacles": "obstacle-list",
    "disturbances": "disturbance-list",
    "arena": {
        "ground": Field("bool", False, doc="3D: a floor at z = 0 that agents collide with in "
                        "MuJoCo, and the altitude term z >= agents.radius in the optimiser"),
    },
    "safety": {
        "min_distance": Field("float", 3.0, "m", "smallest centre distance between two agents "
                              "(Skybrush default)", minimum=0),
        "max_speed_xy": Field("float", _safety_speed, "m/s", "horizontal speed bound (planar "
                              "speed in 2D)", minimum=0, strict_minimum=True),
        "max_speed_z": Field("float", 2.0, "m/s", "vertical speed bound (3D; Skybrush default)",
                             minimum=0, strict_minimum=True),
        "max_accel": Field("float", _safety_accel, "m/s^2", "bound on |acceleration|",
                           minimum=0, strict_minimum=True),
        "min_altitude": Field("float", None, "m", "lowest centre z (3D); unset means no bound",
                              minimum=0),
        "max_altitude": Field("float", None, "m", "highest centre z (3D); unset means no bound",
                              minimum=0, strict_minimum=True),
        "margin": Field("float", 0.1, doc="the optimiser's penalties start this fraction inside "
                        "each limit, so that the plan keeps a reserve", minimum=0, maximum=0.5),
        "max_formation_error": Field("float", _max_formation_error, "m", "largest distance "
                                     "from an agent to its place in a keyframe formation, at "
                                     "the keyframe and over its hold (mascot-mj check)",
                                     minimum=0),
        "allow_dense_formations": Field("bool", False, doc="plan keyframes whose own points "
                                        "are closer than min_distance (or send two agents to "
                                        "one point), and starts whose agents are, which the "
                                        "loader otherwise refuses: the plan then misses them, "
                                        "as max_formation_error shows"),
    },
    "keyframes": "keyframe-list",
    "video": {
        "camera": Field("str", "top", doc="top: top-down; perspective: oblique, framed on the "
                        "start and every formation", choices=CAMERAS),
        "width": Field("int", 640, "px", "frame width: even (H.264), at most the arena's "
                       "offscreen buffer (1920)", minimum=MIN_FRAME_PIXELS),
        "height": Field("int", 480, "px", "frame height: even, at most the offscreen buffer "
                        "(1080)", minimum=MIN_FRAME_PIXELS),
        "fps": Field("float", 30.0, "1/s", "frames per second; a video has round(T fps) + 1 "
                     "frames", minimum=MIN_FPS, maximum=MAX_FPS),
        "trail": Field("float", 0.5, "s", "length of each agent's fading trail (0: none)",
                       minimum=0),
        "samples": Field("int", 4, doc="multisample anti-aliasing samples per pixel "
                         "(MuJoCo's vis.quality.offsamples; 0: none)", minimum=0,
                         maximum=MAX_SAMPLES),
        "videos": Field("choice-list", VIDEO_KINDS[:3], doc="videos a render writes: plan "
                        "(plan.mp4, the plan played back), open-loop (open_loop.mp4, its "
                        "controls in MuJoCo), physics (video.mp4, the tracked run, else the "
                        "replay), side-by-side (plan_vs_physics.mp4); [] for none",
                        choices=VIDEO_KINDS),
    },
}

#: Fields of each ``[[keyframes]]`` entry besides its ``shape`` table. A scenario with only
#: ``[terminal]`` is the one keyframe at ``horizon.duration`` with these defaults.
KEYFRAME_FIELDS: dict[str, Field] = {
    "time": Field("float", unit="s", doc="when the formation is reached (on a control step, "
                  "increasing, <= horizon.duration)", minimum=0, strict_minimum=True),
    "hold": Field("float", 0.0, "s", "how long the formation is then held still (zero velocity "
                  "over the hold)", minimum=0),
    "placement": SCHEMA["terminal"]["placement"],
    "mean_target": SCHEMA["terminal"]["mean_target"],
}

def disturbance_fields() -> dict[str, dict[str, Field]]:
    """Fields of each registered disturbance kind (MuJoCo only; the optimiser never sees
    them)."""
    from mascot_mj.scenario.disturbance_kinds import DISTURBANCES  # which imports Field

    return {name: kind.fields for name, kind in DISTURBANCES.items()}


def tagged_lists() -> dict[str, tuple[dict[str, dict[str, Field]], dict[str, Field]]]:
    """Lists of tagged tables (``[[obstacles]]``): the kinds and the fields every kind
    shares."""
    return {"obstacle-list": (obstacle_fields(), OBSTACLE_COMMON),
            "disturbance-list": (disturbance_fields(), DISTURBANCE_COMMON)}


def schema_rows() -> list[tuple[str, str, str, str, str]]:
    """Rows ``(field, type, unit, default, meaning)`` for documentation."""
    rows: list[tuple[str, str, str, str, str]] = []

    def fields(prefix: str, table: dict[str, Field]) -> None:
        for key, field in table.items():
            doc = field.doc
            if field.choices:
                doc = f"{doc} (one of {', '.join(map(str, field.choices))})".strip()
            rows.append((prefix + key, field.kind, field.unit, field.describe_default(), doc))

    def walk(prefix: str, table: dict[str, Any]) -> None:
        for key, value in table.items():
            if isinstance(value, Field):
                fields(prefix, {key: value})
            elif isinstance(value, dict):
                walk(f"{prefix}{key}.", value)
            elif value == "start-layout":
                rows.append((f"{prefix}{key}.layout", "str", "", "required",
                             "one of " + ", ".join(layout_fields())))
                for layout, sub in layout_fields().items():
                    fields(f"{prefix}{key}.[{layout}] ", sub)
            elif value == "cost-terms":
                fields(f"{prefix}{key}.", cost_fields())
            elif value == "transport-solvers":
                fields(f"{prefix}{key}.", transport_fields())
            elif value in ("shape", "optional-shape"):
                note = "required" if value == "shape" else "unset means the terminal shape"
                rows.append((f"{prefix}{key}.kind", "str", "", note, "one of " +
                             ", ".join(shape_fields())))
                for kind, sub in shape_fields().items():
                    fields(f"{prefix}{key}.[{kind}] ", sub)
            elif value == "keyframe-list":
                fields(f"[[{prefix}{key}]].", KEYFRAME_FIELDS)
                rows.append((f"[[{prefix}{key}]].shape.kind", "str", "", "required",
                             "any shape kind above; the last keyframe is the terminal shape"))
            elif value in tagged_lists():
                kinds, common = tagged_lists()[value]
                rows.append((f"[[{prefix}{key}]].kind", "str", "", "required",
                             "one of " + ", ".join(kinds)))
                fields(f"[[{prefix}{key}]].", common)
                for kind, sub in kinds.items():
                    fields(f"[[{prefix}{key}]].[{kind}] ", sub)
    walk("", SCHEMA)
    return rows



def schema_markdown() -> str:
    """The field reference as a Markdown table (the scenario reference page)."""
    lines = ["| field | type | unit | default | meaning |", "| --- | --- | --- | --- | --- |"]
    for field, kind, unit, default, doc in schema_rows():
        lines.append(f"| `{field}` | {kind} | {unit} | {default.replace('|', '/')} | "
                     f"{doc.replace('|', '/')} |")
    return "\n".join(lines) + "\n"
