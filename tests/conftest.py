"""Shared fixtures: small scenarios built from dictionaries."""

from __future__ import annotations

import copy

import pytest

from mascot_mj.scenario import resolve

#: Largest agents x control steps a unit test plans; larger shipped scenarios (show-500) are
#: planned by benchmarks/bench_show.py.
UNIT_TEST_SIZE = 100_000


def skip_if_too_large(scenario) -> None:
    """Skip a test over shipped scenarios for one too large to plan in a unit test."""
    size = scenario.agents.count * scenario.horizon.steps
    if size > UNIT_TEST_SIZE:
        pytest.skip(f"{scenario.name}: {size} agent-steps, planned by benchmarks/bench_show.py")


BASE = {
    "seed": 0,
    "agents": {"count": 4, "radius": 0.05, "mass": 1.0, "max_accel": 50.0,
               "start": {"layout": "grid", "rows": 2, "cols": 2, "spacing": 0.5}},
    "horizon": {"duration": 1.0, "steps": 10, "substeps": 2},
    "terminal": {"shape": {"kind": "ring", "centre": [1.0, 0.0], "radius": 0.4, "count": 4}},
}


def merged(base: dict, changes: dict) -> dict:
    """Deep-merge ``changes`` into a copy of ``base``; a table with a ``kind`` or ``layout``
    (a shape, a start layout) replaces the old one whole."""
    result = copy.deepcopy(base)
    for key, value in changes.items():
        tagged = isinstance(value, dict) and ("kind" in value or "layout" in value)
        if isinstance(value, dict) and isinstance(result.get(key), dict) and not tagged:
            result[key] = merged(result[key], value)
        else:
            result[key] = value
    return result


@pytest.fixture
def make_scenario():
    """Build a Scenario from the small base problem with deep-merged changes."""
    def build(changes: dict | None = None, name: str = "test"):
        return resolve(merged(BASE, changes or {}), name=name)
    return build
