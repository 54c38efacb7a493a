"""Stage 1: scenario files to typed problems (schema, loader, shapes, obstacle geometry).

>>> from mascot_mj.scenario import load_scenario
>>> load_scenario("split").agents.count
25
"""

from mascot_mj.scenario.load import (
    Agents,
    Costs,
    Disturbance,
    Horizon,
    Keyframe,
    OptimiserOptions,
    Running,
    Safety,
    Scenario,
    Shape,
    Terminal,
    TrackingOptions,
    TransportOptions,
    Video,
    apply_overrides,
    check_video_fields,
    load_scenario,
    resolve,
)
from mascot_mj.scenario.obstacles import Obstacle

__all__ = ["Agents", "Costs", "Disturbance", "Horizon", "Keyframe", "Obstacle", "OptimiserOptions",
           "Running", "Safety", "Scenario", "Shape", "Terminal", "TrackingOptions",
           "TransportOptions", "Video",
           "apply_overrides", "check_video_fields", "load_scenario", "resolve"]
