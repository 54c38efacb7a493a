"""A run directory describes one run: stale outputs cleared, foreign files refused, damaged
directories and bad output paths or render options refused with one line before any work."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import tomllib
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import tomli_w
from conftest import BASE, merged

from mascot_mj import pipeline, resources, rundir, signals
from mascot_mj.cli import main
from mascot_mj.scenario import schema

SMALL = merged(BASE, {"optimiser": {"iterations": 3}})
#: Another plan: six agents from a 2 x 3 grid to a wider ring.
OTHER = merged(SMALL, {"agents": {"count": 6, "start": {"layout": "grid", "rows": 2, "cols": 3,
                                                        "spacing": 0.4}},
                       "terminal": {"shape": {"kind": "ring", "centre": [1.5, 0.0],
                                              "radius": 0.6, "count": 6}}})
FAKE_VIDEOS = ("video.mp4", "plan.mp4", "open_loop.mp4", "plan_vs_physics.mp4")


def _toml(tmp_path: Path, name: str, document: dict) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(tomli_w.dumps(document))
    return str(path)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def _one_line_error(capsys) -> str:
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and error.startswith("mascot-mj: error: "), error
    return error


@pytest.fixture(scope="module")
def old_run_template(tmp_path_factory) -> Path:
    """A directory holding every stage of the SMALL scenario, as if videos had been made too
    (fake files: these tests must not need OpenGL), and a figure another stage listed; made
    once per module, each test gets a copy (:func:`old_run`)."""
    folder = tmp_path_factory.mktemp("old-run")
    out = folder / "run"
    source = _toml(folder, "small", SMALL)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["optimise", source, "--out", str(out), "--quiet"]) == 0
        assert main(["simulate", str(out)]) == 0
        assert main(["track", str(out), "--quiet", "--mode", "open-loop"]) == 0
        assert main(["render", str(out), "--no-video", "--quiet"]) == 0
    for name in FAKE_VIDEOS:
        (out / name).write_bytes(b"old video")
    report = json.loads((out / "report.json").read_text())
    report.setdefault("render", {}).setdefault("files", []).append("separation.png")
    (out / "report.json").write_text(json.dumps(report))
    (out / "separation.png").write_bytes(b"old figure")
    return out


@pytest.fixture
def old_run(old_run_template, tmp_path) -> Path:
    """A copy of :func:`old_run_template` of this test's own."""
    return Path(shutil.copytree(old_run_template, tmp_path / "run"))


def test_optimise_into_an_old_run_leaves_nothing_of_it(old_run, tmp_path, capsys):
    assert main(["optimise", _toml(tmp_path, "other", OTHER), "--out", str(old_run),
                 "--quiet"]) == 0
    assert {p.name for p in old_run.iterdir()} == {"plan.npz", "scenario.toml", "report.json"}
    report = json.loads((old_run / "report.json").read_text())
    assert set(report) == {"plan"}
    assert report["plan"]["plan_sha256"] == _sha256(old_run / "plan.npz")
    # What is drawn now is the new plan alone: no physics figure, six agents.
    assert main(["render", str(old_run), "--no-video", "--quiet"]) == 0
    names = {p.name for p in old_run.iterdir()}
    assert "trajectories.png" in names and "trajectories_physics.png" not in names
    assert pipeline.load_run(old_run)[0].agents.count == 6
    capsys.readouterr()


def test_run_without_videos_over_an_old_run_keeps_only_the_new_run(old_run, tmp_path, capsys):
    assert main(["run", _toml(tmp_path, "other", OTHER), "--out", str(old_run), "--quiet",
                 "--no-video"]) == 0
    names = {p.name for p in old_run.iterdir()}
    assert not names & {*FAKE_VIDEOS, "separation.png"}, names
    stamp = _sha256(old_run / "plan.npz")
    report = json.loads((old_run / "report.json").read_text())
    assert {"plan", "simulation", "tracking", "render"} <= set(report)
    assert all(section["plan_sha256"] == stamp for section in report.values())
    for name in ("sim.npz", "track.npz"):
        with np.load(old_run / name) as data:
            assert str(data["plan_sha256"]) == stamp
    capsys.readouterr()


