"""Shared fixtures: small scenarios built from dictionaries."""

from __future__ import annotations

import copy

import pytest

from mascot_mj.scenario import resolve

#: Agents of the paper-scale shipped scenarios, which unit tests solve to convergence; the
#: larger ones (100-agent shows and gusts, 1000-agent scale tests) are planned by benchmarks.
PAPER_SCALE = 50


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


#: Shipped scenarios whose solve takes more than about a second on 2 cores (stiff penalties,
#: 100 drones): tests over every shipped scenario run them in the slow tier only.
SLOW_SHIPPED = ("flying-v-obstacle", "pincer-congestion", "pincer-hidden-obstacle", "show-100")


def tiered(names: list[str]) -> list:
    """``names`` as pytest parameters, those of :data:`SLOW_SHIPPED` marked slow."""
    return [pytest.param(name, marks=pytest.mark.slow) if name in SLOW_SHIPPED else name
            for name in names]


def small_shipped_scenarios(most_agents: int = 100) -> list[str]:
    """Shipped scenarios of at most ``most_agents`` agents (the 1000-agent ones are timed by
    ``benchmarks/bench_scale.py``, not solved in tests)."""
    from mascot_mj.resources import shipped_scenarios
    from mascot_mj.scenario.load import _extended, _read_document

    def agents(path) -> int:
        # The file's own count, read without resolving it: building the formations of the
        # largest shows takes seconds, and every test module that asks would pay it.
        return _extended(_read_document(path), base_dir=path.parent)["agents"]["count"]

    return sorted(name for name, path in shipped_scenarios().items()
                  if agents(path) <= most_agents)


def assert_refused(path, field: str, tmp_path, capsys) -> None:
    """``mascot-mj optimise PATH`` exits 2 with one line naming ``field`` and writes nothing."""
    from mascot_mj.cli import main

    out = tmp_path / "out"
    assert main(["optimise", str(path), "--out", str(out), "--quiet"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1
    assert error.startswith(f"mascot-mj: error: {field}:"), error
    assert not out.exists()


@pytest.fixture(scope="module")
def gl():
    """The render module; skip, with the reason, where no OpenGL context can be created."""
    from mascot_mj.media import render

    try:
        render.check_gl()
    except render.RenderUnavailable as error:
        pytest.skip(str(error))
    return render
