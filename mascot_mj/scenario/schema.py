"""Declarative schema of scenario files: every field with its type, unit, default and meaning.

The loader (:mod:`mascot_mj.scenario`) validates against it, ``mascot-mj schema`` prints it, and
the README's field reference is generated from it, so the three never disagree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

REQUIRED = object()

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


@dataclass(frozen=True)
class Field:
    """One scalar, vector or matrix field.

    ``kind`` is one of ``"float"``, ``"int"``, ``"str"``, ``"bool"``, ``"vector"`` (length d),
    ``"matrix"`` (rows of length d), ``"list"`` (list of floats of any length), ``"indices"``
    (non-empty list of distinct integers >= 0), ``"float-or-choice"`` (one of ``choices`` or a
    number within the bounds), ``"choice-list"`` (a list of distinct ``choices``, kept as a
    tuple).
    ``default`` may be a value, :data:`REQUIRED`, ``None`` (optional, no value) or a callable
    taking the partly resolved table and the dimension (a derived default). The loader may put
    values of other tables into that table under dotted keys (``"horizon.dt"``), so a default
    can be derived from them.
    """

    kind: str
    default: Any = REQUIRED
    unit: str = ""
    doc: str = ""
    choices: tuple = ()
    minimum: float | None = None
    strict_minimum: bool = False
    maximum: float | None = None

    def describe_default(self) -> str:
        if self.default is REQUIRED:
            return "required"
        if self.default is None:
            return "unset"
        if callable(self.default):  # its docstring, on one line
            return " ".join((getattr(self.default, "__doc__", None) or "derived").split())
        default = list(self.default) if isinstance(self.default, tuple) else self.default
        return repr(default).replace("'", '"')


def _zeros(_table: dict, dim: int) -> list[float]:
    """zeros"""
    return [0.0] * dim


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


#: Fields of each shape kind (terminal and running targets).
SHAPE_KINDS: dict[str, dict[str, Field]] = {
    "points": {
        "points": Field("matrix", doc="reference points, one row of d coordinates each", unit="m"),
        "weights": Field("list", None, doc="mass of each point, summing to 1 (never normalised); "
                         "unset means uniform. Weighted points express splits"),
    },
    "circle-in-circle": {
        "centre": Field("vector", _zeros, "m", "centre of both circles"),
        "inner_radius": Field("float", 0.25, "m", minimum=0, strict_minimum=True),
        "outer_radius": Field("float", 0.6, "m", minimum=0, strict_minimum=True),
        "inner_count": Field("int", 8, doc="points on the inner circle", minimum=1),
        "outer_count": Field("int", 17, doc="points on the outer circle", minimum=1),
    },
    "flying-v": {
        "tip": Field("vector", _zeros, "m", "position of the leading point"),
        "count": Field("int", doc="number of points (odd counts give a symmetric V)", minimum=1),
        "spacing": Field("float", 0.2, "m", "distance between neighbours along an arm",
                         minimum=0, strict_minimum=True),
        "half_angle": Field("float", 35.0, "deg", "angle between each arm and the heading",
                            minimum=0, strict_minimum=True, maximum=90),
        "heading": Field("vector", None, doc="direction of flight; unset means +x"),
    },
    "line": {
        "start": Field("vector", unit="m"),
        "end": Field("vector", unit="m"),
        "count": Field("int", minimum=2),
    },
    "grid": {
        "centre": Field("vector", _zeros, "m"),
        "rows": Field("int", minimum=1, doc="points along y"),
        "cols": Field("int", minimum=1, doc="points along x"),
        "spacing": Field("float", 0.25, "m", minimum=0, strict_minimum=True),
    },
    "ring": {
        "centre": Field("vector", _zeros, "m"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
        "count": Field("int", minimum=1),
    },
    "text": {
        "text": Field("str", doc="the characters to draw (matplotlib TextPath outlines)"),
        "count": Field("int", minimum=1, doc="number of points, evenly spaced inside the glyphs"),
        "height": Field("float", 1.0, "m", "height of the text's bounding box",
                        minimum=0, strict_minimum=True),
        "centre": Field("vector", _zeros, "m", "centre of the text's bounding box"),
        "up": Field("vector", None, doc="direction of the letters' vertical; unset means +y in "
                    "2D, +z in 3D"),
        "normal": Field("vector", None, doc="3D only: direction the text faces (where it reads "
                        "left to right); unset means -y"),
        "weight": Field("str", "bold", doc="font weight (DejaVu Sans)",
                        choices=("normal", "bold")),
    },
    "sphere": {
        "centre": Field("vector", _zeros, "m"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
        "count": Field("int", minimum=1, doc="points on the shell (Fibonacci lattice; 3D only)"),
    },
    "points-file": {
        "points_file": Field("str", doc="CSV of reference points, one row of d comma-separated "
                             "numbers each (an extra column: weights summing to 1), # comments; "
                             "relative to the scenario file. The resolved scenario holds the "
                             "points themselves"),
    },
}

#: Fields of each start layout of the agents.
START_LAYOUTS: dict[str, dict[str, Field]] = {
    "grid": {
        "rows": Field("int", minimum=1, doc="agents along y"),
        "cols": Field("int", minimum=1, doc="agents along x"),
        "spacing": Field("float", 0.25, "m", minimum=0, strict_minimum=True),
        "centre": Field("vector", _zeros, "m", "centre of the grid (in 3D the grid lies at z = "
                        "centre's z)"),
    },
    "points": {"points": Field("matrix", unit="m", doc="one start position per agent")},
    "random": {
        "low": Field("vector", unit="m", doc="lower corner of the box"),
        "high": Field("vector", unit="m", doc="upper corner of the box"),
        "min_distance": Field("float", None, "m", "smallest centre distance between agents; "
                              "unset means 3 radii", minimum=0),
    },
}

#: Fields of each obstacle kind.
OBSTACLE_KINDS: dict[str, dict[str, Field]] = {
    "cylinder": {
        "centre": Field("vector", unit="m", doc="centre (its axis is z; a disc in 2D)"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
    },
    "sphere": {
        "centre": Field("vector", unit="m"),
        "radius": Field("float", unit="m", minimum=0, strict_minimum=True),
    },
    "box": {
        "centre": Field("vector", unit="m"),
        "half_size": Field("vector", unit="m", doc="half extents along each axis (axis-aligned)"),
    },
}
OBSTACLE_COMMON = {
    "modelled": Field("bool", True, doc="false: present in MuJoCo only, the optimiser never sees "
                      "it (an unmodelled obstacle)"),
}

#: Fields of each disturbance kind. Disturbances act in MuJoCo only; the optimiser never sees
#: them.
DISTURBANCE_KINDS: dict[str, dict[str, Field]] = {
    "push": {
        "force": Field("vector", unit="N", doc="force on each pushed agent"),
        "start": Field("float", unit="s", doc="when the push begins (< horizon.duration)",
                       minimum=0),
        "duration": Field("float", unit="s", doc="how long it lasts (the impulse force x "
                          "duration is kept exactly however it falls on the control steps)",
                          minimum=0, strict_minimum=True),
    },
    "wind": {
        "force": Field("vector", unit="N", doc="constant force on each agent over the whole "
                       "horizon"),
    },
    "mass": {
        "factor": Field("float", doc="true mass / nominal mass (1.3: 30 % heavier); the motors "
                        "keep the nominal gear, so the agents fall short of the plan",
                        minimum=0, strict_minimum=True),
    },
    "actuator_noise": {
        "std": Field("float", unit="m/s^2", doc="standard deviation of Gaussian noise added to "
                     "every control component at every control step (drawn from seed)",
                     minimum=0, strict_minimum=True),
    },
}
DISTURBANCE_KINDS["gusts"] = {
    "count": Field("int", doc="number of gusts; each one's start, duration, direction, "
                   "strength and subset of the listed agents are drawn from seed", minimum=1),
    "strength": Field("float", unit="N", doc="largest gust force; each gust's magnitude is "
                      "uniform in [strength / 2, strength], its direction uniform",
                      minimum=0, strict_minimum=True),
    "duration": Field("float", unit="s", doc="longest gust; each lasts uniform in [duration / 2, "
                      "duration] from a uniform start (impulse kept exactly, as push)",
                      minimum=0, strict_minimum=True),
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
    from mascot_mj.scenario.load import MAX_MAGNITUDE  # load imports this module

    formation = max(table[key] for key in FORMATION_WEIGHTS)
    return table["costs.obstacle"] or min(10.0 * (formation or 1.0), MAX_MAGNITUDE)


#: Top-level fields and tables. A dict value is a sub-table.
SCHEMA: dict[str, Any] = {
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
    "costs": {
        "terminal_shape": Field("float", 1.0, doc="weight of sum_ij pi_ij |x_i(T) - z_j|^2",
                                minimum=0),
        "terminal_velocity": Field("float", 1.0, doc="weight of mean_i |v_i(T)|^2 / 2",
                                   minimum=0),
        "terminal_mean": Field("float", 0.0, doc="weight of |mean_i x_i(T) - mean_target|^2 "
                               "(needs placement = mean)", minimum=0),
        "effort": Field("float", 1.0, doc="weight of dt sum_s sum_i |u_i|^2 / 2", minimum=0),
        "running_shape": Field("float", 0.0, doc="weight of dt sum_s EMD of mean-centred "
                               "positions to the running shape", minimum=0),
        "congestion": Field("float", 0.0, doc="weight of dt sum_s sum_{i!=j} "
                            "exp(-|x_i - x_j|^2 / (2 sigma^2))", minimum=0),
        "congestion_sigma": Field("float", 0.15, "m", "Gaussian kernel width sigma",
                                  minimum=0, strict_minimum=True),
        "obstacle": Field("float", 0.0, doc="weight of dt sum_s sum_i,k softplus penalty on the "
                          "surface-to-surface distance", minimum=0),
        "obstacle_margin": Field("float", 0.05, "m", "surface distance below which the obstacle "
                                 "penalty grows quadratically", minimum=0, strict_minimum=True),
        "keyframe_hold": Field("float", 10.0, doc="weight of sum over the states of every "
                               "keyframe hold of mean_i |v_i|^2 / 2", minimum=0),
        "separation": Field("float", 0.0, doc="weight of dt sum_s sum over pairs closer than "
                            "safety.min_distance of the squared shortfall", minimum=0),
        "speed_limit": Field("float", 0.0, doc="weight of dt sum_s sum_i squared excess over "
                             "safety.max_speed_xy and max_speed_z", minimum=0),
        "accel_limit": Field("float", 0.0, doc="weight of dt sum_s sum_i squared excess of |u| "
                             "over safety.max_accel", minimum=0),
        "altitude": Field("float", 1000.0, doc="weight of dt sum_s sum_i squared excursion "
                          "below the floor (z < agents.radius with arena.ground) or outside "
                          "safety.min/max_altitude", minimum=0),
    },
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
        "xtol": Field("float", 1e-7, doc="... and |du| <= xtol |u| in one iteration "
                      "(converged or not is decided by gtol)", minimum=0),
        "gtol": Field("float", 1e-6, doc="converged only when max |dJ/dtheta| * max_accel <= "
                      "gtol J at the returned controls (u = max_accel tanh(theta / max_accel))",
                      minimum=0, strict_minimum=True),
        "line_search": Field("str", _line_search, doc="step rule: lbfgs strong-wolfe "
                             "(scipy's L-BFGS-B), gd armijo backtracking (or none: the fixed "
                             "learning_rate of the paper), adam none",
                             choices=("strong-wolfe", "armijo", "none")),
        "history_size": Field("int", 20, doc="L-BFGS memory", minimum=1),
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
    "transport": {
        "solver": Field("str", "exact", doc="plans of the running shape terms: exact (EMD: "
                        "two reference points in closed form, assignments in one native batch "
                        "by lapx's Jonker-Volgenant solver, other weights by the network simplex "
                        "warm-started from the previous evaluation's duals) or "
                        "sinkhorn (entropic, for thousands of agents; the term becomes "
                        "<pi, C> + reg KL(pi / a b^T), reg = 2 blur^2, and report.json gives its "
                        "gap to the EMD). The terminal shape is always exact",
                        choices=("exact", "sinkhorn")),
        "blur": Field("float", 0.05, "m", "sinkhorn: entropic length scale (GeomLoss blur) in "
                      "the running match's units (box-normalised units with running.normalise "
                      "= box); the bias grows like blur^2", minimum=0, strict_minimum=True),
        "scaling": Field("float", 0.8, doc="sinkhorn: epsilon-scaling ratio, in (0, 1); closer "
                         "to 1 is more accurate and slower", minimum=0, strict_minimum=True,
                         maximum=1),
    },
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
        "max_speed_xy": Field("float", 10.0, "m/s", "horizontal speed bound (planar speed in "
                              "2D; Skybrush default)", minimum=0, strict_minimum=True),
        "max_speed_z": Field("float", 2.0, "m/s", "vertical speed bound (3D; Skybrush default)",
                             minimum=0, strict_minimum=True),
        "max_accel": Field("float", 4.0, "m/s^2", "bound on |acceleration| (Skybrush default)",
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
                                        "one point), which the loader otherwise refuses: the "
                                        "plan then misses them, as max_formation_error shows"),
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

#: Lists of tagged tables (``[[obstacles]]``): the kinds and the fields every kind shares.
TAGGED_LISTS: dict[str, tuple[dict[str, dict[str, Field]], dict[str, Field]]] = {
    "obstacle-list": (OBSTACLE_KINDS, OBSTACLE_COMMON),
    "disturbance-list": (DISTURBANCE_KINDS, DISTURBANCE_COMMON),
}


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
                             "one of " + ", ".join(START_LAYOUTS)))
                for layout, sub in START_LAYOUTS.items():
                    fields(f"{prefix}{key}.[{layout}] ", sub)
            elif value in ("shape", "optional-shape"):
                note = "required" if value == "shape" else "unset means the terminal shape"
                rows.append((f"{prefix}{key}.kind", "str", "", note, "one of " +
                             ", ".join(SHAPE_KINDS)))
                for kind, sub in SHAPE_KINDS.items():
                    fields(f"{prefix}{key}.[{kind}] ", sub)
            elif value == "keyframe-list":
                fields(f"[[{prefix}{key}]].", KEYFRAME_FIELDS)
                rows.append((f"[[{prefix}{key}]].shape.kind", "str", "", "required",
                             "any shape kind above; the last keyframe is the terminal shape"))
            elif value in TAGGED_LISTS:
                kinds, common = TAGGED_LISTS[value]
                rows.append((f"[[{prefix}{key}]].kind", "str", "", "required",
                             "one of " + ", ".join(kinds)))
                fields(f"[[{prefix}{key}]].", common)
                for kind, sub in kinds.items():
                    fields(f"[[{prefix}{key}]].[{kind}] ", sub)
    walk("", SCHEMA)
    return rows



def schema_markdown() -> str:
    """The field reference as a Markdown table (the README embeds it)."""
    lines = ["| field | type | unit | default | meaning |", "| --- | --- | --- | --- | --- |"]
    for field, kind, unit, default, doc in schema_rows():
        lines.append(f"| `{field}` | {kind} | {unit} | {default.replace('|', '/')} | "
                     f"{doc.replace('|', '/')} |")
    return "\n".join(lines) + "\n"