def test_a_new_simulation_clears_figures_of_the_old_one(old_run, capsys):
    assert main(["simulate", str(old_run)]) == 0
    names = {p.name for p in old_run.iterdir()}
    assert not names & {*pipeline.FIGURE_FILES, *FAKE_VIDEOS, "separation.png"}, names
    assert {"sim.npz", "track.npz"} <= names  # tracking is not made from the replay
    capsys.readouterr()


def test_render_refuses_a_simulation_of_another_plan(old_run, tmp_path, capsys):
    other = tmp_path / "other"
    assert main(["optimise", _toml(tmp_path, "small", SMALL), "--out", str(other), "--quiet",
                 "--seed", "7", "--iterations", "2"]) == 0
    assert main(["simulate", str(other)]) == 0
    (old_run / "sim.npz").write_bytes((other / "sim.npz").read_bytes())
    before = _snapshot(old_run)
    capsys.readouterr()
    assert main(["render", str(old_run), "--no-video", "--quiet"]) == 2
    error = _one_line_error(capsys)
    assert "sim.npz" in error and "another plan" in error
    assert _snapshot(old_run) == before


def _rewrite_npz(path: Path, change) -> None:
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files}
    change(arrays)
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)


def _set(key, value):
    def change(arrays):
        arrays[key] = value(arrays[key])
    return change


def _nan_states(states):
    states = states.copy()
    states[3, 1, 0] = np.nan
    return states


def _edit_scenario(path: Path) -> None:
    document = tomllib.loads(path.read_text())
    document["agents"].update(count=6, start={"layout": "grid", "rows": 2, "cols": 3,
                                              "spacing": 0.4})
    path.write_text(tomli_w.dumps(document))


DAMAGE = {
    "truncated plan": ("plan.npz", lambda p: p.write_bytes(p.read_bytes()[:500]),
                       "not a readable .npz"),
    "NaN in the plan": ("plan.npz", lambda p: _rewrite_npz(p, _set("states", _nan_states)),
                        "states holds NaN"),
    "wrongly shaped controls": ("plan.npz",
                                lambda p: _rewrite_npz(p, _set("controls", lambda a: a[:-1])),
                                "controls has shape"),
    "plan of fewer agents": ("plan.npz", lambda p: _rewrite_npz(p, lambda arrays: arrays.update(
        controls=arrays["controls"][:, :3], states=arrays["states"][:, :3])), "has shape"),
    "missing key": ("plan.npz", lambda p: _rewrite_npz(p, lambda arrays: arrays.pop(
        "assignment")), "lacks assignment"),
    "agent count edited in scenario.toml": ("plan.npz", lambda p: _edit_scenario(
        p.parent / "scenario.toml"), "controls has shape (10, 4, 2), expected (10, 6, 2)"),
    "invalid scenario.toml": ("scenario.toml", lambda p: p.write_text(p.read_text().replace(
        "count = 4", "count = 5", 1)), "agents.count"),
    "report.json a list": ("report.json", lambda p: p.write_text("[1, 2]"), "not an object"),
    "report section a number": ("report.json", lambda p: p.write_text('{"plan": 3}'),
                                "not a JSON object"),
    "NaN in sim.npz": ("sim.npz", lambda p: _rewrite_npz(p, _set("states", _nan_states)),
                       "states holds NaN"),
    "track.npz of fewer steps": ("track.npz", lambda p: _rewrite_npz(p, _set(
        "states", lambda a: a[:-2])), "has shape"),
    "track.npz of another plan": ("track.npz", lambda p: _rewrite_npz(p, _set(
        "plan_sha256", lambda a: np.array("0" * 64))), "another plan"),
    "NaN in track.npz": ("track.npz", lambda p: _rewrite_npz(p, _set("states", _nan_states)),
                         "states holds NaN"),
    "truncated track.npz": ("track.npz", lambda p: p.write_bytes(p.read_bytes()[:700]),
                            "not a readable .npz"),
    "sim.npz without times": ("sim.npz", lambda p: _rewrite_npz(p, lambda arrays: arrays.pop(
        "times")), "lacks times"),
    "sim.npz of fewer agents": ("sim.npz", lambda p: _rewrite_npz(p, lambda arrays: arrays.update(
        states=arrays["states"][:, :3], deviation=arrays["deviation"][:, :3])), "has shape"),
}


