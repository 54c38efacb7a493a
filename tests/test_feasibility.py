"""Formations the agents cannot take up without overlapping: flagged, or refused up front."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mascot_mj import pipeline
from mascot_mj.cli import main
from mascot_mj.errors import ScenarioError
from mascot_mj.scenario import feasibility

RADIUS = 0.05


def two_points(distance, *, count=2, weights=None):
    return feasibility.assess(np.array([[0.0, 0.0], [distance, 0.0]]),
                              np.array(weights or [0.5, 0.5]), count=count, radius=RADIUS)


def test_points_closer_than_a_diameter_overlap_by_the_difference():
    check = two_points(0.07)
    assert check["status"] == "overlap" and check["closest_points"] == [0, 1]
    assert check["overlap"] == pytest.approx(2 * RADIUS - 0.07, abs=1e-15)
    assert "overlap by 0.03 m" in check["warning"]


def test_refusal_boundary_is_where_catchments_leave_no_room():
    """Agents may sit up to half the point spacing h from their points, so two of them can be
    2h apart: h = 0.06 fits (at -0.03 and h + 0.03), h = 0.045 cannot (at most 0.09 < 2r)."""
    assert two_points(0.06)["status"] == "overlap"
    with pytest.raises(ScenarioError, match="terminal.shape: infeasible formation: points 0 and 1"):
        two_points(0.045)


def test_weighted_clusters_need_room_by_volume():
    # 50 agents at each point: disjoint discs need a cluster of radius r (sqrt(50) - 1) = 0.30 m.
    needed = RADIUS * (math.sqrt(50) - 1)
    with pytest.raises(ScenarioError, match=f"cluster of radius >= {needed:.3g} m"):
        two_points(0.3, count=100)
    check = two_points(3.0, count=100)
    assert check["status"] == "clustered" and check["warning"] is None
    assert check["largest_share"] == pytest.approx(50) and check["catchment"] == 1.5
    assert check["cluster_radius"] == pytest.approx(needed, rel=1e-12)


def test_one_point_or_coincident_points_leave_unbounded_room():
    single = feasibility.assess(np.zeros((1, 3)), np.ones(1), count=1000, radius=RADIUS)
    assert single["status"] == "clustered" and single["catchment"] is None
    doubled = two_points(0.0)
    assert doubled["largest_share"] == pytest.approx(2) and doubled["closest_points"] is None


def test_more_points_than_agents_is_not_judged_by_whole_agents():
    """400 points 1 mm apart for 4 agents: each agent covers many points, nothing overlaps."""
    points = np.column_stack([np.arange(400) * 1e-3, np.zeros(400)])
    check = feasibility.assess(points, np.full(400, 1 / 400), count=4, radius=RADIUS)
    assert check["status"] == "clear" and check["closest_points"] is None


def test_box_normalised_running_shape_is_scale_free(make_scenario):
    scenario = make_scenario({
        "running": {"normalise": "box", "shape": {"kind": "ring", "radius": 0.01, "count": 4}},
        "costs": {"running_shape": 1.0}})
    running = feasibility.formations(scenario)["running"]
    spacing = 0.01 * math.sqrt(2)
    assert running["status"] == "scale-free"
    assert running["min_extent"] == pytest.approx(0.02 * 2 * RADIUS / spacing, rel=1e-9)


def test_loader_refuses_an_infeasible_terminal_shape(make_scenario, tmp_path, capsys):
    shape = {"kind": "ring", "centre": [1.0, 0.0], "radius": 0.02, "count": 4}
    with pytest.raises(ScenarioError, match="terminal.shape: infeasible formation"):
        make_scenario({"terminal": {"shape": shape}})
    path = tmp_path / "tight.toml"
    path.write_text('[agents]\ncount = 4\n[agents.start]\nlayout = "grid"\nrows = 2\ncols = 2\n'
                    '[horizon]\nduration = 1.0\nsteps = 5\n[terminal.shape]\nkind = "ring"\n'
                    'radius = 0.02\ncount = 4\n')
    out = tmp_path / "run"
    assert main(["optimise", str(path), "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "infeasible formation" in error
    assert not out.exists()


def test_overlapping_formation_is_flagged_in_report_and_on_stderr(make_scenario, tmp_path,
                                                                  capsys):
    """A ring whose neighbouring points are 0.0707 m apart for agents 0.1 m across."""
    scenario = make_scenario({"terminal": {"shape": {"kind": "ring", "centre": [1.0, 0.0],
                                                     "radius": 0.05, "count": 4}}})
    path = tmp_path / "ring.toml"
    pipeline.io.write_toml(path, scenario.config)
    out = tmp_path / "run"
    assert main(["optimise", str(path), "--out", str(out), "--iterations", "2", "--quiet"]) == 0
    terminal = json.loads((out / "report.json").read_text())["plan"]["feasibility"]["terminal"]
    assert terminal["status"] == "overlap"
    assert terminal["overlap"] == pytest.approx(2 * RADIUS - 0.05 * math.sqrt(2), rel=1e-9)
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "agents matched to them overlap" in warnings[0]
    assert "formation            overlap" in captured.out


def test_optimise_summary_prints_no_long_lists(make_scenario, tmp_path, capsys):
    """64 reference points: split_fractions used to print as one 64-number line."""
    scenario = make_scenario({
        "agents": {"count": 64, "start": {"layout": "grid", "rows": 8, "cols": 8,
                                          "spacing": 0.2}},
        "terminal": {"shape": {"kind": "ring", "centre": [3.0, 0.0], "radius": 2.0,
                               "count": 64}}})
    path = tmp_path / "wide.toml"
    pipeline.io.write_toml(path, scenario.config)
    assert main(["optimise", str(path), "--out", str(tmp_path / "run"), "--iterations", "1",
                 "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    fractions = next(line for line in lines if "split_fractions" in line)
    assert "(64 values, min " in fractions and len(fractions) <= 100, fractions


def test_run_summary_shows_each_stage_separation_and_convergence():
    report = {"plan": {"terminal_shape_emd": 0.5, "min_separation": -0.021, "converged": False,
                       "feasibility": {"terminal": {"status": "overlap"}}},
              "simulation": {"terminal_shape_emd": 0.6, "min_separation": -0.004,
                             "agent_contacts": 3},
              "tracking": {"terminal_shape_emd": 0.7, "min_separation": 0.002, "resolves": 1,
                           "open_loop_terminal_shape_emd": 0.9, "agent_contacts": 2}}
    row = dict(zip(pipeline.SUMMARY_COLUMNS, pipeline.summary_row("ring", report, 1.25),
                   strict=True))
    assert row["formation"] == "overlap" and row["converged"] == "no"
    assert (row["plan sep (m)"], row["replay sep (m)"], row["tracked sep (m)"]) == (
        "-0.021", "-0.004", "0.002")
    assert row["contacts"] == "2" and row["seconds"] == "1.2"


def _many_keyframes(*, refused: dict[int, int] | None = None) -> dict:
    """A show of 30 keyframes of 8 agents: random points, 3, 8 or 70 of them (70 is beyond
    the all-pairs search), random weights, some coincident or of weight 0; keyframe k of
    ``refused`` has ``refused[k]`` points of equal weight, two of them 0.01 m apart (less than
    an agent radius)."""
    rng = np.random.default_rng(4)
    refused = refused or {}
    frames = []
    for k in range(30):
        count = refused.get(k, (3, 8, 70)[k % 3])
        points = rng.uniform(-3.0, 3.0, size=(count, 2))
        weights = (rng.dirichlet(np.ones(count)) if k % 2 and k not in refused
                   else np.full(count, 1 / count))
        if k % 5 == 4 and k not in refused:
            points[-1] = points[0]
            weights[1] = 0.0
            weights /= weights.sum()
        if k in refused:
            points[1] = points[0] + [0.01, 0.0]
        frames.append({"time": 0.5 * (k + 1), "shape": {"kind": "points",
                                                         "points": points.tolist(),
                                                         "weights": weights.tolist()}})
    return {"agents": {"count": 8, "radius": 0.02, "max_accel": 2.0,
                       "start": {"layout": "grid", "rows": 2, "cols": 4, "spacing": 0.5}},
            "horizon": {"duration": 15.0, "steps": 30}, "keyframes": frames}


def test_keyframes_assessed_together_match_each_assessed_alone_by_brute_force():
    """Formations of one point count are assessed in one batch; each report equals the figures
    found for that formation alone by comparing every pair of merged points and every start."""
    from mascot_mj.scenario import resolve

    scenario = resolve(_many_keyframes())
    report = feasibility.formations(scenario)
    start = scenario.agents.start
    for k, keyframe in enumerate(scenario.keyframes):
        entry = report["terminal" if k == len(scenario.keyframes) - 1 else f"keyframes[{k}]"]
        points, weights = keyframe.shape.points, keyframe.shape.weights
        merged = {}
        for j in np.flatnonzero(weights > 0):
            first, mass = merged.get(tuple(points[j]), (j, 0.0))
            merged[tuple(points[j])] = (first, mass + weights[j])
        shares = {first: mass * 8 for first, mass in merged.values()}
        whole = [j for j, share in shares.items() if share >= 1 - 1e-9]
        pairs = [(np.linalg.norm(points[i] - points[j]), sorted([i, j]))
                 for i in whole for j in whole if i < j]
        distance, closest = min(pairs) if pairs else (None, None)
        largest = max(shares.values())
        farthest = max(np.abs(start - points[j]).max(axis=1).min()
                       for j in np.flatnonzero(weights > 0))
        busiest = entry["busiest_point"]
        others = [np.linalg.norm(points[busiest] - points[j]) for j in shares if j != busiest]
        assert entry["closest_points"] == closest, k
        assert entry["closest_distance"] == (
            None if distance is None else pytest.approx(distance, rel=1e-12)), k
        assert entry["largest_share"] == pytest.approx(largest, rel=1e-12), k
        assert shares[busiest] == entry["largest_share"], k  # one of the busiest points
        assert entry["catchment"] == (
            pytest.approx(min(others) / 2, rel=1e-12) if others else None), k
        assert entry["reach"]["farthest_distance"] == pytest.approx(farthest, rel=1e-12), k


def test_the_first_infeasible_keyframe_is_refused_whatever_its_batch():
    """Keyframes 5 (8 points) and 7 (3 points, assessed in the batch of 3-point formations,
    before the 8-point one) are infeasible: the error names the one that comes first."""
    from mascot_mj.scenario import resolve

    for refused, named in (({5: 8, 7: 3}, 5), ({7: 3}, 7), ({5: 8}, 5)):
        with pytest.raises(ScenarioError, match="infeasible formation") as error:
            resolve(_many_keyframes(refused=refused))
        assert error.value.field == f"keyframes[{named}].shape"
