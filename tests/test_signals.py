"""Real signals sent to a running ``mascot-mj``: the best plan kept on SIGINT/SIGTERM, Ctrl-C
while a video is encoded, and what a killed writer leaves removed by the next stage; a signal
while torch imports, while handlers change, or swallowed by library code; and a sweep
interrupted or killed, with its fork server and workers, or one of its workers killed."""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import tomli_w
from conftest import BASE

from mascot_mj import pipeline, rundir
from mascot_mj.cli import main
from mascot_mj.sweep.case import run_case
from mascot_mj.sweep.spec import load_sweep

#: Real processes, interrupted while they work: the slow tier (in-process signal handling has
#: fast tests in test_rundir.py and test_optimiser.py).
pytestmark = pytest.mark.slow

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
needs_dask = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="dask distributed is not installed")


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mascot_mj", *args], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _interrupt(process: subprocess.Popen, signum: int) -> str:
    """Send ``signum`` to ``process``; require exit 130 with one line naming the signal (no
    traceback) and return that stderr."""
    process.send_signal(signum)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert f"interrupted by {signal.Signals(signum).name}" in err
    return err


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
        err = _interrupt(process, signum)
    finally:
        process.kill()
    assert "best plan" in err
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



# --- A CSV export stopped or killed, into a subfolder of the run or outside it ----------------

#: Runs ``mascot-mj export RUN --out OUT`` and sends itself ``SIGNAL`` while the CSV is written
#: aside: SIGKILL as the file is renamed into place, SIGINT or SIGTERM before it is written.
STOPPED_EXPORT = """
import os, signal, sys
from mascot_mj.cli import main
from mascot_mj.show import export
run, out, signum = sys.argv[1], sys.argv[2], getattr(signal, sys.argv[3])
replace, text = os.replace, export.csv_text
def killed(source, *arguments):
    if ".part" in os.fspath(source):
        os.kill(os.getpid(), signum)
    return replace(source, *arguments)
def stopped(*arguments):
    os.kill(os.getpid(), signum)
    return text(*arguments)
if signum == signal.SIGKILL:
    os.replace = killed
else:
    export.csv_text = stopped
sys.exit(main(["export", run, "--out", out]))
"""


def _parts(*folders: Path) -> list[Path]:
    """Temporary files and staging folders (``rundir.PART_PATTERN``) anywhere in ``folders``."""
    return sorted({path for folder in folders for path in folder.rglob("*")
                   if rundir.PART_PATTERN.match(path.name)})