@pytest.mark.parametrize("damage", DAMAGE, ids=list(DAMAGE))
def test_damaged_run_directory_is_refused_and_left_alone(damage, old_run, capsys):
    name, spoil, problem = DAMAGE[damage]
    spoil(old_run / name)
    before = _snapshot(old_run)
    stage = ["render", str(old_run), "--no-video", "--quiet"] if name in (
        "sim.npz", "track.npz") else ["simulate", str(old_run)]
    if name == "report.json":
        stage = ["track", str(old_run), "--quiet", "--mode", "open-loop"]
    assert main(stage) == 2
    error = _one_line_error(capsys)
    assert name in error and problem in error, error
    assert _snapshot(old_run) == before


def _tree(root: Path) -> dict[str, str | None]:
    """Every file (SHA-256) and folder (None) under ``root``, by relative path."""
    return {path.relative_to(root).as_posix(): None if path.is_dir() else _sha256(path)
            for path in sorted(root.rglob("*"))}


SHOW_STAGES = {"check": ["check"], "export csv": ["export", "--source", "plan"],
               "export skybrush-json": ["export", "--format", "skybrush-json"]}


@pytest.mark.parametrize("command", SHOW_STAGES, ids=list(SHOW_STAGES))
@pytest.mark.parametrize("damage", DAMAGE, ids=list(DAMAGE))
def test_check_and_export_refuse_a_damaged_directory_as_render_does(damage, command, old_run,
                                                                    tmp_path, capsys):
    name, spoil, problem = DAMAGE[damage]
    spoil(old_run / name)
    before = _tree(tmp_path)
    assert main(["render", str(old_run), "--no-video", "--quiet"]) == 2
    refused = _one_line_error(capsys)
    verb, *options = SHOW_STAGES[command]
    assert main([verb, str(old_run), *options]) == 2
    error = _one_line_error(capsys)
    # The same line as render's: the file, the problem and the stage to re-run.
    assert error == refused and name in error and problem in error, error
    assert _tree(tmp_path) == before


def test_killed_writers_leftovers_are_removed_by_the_next_stage(old_run, capsys):
    leftovers = [".plan.npz.ab12cd_9.part.npz", ".video.mp4.zzzzzzzz.part.mp4",
                 ".report.json.0a1b2c3d.part.json"]
    kept = [".notes", "draft.part.txt", ".x.short.part.npz"]
    for name in leftovers + kept:
        (old_run / name).write_bytes(b"partial")
    assert main(["simulate", str(old_run)]) == 0
    names = {p.name for p in old_run.iterdir()}
    assert not names & set(leftovers) and set(kept) <= names
    capsys.readouterr()


def test_staging_folders_of_killed_exports_are_removed_by_the_next_stage(old_run, capsys):
    staging = old_run / ".skybrush.0a1b2c3d.part"
    staging.mkdir()
    (staging / "drone_000.json").write_text("{}")
    (old_run / ".empty.0a1b2c3d.part").mkdir()
    # Not what a staging folder holds (a folder), or not its name: kept.
    (old_run / ".tree.0a1b2c3d.part" / "sub").mkdir(parents=True)
    (old_run / ".skybrush.short.part").mkdir()
    assert main(["export", str(old_run), "--source", "plan"]) == 0
    names = {p.name for p in old_run.iterdir()}
    assert not names & {staging.name, ".empty.0a1b2c3d.part"}, names
    assert {".tree.0a1b2c3d.part", ".skybrush.short.part"} <= names
    capsys.readouterr()


