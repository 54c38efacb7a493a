"""The one-command pipeline end to end: files, report sections, GL failure, interruption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import ot
import pytest
import tomli_w
from conftest import small_shipped_scenarios, tiered
from scipy.spatial.distance import pdist

from mascot_mj import pipeline
from mascot_mj.cli import main
from mascot_mj.resources import scenario_path

SMALL_VIDEO = ["--fps", "10", "--width", "160", "--height", "120"]
RUN_FILES = {"scenario.toml", "plan.npz", "sim.npz", "track.npz", "report.json", "video.mp4",
             "plan.mp4", "open_loop.mp4", "trajectories.png", "trajectories_physics.png",
             "cost_history.png", "deviation.png"}


def _cli(*args: str, env: dict | None = None, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mascot_mj", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _assert_complete(directory: Path) -> None:
    """No temporary file left, and every file there reads back whole."""
    names = {p.name for p in directory.iterdir()}
    assert not [n for n in names if ".part" in n or n.startswith(".")], names
    for name in names:
        path = directory / name
        if name.endswith(".npz"):
            with np.load(path) as data:
                [data[key] for key in data.files]
        elif name.endswith(".json"):
            json.loads(path.read_text())


@pytest.mark.slow
def test_run_writes_every_file_and_section(tmp_path, capsys):
    out = tmp_path / "run"
    status = main(["run", "circle-in-circle", "--out", str(out), "--iterations", "15",
                   "--quiet", *SMALL_VIDEO])
    captured = capsys.readouterr()
    if status == 3:
        pytest.skip(f"no OpenGL context here: {captured.err.strip()}")
    assert status == 0, captured.err
    assert RUN_FILES <= {p.name for p in out.iterdir()}
    report = json.loads((out / "report.json").read_text())
    assert {"plan", "simulation", "tracking"} <= set(report)
    # --iterations caps the solve, which may end sooner by its own tests: the cap is what the
    # run records, and it bounds the iterations the report counts.
    assert tomllib.loads((out / "scenario.toml").read_text())["optimiser"]["iterations"] == 15
    plan = report["plan"]
    assert 1 <= plan["iterations"] <= 15
    assert plan["stop_reason"] != "iterations" or plan["iterations"] == 15
    assert "circle-in-circle" in captured.out.splitlines()[-1]  # the summary table's row
    _assert_complete(out)


@pytest.mark.slow
def test_render_writes_the_videos_the_scenario_or_the_options_name(tmp_path, capsys):
    document = tomllib.loads(scenario_path("split").read_text())
    document["video"] = {"videos": ["physics"], "width": 160, "height": 120, "fps": 10.0}
    source = tmp_path / "split-one-video.toml"
    source.write_text(tomli_w.dumps(document))
    out = tmp_path / "run"
    status = main(["run", str(source), "--out", str(out), "--iterations", "5", "--quiet"])
    if status == 3:
        pytest.skip(f"no OpenGL context here: {capsys.readouterr().err.strip()}")
    assert status == 0, capsys.readouterr().err
    assert {p.name for p in out.glob("*.mp4")} == {"video.mp4"}
    assert main(["render", str(out), "--quiet", "--videos", "plan,open-loop", "--fps", "5"]) == 0
    assert {p.name for p in out.glob("*.mp4")} == {"video.mp4", "plan.mp4", "open_loop.mp4"}
    report = json.loads((out / "report.json").read_text())
    assert {"plan.mp4", "open_loop.mp4", "video.mp4"} <= set(report["render"]["files"])
    capsys.readouterr()


def test_stages_work_alone_on_a_directory(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["optimise", "split", "--out", str(out), "--iterations", "5", "--quiet"]) == 0
    assert main(["simulate", str(out)]) == 0
    assert main(["track", str(out), "--quiet", "--mode", "open-loop"]) == 0
    assert main(["render", str(out), "--no-video", "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["tracking"]["mode"] == "open-loop"
    assert {"trajectories.png", "cost_history.png", "deviation.png"} <= {
        p.name for p in out.iterdir()}
    capsys.readouterr()


def test_stage_on_a_directory_that_is_not_a_run(tmp_path, capsys):
    assert main(["simulate", str(tmp_path)]) == 2
    error = capsys.readouterr().err.strip()
    assert "scenario.toml not found" in error and len(error.splitlines()) == 1


@pytest.mark.slow
def test_unusable_gl_still_delivers_everything_else(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    for name in ("video.mp4", "plan.mp4", "open_loop.mp4"):  # of an earlier run: must go
        (out / name).write_bytes(b"old video")
    env = {**os.environ, "MUJOCO_GL": "bogus"}
    process = _cli("run", "circle-in-circle", "--out", str(out), "--iterations", "5", "--quiet",
                   *SMALL_VIDEO, env=env)
    _, err = process.communicate(timeout=300)
    assert process.returncode == 3, err
    warning = [line for line in err.splitlines() if line.startswith("mascot-mj: warning")]
    assert len(warning) == 1 and "MUJOCO_GL" in warning[0] and "Traceback" not in err
    names = {p.name for p in out.iterdir()}
    assert RUN_FILES - {"video.mp4", "plan.mp4", "open_loop.mp4"} <= names
    assert not names & {"video.mp4", "plan.mp4", "open_loop.mp4"}


@pytest.mark.slow
def test_interrupted_run_leaves_no_partial_file(tmp_path):
    """SIGINT to a run after its plan and replay are written: it exits 130 with the one-line
    interruption message, and every file it leaves is whole."""
    # The plan is quick (5 iterations); the tracking stage's first re-solve never stops by
    # itself (constant-step Adam with no iteration cap it can reach and no tolerance it can
    # meet), so the signal always finds the run working, however fast the machine.
    endless = tmp_path / "endless.toml"
    document = pipeline.load("circle-in-circle", overrides={
        "optimiser": {"method": "adam", "iterations": 5, "decay": 1.0, "ftol": 0.0,
                      "xtol": 0.0, "gtol": 1e-300},
        "tracking": {"mode": "receding", "every": 1, "iterations": 10 ** 9}}).config
    endless.write_text(tomli_w.dumps(document))
    out = tmp_path / "run"
    process = _cli("run", str(endless), "--out", str(out), "--quiet", "--no-video")
    try:
        deadline = time.monotonic() + 240
        while not (out / "sim.npz").exists():  # written (with its report section) at once
            assert process.poll() is None, process.communicate()[1]
            assert time.monotonic() < deadline, "timed out"
            time.sleep(0.05)
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "interrupted by SIGINT" in err and "none is partial" in err
    _assert_complete(out)
    assert {p.name for p in out.iterdir()} == {"scenario.toml", "plan.npz", "sim.npz",
                                               "report.json"}
    assert set(json.loads((out / "report.json").read_text())) == {"plan", "simulation"}


@pytest.mark.parametrize("name", tiered(small_shipped_scenarios()))
def test_shipped_replay_report_matches_sim_npz(name, tmp_path):
    """Every shipped scenario replays, and its report is what sim.npz recomputes to."""
    scenario = pipeline.load(name, overrides={"optimiser.iterations": 20})
    pipeline.optimise(scenario, tmp_path, progress=False)
    report = pipeline.replay_plan(tmp_path)
    sim, plan = np.load(tmp_path / "sim.npz"), np.load(tmp_path / "plan.npz")
    d = scenario.dimension
    positions, plan_positions = sim["states"][..., :d], plan["states"][..., :d]
    assert positions.shape == plan_positions.shape
    # MuJoCo's time is a running sum of timesteps: relative rounding grows with the substeps.
    np.testing.assert_allclose(sim["times"], plan["times"], rtol=1e-12, atol=1e-12)
    deviation = np.linalg.norm(positions - plan_positions, axis=-1)
    assert report["max_deviation"] == pytest.approx(deviation.max(), rel=1e-12, abs=1e-15)
    final = positions[-1]
    weights = scenario.terminal.shape.weights
    targets = scenario.terminal.shape.points
    if scenario.terminal.placement == "mean":
        final, targets = final - final.mean(axis=0), targets - weights @ targets
    emd = ot.emd2(np.full(len(final), 1 / len(final)), weights, ot.dist(final, targets))
    assert report["terminal_shape_emd"] == pytest.approx(emd, rel=1e-9, abs=1e-15)
    # The report measures every substep; sim.npz holds the control steps, where the smallest
    # gap can only be larger, by at most the relative speed times half a control step.
    sampled = min(pdist(instant).min() for instant in positions) - 2 * scenario.agents.radius
    speed = np.linalg.norm(sim["states"][..., d:], axis=-1).max()
    assert sampled - speed * scenario.horizon.dt - 1e-12 <= report["min_separation"]
    assert report["min_separation"] <= sampled + 1e-12
    assert report["agent_contacts"] == len(sim["agent_contact_pairs"])
    assert report["obstacle_contacts"] == len(sim["obstacle_contact_pairs"])
    assert report["saturated_steps"] == 0