@pytest.mark.parametrize("where", ["a subfolder of the run", "outside the run"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL],
                         ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_a_stopped_or_killed_csv_export_leaves_no_part_file(signum, where, simulated_run,
                                                             tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(simulated_run, run)
    shows = run / "sub" if where.startswith("a subfolder") else tmp_path / "shows"
    out = shows / "x.csv"
    stopped = subprocess.run([sys.executable, "-c", STOPPED_EXPORT, str(run), str(out),
                              signal.Signals(signum).name], env=ENV, capture_output=True,
                             text=True, timeout=300)
    if signum == signal.SIGKILL:
        assert stopped.returncode == -signal.SIGKILL, stopped.stderr
        assert not out.exists()
        assert _parts(run, shows)  # what a killed export leaves ...
        assert main(["export", str(run), "--source", "plan"]) == 0  # ... the next stage removes
        capsys.readouterr()
    else:  # held back until the file and its record are written: then the interrupt
        assert stopped.returncode == 130, stopped.stderr
        assert f"interrupted by {signal.Signals(signum).name}" in stopped.stderr
        assert main(["export", str(run), "--out", str(tmp_path / "whole.csv")]) == 0
        assert out.read_bytes() == (tmp_path / "whole.csv").read_bytes()
        capsys.readouterr()
    assert not _parts(run, shows)


# --- Handlers first, and no signal lost ------------------------------------------------------

def _torch_loading(pid: int) -> bool:
    """Whether process ``pid`` has begun loading torch's libraries (read from /proc)."""
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


ENTRIES = {"python -m mascot_mj": [sys.executable, "-m", "mascot_mj"],
           "mascot-mj": [str(Path(sys.executable).with_name("mascot-mj"))]}


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc to pace itself")
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("entry", list(ENTRIES))
def test_a_signal_while_torch_imports_ends_in_one_line(entry, signum, tmp_path):
    """The handlers are in before the stages are imported (torch alone takes seconds)."""
    command = ENTRIES[entry]
    if not Path(command[0]).exists():
        pytest.skip(f"{command[0]} is not installed")
    out = tmp_path / "run"
    process = subprocess.Popen([*command, "optimise", "split", "--out", str(out), "--quiet"],
                               env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait(lambda: _torch_loading(process.pid), process, timeout=120)
        _interrupt(process, signum)
    finally:
        process.kill()
    assert not out.exists()


def test_an_interrupt_inside_a_finalizer_still_stops_the_command(monkeypatch, capsys):
    """Python runs a signal's handler wherever the main thread is, also inside ``__del__``,
    where a KeyboardInterrupt is only reported as ignored and the work goes on (a run then
    finished with exit 0): it is raised again once the finalizer is over."""
    from mascot_mj import cli

    class Finalised:
        def __del__(self):
            signal.raise_signal(signal.SIGINT)  # its handler runs here, inside __del__

    finished = []

    def command(_args) -> int:
        Finalised()  # dropped at once
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:  # work that the interrupt must stop
            pass
        finished.append(True)
        return 0

    monkeypatch.setattr(cli, "_cmd_list", command)
    assert main(["list"]) == 130
    assert finished == []
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "interrupted by SIGINT" in err


def _handlers() -> tuple:
    return tuple(signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM))


@pytest.mark.parametrize("inside", ["handled", "deferred"])
@pytest.mark.parametrize("at", range(4))
def test_a_signal_while_handlers_change_is_neither_lost_nor_leaves_them_changed(inside, at,
                                                                                monkeypatch):
    """SIGINT arriving just after the ``at``-th change of a handler (where Python runs a
    signal's handler next) interrupts, now or once the block ends, and every handler is
    restored. ``handled`` wraps a deferred block, as the CLI's stages do; ``deferred`` alone
    is the Python API's case."""
    from mascot_mj import signals

    before = _handlers()
    real = signal.signal
    changes = []

    def change_then_sigint(signum, handler):
        previous = real(signum, handler)
        changes.append(signum)
        if len(changes) == at + 1:
            signal.raise_signal(signal.SIGINT)  # runs the handler now in force
        return previous

    monkeypatch.setattr(signal, "signal", change_then_sigint)
    interrupted = False
    try:
        if inside == "handled":
            with signals.handled():
                with signals.deferred():
                    pass
        else:
            with signals.deferred():
                pass
    except KeyboardInterrupt:
        interrupted = True
    finally:
        after = _handlers()
        for signum, handler in zip((signal.SIGINT, signal.SIGTERM), before, strict=True):
            real(signum, handler)
    assert after == before
    if len(changes) > at:  # the signal came
        recorded = inside == "handled" and signals.received() == signal.SIGINT
        assert interrupted or recorded


# --- Sweeps: Ctrl-C, kill and kill -9 -----------------------------------------------------------

def _group(leader: int) -> dict[int, tuple[int, float]]:
    """Processes of ``leader``'s process group: pid -> (parent pid, CPU seconds)."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == leader:
            found[int(stat.parent.name)] = (int(fields[1]), (int(fields[11]) + int(fields[12]))
                                            / os.sysconf("SC_CLK_TCK"))
    return found


def _endless_sweep(folder: Path) -> Path:
    """A sweep of two cases: one of two iterations, one that never ends by itself."""
    folder.mkdir()
    scenario = {**BASE, "optimiser": {"method": "adam", "iterations": 10 ** 9, "decay": 1.0,
                                      "ftol": 0.0, "xtol": 0.0, "gtol": 1e-300}}
    (folder / "endless.toml").write_text(tomli_w.dumps(scenario))
    (folder / "sweep.toml").write_text(tomli_w.dumps({
        "scenario": "endless.toml", "stages": ["optimise"],
        "grid": {"optimiser.iterations": [2, 10 ** 9]}}))
    return folder / "sweep.toml"


@pytest.fixture
def running_sweep(tmp_path, request):
    """A sweep of :func:`_endless_sweep` on two workers in its own session, once the short case
    is written and the other computes: one worker idles, one is busy. The executor is local,
    or the fixture's parameter; Dask gives up a case at the first worker killed under it."""
    # Short: the fork server's socket lives in TMPDIR, and AF_UNIX paths hold ~100 bytes.
    temporary = Path(tempfile.mkdtemp(prefix="mj-"))
    request.addfinalizer(lambda: shutil.rmtree(temporary, ignore_errors=True))
    out = tmp_path / "out"
    process = subprocess.Popen(
        [sys.executable, "-m", "mascot_mj", "sweep", str(_endless_sweep(tmp_path / "in")),
         "--out", str(out), "--workers", "2", "--quiet",
         "--executor", getattr(request, "param", "local")],
        env={**ENV, "TMPDIR": str(temporary), "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"},
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)

    def computing() -> bool:  # the workers are the fork server's children
        group = _group(process.pid)
        busy = [pid for pid, (parent, seconds) in group.items()
                if parent != process.pid and parent in group and seconds > 1.0]
        done = [p for p in (out / "cases").glob("*") if not p.name.startswith(".")]
        return len(busy) >= 1 and len(done) == 1

    try:
        _wait(computing, process)
        yield process, out, temporary
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.kill()


def _gone(leader: int, *, timeout: float = 30) -> bool:
    deadline = time.monotonic() + timeout
    while _group(leader) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not _group(leader)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("how", ["Ctrl-C to the group", "SIGTERM to the sweep"])
def test_an_interrupted_sweep_prints_one_line_and_stops_its_workers(how, running_sweep):
    process, out, temporary = running_sweep
    if how == "Ctrl-C to the group":
        os.killpg(process.pid, signal.SIGINT)
    else:
        process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=120)
    name = "SIGINT" if how.startswith("Ctrl-C") else "SIGTERM"
    lines = err.strip().splitlines()
    assert process.returncode == 130, err
    assert "Traceback" not in err and len(lines) == 2, err  # "2 cases of ... on ...", then this
    assert lines[1].startswith(f"mascot-mj: interrupted by {name}")
    assert _gone(process.pid)  # the fork server and the workers too, with their cases' folders
    assert not list(temporary.glob("mascot-case-*"))
    with open(out / "results.csv", newline="") as handle:
        assert sorted(row["status"] for row in csv.DictReader(handle)) == ["ok", "pending"]
    assert len(list((out / "cases").iterdir())) == 1  # the short case, and nothing partial


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_killed_sweep_leaves_no_process_running(running_sweep):
    process, _, temporary = running_sweep
    process.send_signal(signal.SIGKILL)
    process.communicate(timeout=60)
    assert process.returncode == -signal.SIGKILL
    assert _gone(process.pid), _group(process.pid)
    assert not list(temporary.glob("mascot-case-*"))


def _busiest(pids: list[int]) -> int:
    """The process of ``pids`` that spends the most CPU time over half a second."""
    before = {pid: _cpu_seconds(pid) for pid in pids}
    time.sleep(0.5)
    return max(pids, key=lambda pid: _cpu_seconds(pid) - before[pid])


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("running_sweep", ["local", pytest.param("dask", marks=needs_dask)],
                         indirect=True)
def test_a_worker_killed_mid_case_leaves_no_case_folder(running_sweep, tmp_path, monkeypatch,
                                                        request):
    """SIGKILL runs none of the worker's clean-up: its case fails, the sweep finishes, and the
    case's temporary run directory is removed all the same."""
    process, out, temporary = running_sweep
    _wait(lambda: list(temporary.glob("mascot-case-*")), process)  # the endless case runs
    group = _group(process.pid)
    workers = [pid for pid, (parent, _) in group.items()
               if parent != process.pid and parent in group]  # the fork server's children
    os.kill(_busiest(workers), signal.SIGKILL)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 0, err  # a case ran well: failures alone do not fail it
    assert not list(temporary.glob("mascot-case-*"))
    assert not _hidden(out) and not _hidden(out / "cases")
    sweep, _ = load_sweep(tmp_path / "in" / "sweep.toml")
    short, endless = sorted(sweep.cases, key=lambda case: case.config["optimiser"]["iterations"])
    with open(out / "results.csv", newline="") as handle:
        rows = {row["case"]: row for row in csv.DictReader(handle)}
    assert rows[short.id]["status"] == "ok" and rows[endless.id]["status"] == "failed"
    lost = {"local": "a worker process died", "dask": "KilledWorker"}
    assert lost[request.node.callspec.params["running_sweep"]] in rows[endless.id]["error"]
    assert [p.name for p in (out / "cases").iterdir()] == [short.id]
    # The case that finished is what it is computed alone, here.
    monkeypatch.setattr(tempfile, "tempdir", str(temporary))
    alone = run_case(short, stages=sweep.stages)
    assert (out / "cases" / short.id / "plan.npz").read_bytes() == alone.files["plan.npz"]