KILLED_EXPORT = """
import os, signal, sys
from mascot_mj.cli import main
from mascot_mj.show import export
written = export.write_skybrush
def killed(folder, *arguments):
    written(folder, *arguments)
    os.kill(os.getpid(), signal.SIGKILL)
export.write_skybrush = killed
main(["export", sys.argv[1], "--format", "skybrush-json"])
"""


@pytest.mark.slow
def test_a_killed_skybrush_export_leaves_nothing_after_the_next_stage(old_run, capsys):
    killed = subprocess.run([sys.executable, "-c", KILLED_EXPORT, str(old_run)])
    assert killed.returncode == -signal.SIGKILL
    left = [p for p in old_run.iterdir() if p.name.startswith(".skybrush.")]
    assert len(left) == 1 and rundir.PART_PATTERN.match(left[0].name), left  # in the run dir
    assert not (old_run / "skybrush").exists()
    assert main(["export", str(old_run), "--source", "plan"]) == 0
    assert not left[0].exists()
    capsys.readouterr()


def _user_files(old_run: Path, tmp_path: Path) -> None:
    """Files of the user's in and beside the run directory, which no export may change."""
    (old_run / "mine").mkdir()
    (old_run / "mine" / "keep.txt").write_text("mine")
    (tmp_path / "user" / "sky").mkdir(parents=True)
    (tmp_path / "user" / "sky" / "readme.txt").write_text("my show")
    (tmp_path / "user" / "data.csv").write_text("a,b\n1,2\n")
    (tmp_path / "file").write_text("x")


#: --out ({run}: the run directory, {tmp}: its parent), --format, what the one line says.
BAD_EXPORT_OUTS = {
    "the plan (csv)": ("{run}/plan.npz", "csv", "plan.npz, a file of the run"),
    "the plan": ("{run}/plan.npz", "skybrush-json", "plan.npz, a file of the run"),
    "the scenario": ("{run}/scenario.toml", "csv", "scenario.toml, a file of the run"),
    "the report": ("{run}/report.json", "csv", "report.json, a file of the run"),
    "sim.npz": ("{run}/sim.npz", "skybrush-json", "sim.npz, a file of the run"),
    "a video": ("{run}/video.mp4", "csv", "video.mp4, a file of the run"),
    "a figure render listed": ("{run}/separation.png", "csv", "separation.png, a file of"),
    "under the plan": ("{run}/plan.npz/x.csv", "csv", "plan.npz, a file of the run"),
    "the run directory (csv)": ("{run}", "csv", "the run directory itself"),
    "the run directory": ("{run}", "skybrush-json", "the run directory itself"),
    "the run directory by ..": ("{run}/skybrush/..", "skybrush-json", "run directory itself"),
    "its parent by .. (csv)": ("{run}/..", "csv", "is a folder"),
    "its parent by ..": ("{run}/..", "skybrush-json", "which no export wrote"),
    "a user's folder in the run (csv)": ("{run}/mine", "csv", "is a folder"),
    "a user's folder in the run": ("{run}/mine", "skybrush-json", "holds keep.txt"),
    "a user's folder": ("{tmp}/user/sky", "skybrush-json", "holds readme.txt"),
    "an existing folder (csv)": ("{tmp}/user", "csv", "is a folder"),
    "a user's CSV": ("{tmp}/user/data.csv", "csv", "not a CSV an export wrote"),
    "an existing file": ("{tmp}/user/data.csv", "skybrush-json", "is a file"),
    "under a file": ("{tmp}/file/x.csv", "csv", "is a file"),
    "an unwritable place (csv)": ("/proc/mascot-mj.csv", "csv", "not writable"),
    "an unwritable place": ("/proc/mascot-mj", "skybrush-json", "not writable"),
    "empty (csv)": ("", "csv", "empty path"),
    "empty": ("", "skybrush-json", "empty path"),
}


