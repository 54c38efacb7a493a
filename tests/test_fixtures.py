"""Behaviour pinned across refactors, against files the code wrote before them.

``tests/fixtures/resolved`` holds every shipped scenario's and sweep case's resolved
``scenario.toml``, and ``tests/fixtures/plans.json`` the SHA-256 of each small shipped scenario's
plan after a few iterations on one thread (``tests/fixtures/regenerate.py`` wrote both). A
change that alters either must regenerate them on purpose and say so in CHANGELOG.md.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import tiered

from mascot_mj.resources import shipped_scenarios, shipped_sweeps
from mascot_mj.scenario import load_scenario
from mascot_mj.sweep.spec import load_sweep

FIXTURES = Path(__file__).resolve().parent / "fixtures"
PLANS = json.loads((FIXTURES / "plans.json").read_text(encoding="utf-8"))


def _regenerate():
    import sys

    sys.path.insert(0, str(FIXTURES))
    import regenerate

    return regenerate


def test_every_shipped_scenario_and_sweep_has_fixtures():
    resolved = FIXTURES / "resolved"
    assert {path.stem for path in resolved.glob("*.toml")} == set(shipped_scenarios())
    assert {path.name for path in (resolved / "sweeps").iterdir()} == set(shipped_sweeps())


@pytest.mark.parametrize("name", sorted(shipped_scenarios()))
def test_a_shipped_scenario_resolves_to_its_fixture(name):
    expected = (FIXTURES / "resolved" / f"{name}.toml").read_text(encoding="utf-8")
    assert _regenerate().resolved_text(load_scenario(name).config) == expected


@pytest.mark.parametrize("name", sorted(shipped_sweeps()))
def test_every_case_of_a_shipped_sweep_resolves_to_its_fixture(name):
    sweep, _ = load_sweep(name)
    folder = FIXTURES / "resolved" / "sweeps" / name
    assert len(sweep.cases) == len(list(folder.glob("*.toml")))
    for case in sweep.cases:
        expected = (folder / f"{case.index:03d}-{case.id}.toml").read_text(encoding="utf-8")
        assert _regenerate().resolved_text(case.config) == expected, case.id


@pytest.mark.parametrize("name", tiered(sorted(PLANS)))
def test_a_shipped_plan_is_bitwise_its_fixture(name):
    assert _regenerate().plan_digest(name) == PLANS[name]
