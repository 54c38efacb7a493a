"""Real signals sent to a running ``mascot-mj``: the best plan kept on SIGINT/SIGTERM, Ctrl-C
while a video is encoded, and what a killed writer leaves removed by the next stage."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import tomli_w

from mascot_mj import pipeline
from mascot_mj.cli import main

#: Real processes, interrupted while they work: the slow tier (in-process signal handling has
#: fast tests in test_rundir.py and test_optimiser.py).
pytestmark = pytest.mark.slow

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mascot_mj", *args], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait(condition, process: subprocess.Popen, *, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def _holds_lock(pid: int, directory: Path) -> bool:
    """Whether process ``pid`` holds an exclusive flock on ``directory`` (read from /proc/locks,
    so the test never takes the lock itself)."""
    if not directory.exists():
        return False
    inode = directory.stat().st_ino
    for line in Path("/proc/locks").read_text().splitlines():
        fields = line.split()
        if "FLOCK" in fields and "WRITE" in fields:
            at = fields.index("WRITE")
            if fields[at + 1] == str(pid) and fields[at + 2].endswith(f":{inode}"):
                return True
    return False


def _hidden(directory: Path) -> list[str]:
    return [p.name for p in directory.iterdir() if p.name.startswith(".") or ".part" in p.name]


@pytest.mark.skipif(not Path("/proc/locks").exists(), reason="needs /proc to pace itself")
@pytest.mark.parametrize("command, signum, old_run", [("optimise", signal.SIGTERM, False),
                                                      ("run", signal.SIGINT, True)])
def test_interrupted_solve_writes_the_best_plan_and_exits_130(command, signum, old_run,
                                                             tmp_path, capsys):
    out = tmp_path / "run"
    if old_run:  # what another run left: none of it may stay beside the new plan
        out.mkdir()
        for name in ("sim.npz", "track.npz", "video.mp4", "trajectories_physics.png"):
            (out / name).write_bytes(b"old")
        (out / "report.json").write_text('{"simulation": {"terminal_shape_emd": 1.0}}')
    # A solve that never stops by itself (constant-step Adam, no tolerance can be met), so the
    # signal always finds it iterating, however fast the machine.
    endless = tmp_path / "endless.toml"
    document = pipeline.load("pincer-congestion", overrides={
        "optimiser": {"method": "adam", "iterations": 10 ** 9, "decay": 1.0, "ftol": 0.0,
                      "xtol": 0.0, "gtol": 1e-300}}).config
    endless.write_text(tomli_w.dumps(document))
    process = _cli(command, str(endless), "--out", str(out), "--quiet",
                   *(["--no-video"] if command == "run" else []))
    try:
        # The directory is locked before the solve; a few CPU seconds later the solve is
        # iterating, however loaded the machine is.
        _wait(lambda: _holds_lock(process.pid, out), process)
        started = _cpu_seconds(process.pid)
        _wait(lambda: _cpu_seconds(process.pid) > started + 5, process)
        with mock.patch.object(pipeline, "solve", side_effect=AssertionError("solved")):
            assert main(["optimise", "split", "--out", str(out), "--quiet"]) == 2
        assert "locked by another mascot-mj process" in capsys.readouterr().err
        process.send_signal(signum)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert f"interrupted by {signal.Signals(signum).name}" in err and "best plan" in err
    assert not _hidden(out)
    assert {p.name for p in out.iterdir()} == {"plan.npz", "scenario.toml", "report.json"}
    scenario, plan = pipeline.load_run(out)  # every check of a run directory passes
    full_report = json.loads((out / "report.json").read_text())
    assert set(full_report) == {"plan"}
    report = full_report["plan"]
    assert report["stop_reason"] == "interrupted" and report["converged"] is False
    assert report["iterations"] >= 1 and np.isfinite(report["costs"]["total"])
    assert len(plan["cost_history"]) >= 2  # the initial guess and at least one iterate
    assert main(["simulate", str(out)]) == 0
    assert main(["render", str(out), "--no-video", "--quiet"]) == 0
    capsys.readouterr()


@pytest.fixture(scope="module")
def simulated_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("signals") / "run"
    scenario = pipeline.load("circle-in-circle", overrides={"optimiser.iterations": 5})
    pipeline.optimise(scenario, out, progress=False)
    pipeline.replay_plan(out)
    return out


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_signal_to_the_process_group_while_a_video_is_encoded(signum, simulated_run, capsys):
    """As a terminal's Ctrl-C does, the signal reaches mascot-mj and its ffmpeg child."""
    for video in simulated_run.glob("*.mp4"):
        video.unlink()
    process = _cli("render", str(simulated_run), "--fps", "60", "--width", "1280", "--height",
                   "720", start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not list(simulated_run.glob(".*.part.mp4")):
            if process.poll() is not None:
                _, err = process.communicate()
                if process.returncode == 3:
                    pytest.skip(f"no OpenGL context here: {err.strip()}")
                pytest.fail(err)
            assert time.monotonic() < deadline
            time.sleep(0.02)
        time.sleep(0.3)
        os.killpg(process.pid, signum)
        _, err = process.communicate(timeout=120)
    finally:
        process.kill()
    if signum == signal.SIGKILL:
        assert process.returncode == -signal.SIGKILL
        assert _hidden(simulated_run)  # what a killed writer leaves ...
        assert main(["render", str(simulated_run), "--no-video", "--quiet"]) == 0
        capsys.readouterr()
    else:
        assert process.returncode == 130, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert f"interrupted by {signal.Signals(signum).name}" in err
    assert not _hidden(simulated_run)  # ... the next stage removes