@pytest.mark.parametrize("case", BAD_EXPORT_OUTS, ids=list(BAD_EXPORT_OUTS))
def test_export_never_writes_over_or_into_what_it_did_not_write(case, old_run, tmp_path,
                                                                 capsys):
    _user_files(old_run, tmp_path)
    out, format, problem = BAD_EXPORT_OUTS[case]
    before = _tree(tmp_path)
    assert main(["export", str(old_run), "--format", format, "--out",
                 out.format(run=old_run, tmp=tmp_path)]) == 2
    error = _one_line_error(capsys)
    assert problem in error and "--out" in error, error
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("rate", ["inf", "nan", "1e9", "1e300", "0", "-1"])
def test_bad_export_rate_is_one_line(rate, old_run, tmp_path, capsys):
    before = _tree(tmp_path)
    assert main(["export", str(old_run), "--rate", rate]) == 2
    assert "--rate" in _one_line_error(capsys)
    assert _tree(tmp_path) == before


def test_an_export_too_large_for_memory_is_refused(old_run, tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "MAX_EXPORT_ROWS", 100)
    before = _tree(tmp_path)
    with pytest.raises(pipeline.MascotError, match=r"--rate 100 gives 404 rows"):
        pipeline.export_run(old_run, rate=100.0)  # 101 samples of 4 agents
    assert _tree(tmp_path) == before


def _drones(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_exports_replace_their_own_files_and_a_new_plan_removes_only_those(old_run, tmp_path,
                                                                           capsys):
    _user_files(old_run, tmp_path)
    run, user = str(old_run), tmp_path / "user"
    outside = user / "show.csv"
    (user / "empty").mkdir()
    for options in (["--out", f"{run}/mine/t.csv"], ["--out", f"{run}/new/deeper/t.csv"], [],
                    [], ["--format", "skybrush-json"], ["--out", str(outside)],
                    ["--out", str(outside)], ["--format", "skybrush-json", "--out",
                                              str(user / "empty")]):
        assert main(["export", run, *options]) == 0, options  # twice: its own files again
    # A drone file of an earlier export of more drones is replaced by this one's set.
    (old_run / "skybrush" / "drone_999.json").write_text("{}")
    assert main(["export", run, "--format", "skybrush-json", "--source", "plan"]) == 0
    drones = [f"drone_{k:03d}.json" for k in range(4)]
    assert _drones(old_run / "skybrush") == drones == _drones(user / "empty")
    section = json.loads((old_run / "report.json").read_text())["export"]
    assert section["files"] == ["mine/t.csv", "new/deeper/t.csv",
                                *(f"skybrush/{name}" for name in drones), "trajectories.csv"]
    assert section["folders"] == ["new", "new/deeper", "skybrush"]  # not mine/, not outside
    # A hand-edited report must not make clearing leave the run directory.
    report = json.loads((old_run / "report.json").read_text())
    report["export"]["files"] += ["..", "../user/data.csv", str(user / "data.csv"),
                                  "mine/../../file", "./trajectories.csv", "plan.npz"]
    report["export"]["folders"] += ["..", "../user", str(user), "mine"]
    report["render"]["files"] += ["../user/sky/readme.txt"]
    (old_run / "report.json").write_text(json.dumps(report))
    theirs = {key: value for key, value in _tree(tmp_path).items() if not key.startswith("run/")}
    assert main(["optimise", _toml(tmp_path, "other", OTHER), "--out", run, "--quiet"]) == 0
    assert {key: value for key, value in _tree(tmp_path).items()
            if not key.startswith("run/")} == {**theirs, "other.toml": _sha256(tmp_path /
                                                                              "other.toml")}
    assert sorted(_tree(old_run)) == ["mine", "mine/keep.txt", "plan.npz", "report.json",
                                      "scenario.toml"]
    capsys.readouterr()


def test_folders_an_export_creates_get_the_usual_mode(old_run, tmp_path, capsys):
    umask = os.umask(0o027)
    try:
        for out in (old_run / "skybrush", tmp_path / "shows" / "sky"):
            assert main(["export", str(old_run), "--format", "skybrush-json", "--out",
                         str(out)]) == 0
            assert (out.stat().st_mode & 0o777) == 0o750, out
        assert (tmp_path / "shows").stat().st_mode & 0o777 == 0o750
    finally:
        os.umask(umask)
    capsys.readouterr()


def test_only_recorded_paths_inside_the_run_directory_are_acted_on(tmp_path):
    (tmp_path / "run" / "sub").mkdir(parents=True)
    (tmp_path / "run" / "link").symlink_to(tmp_path)
    listed = ["ok.png", "sub/ok.csv", "..", "../x", str(tmp_path / "x"), "a/../b", "./a",
              "a//b", "sub/", "", 3, "link/x", "link"]
    assert rundir.recorded_paths(tmp_path / "run", {"files": listed}) == ["ok.png",
                                                                          "sub/ok.csv"]
    assert rundir.recorded_paths(tmp_path / "run", {"files": "ok.png"}) == []


def test_a_directory_locked_by_another_process_is_refused(old_run, tmp_path, capsys):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], "
         "os.O_RDONLY); fcntl.flock(fd, fcntl.LOCK_EX); print('locked', flush=True); "
         "time.sleep(120)", str(old_run)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = _snapshot(old_run)
        with mock.patch.object(pipeline, "solve", side_effect=AssertionError("solved")):
            assert main(["optimise", _toml(tmp_path, "other", OTHER), "--out", str(old_run),
                         "--quiet"]) == 2
        error = _one_line_error(capsys)
        assert "locked by another mascot-mj process" in error and str(old_run) in error
        assert main(["simulate", str(old_run)]) == 2
        assert "locked" in _one_line_error(capsys)
        assert _snapshot(old_run) == before
    finally:
        holder.kill()
        holder.wait()


def test_lock_nests_within_a_thread_only(tmp_path):
    with rundir.lock(tmp_path / "run") as outer, rundir.lock(outer) as inner:
        assert inner == outer
        refused = []

        def other_thread():
            try:
                with rundir.lock(outer):
                    pass
            except rundir.RunDirectoryBusy as error:
                refused.append(error)

        thread = threading.Thread(target=other_thread)
        thread.start()
        thread.join()
        assert len(refused) == 1
    with rundir.lock(tmp_path / "run"):  # released
        pass


def test_a_failed_first_stage_removes_the_directory_it_created(tmp_path, capsys):
    out = tmp_path / "new" / "run"
    with mock.patch.object(pipeline, "solve", side_effect=pipeline.MascotError("no")):
        assert main(["optimise", _toml(tmp_path, "small", SMALL), "--out", str(out)]) == 2
    assert not out.exists()
    capsys.readouterr()


def _bad_outs(tmp_path: Path) -> dict[str, tuple[str, str]]:
    (tmp_path / "file").write_text("x")
    return {"existing file": (str(tmp_path / "file"), "is not a directory"),
            "parent is a file": (str(tmp_path / "file" / "run"), "is a file"),
            "empty": ("", "empty path"),
            "unwritable place": ("/proc/mascot-mj-run", "not writable")}


@pytest.mark.parametrize("command", ["optimise", "run"])
@pytest.mark.parametrize("case", ["existing file", "parent is a file", "empty",
                                  "unwritable place"])
def test_bad_out_fails_before_the_solve(command, case, tmp_path, capsys):
    out, problem = _bad_outs(tmp_path)[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    with mock.patch.object(pipeline, "solve", side_effect=AssertionError("solved")):
        assert main([command, _toml(tmp_path, "small", SMALL), "--out", out, "--quiet"]) == 2
    assert problem in _one_line_error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == before + ["small.toml"]


def test_bad_model_out_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    for out in ("", str(tmp_path), str(tmp_path / "file" / "scene.xml")):
        assert main(["model", "split", "--out", out]) == 2
        _one_line_error(capsys)


BAD_VIDEO = {"--fps 0": ["--fps", "0"], "--fps -5": ["--fps", "-5"],
             "--fps nan": ["--fps", "nan"], "--fps inf": ["--fps", "inf"],
             "--fps 1e9": ["--fps", "1e9"], "--fps 1e-9": ["--fps", "1e-9"],
             "--fps 0.5": ["--fps", "0.5"], "--width 0": ["--width", "0"],
             "--width -640": ["--width", "-640"], "--width 641": ["--width", "641"],
             "--width 4000": ["--width", "4000"], "--height 2000": ["--height", "2000"],
             "--samples -1": ["--samples", "-1"], "--trail -1": ["--trail", "-1"],
             "--videos": ["--videos", "plan,film"]}


@pytest.mark.parametrize("option", BAD_VIDEO, ids=list(BAD_VIDEO))
def test_bad_render_option_fails_before_run_optimises(option, tmp_path, capsys):
    out = tmp_path / "run"
    with mock.patch.object(pipeline, "solve", side_effect=AssertionError("solved")):
        assert main(["run", _toml(tmp_path, "small", SMALL), "--out", str(out),
                     *BAD_VIDEO[option]]) == 2
    assert option.split()[0] in _one_line_error(capsys)
    assert not out.exists()


def test_render_option_limits_are_the_offscreen_buffer():
    width, height = resources.offscreen_buffer()
    assert (width, height) == (1920, 1080)  # models/arena.xml
    pipeline.VideoOptions(fps=schema.MAX_FPS, width=width, height=height)
    pipeline.VideoOptions(fps=schema.MIN_FPS)
    with pytest.raises(ValueError, match="--width"):
        pipeline.VideoOptions(width=width + 2)


@pytest.mark.parametrize("fps", ["0", "1e-9"])
def test_bad_render_option_on_render_leaves_the_directory_alone(fps, old_run, capsys):
    before = _snapshot(old_run)
    assert main(["render", str(old_run), "--fps", fps]) == 2
    assert "--fps" in _one_line_error(capsys)
    assert _snapshot(old_run) == before


def test_unreadable_or_nested_scenario_is_one_line(tmp_path, capsys):
    source = _toml(tmp_path, "small", SMALL)
    with mock.patch.object(Path, "read_text", side_effect=PermissionError(13, "Permission "
                                                                                "denied")):
        assert main(["optimise", source, "--out", str(tmp_path / "a")]) == 2
    assert "cannot be read (Permission denied)" in _one_line_error(capsys)
    (tmp_path / "folder.toml").mkdir()
    assert main(["optimise", str(tmp_path / "folder.toml"), "--out", str(tmp_path / "a")]) == 2
    assert "is a directory" in _one_line_error(capsys)
    depth = 5000
    (tmp_path / "deep.toml").write_text("a = " + "[" * depth + "1" + "]" * depth + "\n")
    assert main(["optimise", str(tmp_path / "deep.toml"), "--out", str(tmp_path / "a")]) == 2
    assert "nested too deeply" in _one_line_error(capsys)
    assert not (tmp_path / "a").exists()


def test_deferred_signals_arrive_after_the_block():
    arrived = []
    with pytest.raises(KeyboardInterrupt):
        with signals.deferred():
            os.kill(os.getpid(), signal.SIGINT)
            arrived.append("block finished")
    assert arrived == ["block finished"]
