"""Sweeps: validation before anything runs, executor-independent cases, resume, fault isolation."""

from __future__ import annotations

import csv
import dataclasses
import fcntl
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path
from unittest import mock

import pytest
import tomli_w
from conftest import BASE

from mascot_mj.cli import main
from mascot_mj.errors import ScenarioError
from mascot_mj.resources import shipped_scenarios, shipped_sweeps
from mascot_mj.scenario import resolve
from mascot_mj.sweep import case as case_module
from mascot_mj.sweep import run as sweep_run
from mascot_mj.sweep.executors import LocalExecutor, make_executor
from mascot_mj.sweep.spec import case_id, get_field, load_sweep, set_field

try:
    import distributed  # noqa: F401
    HAVE_DASK = True
except ImportError:
    HAVE_DASK = False
needs_dask = pytest.mark.skipif(not HAVE_DASK, reason="dask distributed is not installed "
                                "(pip install 'mascot-mj[dask]')")

#: A tiny deterministic problem: 4 agents, 10 steps, 4 Adam iterations.
TINY = {**BASE, "optimiser": {"method": "adam", "iterations": 4}}
GRID = {"costs.congestion": [0.0, 1.0], "costs.terminal_velocity": [1.0, 10.0]}


def _write_sweep(folder: Path, **fields) -> Path:
    """A sweep of the tiny scenario (a file beside it) with ``fields`` set or replaced."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tiny.toml").write_text(tomli_w.dumps(TINY))
    document = {"scenario": "tiny.toml", "stages": ["optimise", "simulate"],
                "metric": "simulation.terminal_shape_emd", "grid": GRID, **fields}
    document = {key: value for key, value in document.items() if value is not None}
    path = folder / "sweep.toml"
    path.write_text(tomli_w.dumps(document))
    return path


def _plans(out: Path) -> dict[str, bytes]:
    return {p.parent.name: p.read_bytes() for p in (out / "cases").glob("*/plan.npz")}


def _rows(out: Path) -> dict[str, dict]:
    with open(out / "results.csv", newline="") as handle:
        return {row["case"]: row for row in csv.DictReader(handle)}


def test_grid_cases_and_seeds_expand_in_order(tmp_path):
    path = _write_sweep(tmp_path, seeds=[3, 5], cases=[{"costs": {"congestion": 7.0}}])
    sweep, _ = load_sweep(path)
    grid = [(c, v) for c in (0.0, 1.0) for v in (1.0, 10.0)]
    expected = [{"costs.congestion": c, "costs.terminal_velocity": v, "seed": s}
                for c, v in grid for s in (3, 5)]
    expected += [{"costs.congestion": 7.0, "seed": s} for s in (3, 5)]
    assert [case.parameters for case in sweep.cases] == expected
    # Every case is the loader's resolved scenario with its parameters set.
    last = sweep.cases[-1].config
    assert (last["costs"]["congestion"], last["seed"]) == (7.0, 5)
    assert last["costs"]["terminal_velocity"] == resolve(TINY).config["costs"][
        "terminal_velocity"]
    assert sweep.swept == ("costs.congestion", "costs.terminal_velocity", "seed")
    ids = [case.id for case in sweep.cases]
    assert len(set(ids)) == len(ids)
    assert ids[0].startswith("congestion-0.0_terminal_velocity-1.0_seed-3_")


def test_case_id_is_stable_and_order_free():
    assert case_id({"a.x": 1, "b.y": [1, 2]}) == case_id({"b.y": [1, 2], "a.x": 1})
    assert case_id({"a.x": 1}) != case_id({"b.x": 1})  # same last name, other field
    assert case_id({"push.force": [3.0, 0.5]}).startswith("force-3.0+0.5_")


def test_set_field_reaches_into_lists_of_tables():
    document = {"disturbances": [{"kind": "push", "force": [1.0, 0.0]}]}
    set_field(document, "disturbances[0].force", [3.0, 0.0])
    set_field(document, "costs.congestion", 2.0)
    assert document == {"disturbances": [{"kind": "push", "force": [3.0, 0.0]}],
                        "costs": {"congestion": 2.0}}
    with pytest.raises(ScenarioError, match=r"disturbances\[1\].force: index 1 out of range"):
        set_field(document, "disturbances[1].force", [0.0, 0.0])
    assert get_field(document, "disturbances[0].force") == [3.0, 0.0]
    assert get_field(document, "disturbances[2].force") is None


def test_seeds_that_change_nothing_are_flagged(tmp_path):
    _, warnings = load_sweep(_write_sweep(tmp_path / "grid", seeds=[0, 1]))
    assert len(warnings) == 1 and warnings[0].startswith("seeds:")
    random_start = {"agents.start": {"layout": "random", "low": [-1.0, -1.0],
                                     "high": [1.0, 1.0]}}
    _, warnings = load_sweep(_write_sweep(tmp_path / "random", seeds=[0, 1],
                                          overrides=random_start))
    assert warnings == []


BAD_SWEEPS = {
    "unknown field": ({"grid": {"costs.congestoin": [1.0]}}, "costs.congestoin"),
    "empty list": ({"grid": {"costs.congestion": []}}, "grid.costs.congestion"),
    "wrong type": ({"grid": {"costs.congestion": [1.0, "high"]}}, "costs.congestion"),
    "invalid value": ({"grid": {"costs.congestion": [1.0, -2.0]}}, "case 1"),
    "unknown stage": ({"stages": ["optimise", "fly"]}, "stages"),
    "metric of a stage not run": ({"metric": "tracking.resolves"}, "metric"),
    "missing base": ({"scenario": "nowhere.toml"}, "scenario"),
}


@pytest.mark.parametrize("name", list(BAD_SWEEPS))
def test_bad_sweep_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, name):
    fields, named = BAD_SWEEPS[name]
    path = _write_sweep(tmp_path / "in", **fields)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and named in err, err
    assert not out.exists()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@needs_dask
def test_unreachable_scheduler_exits_2_naming_it(tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_free_port()}"
    out = tmp_path / "out"
    status = main(["sweep", str(_write_sweep(tmp_path)), "--out", str(out), "--scheduler",
                   address, "--scheduler-timeout", "2", "--quiet"])
    err = capsys.readouterr().err
    assert status == 2 and address in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_dask_executor_without_dask_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import now raises ImportError
    out = tmp_path / "out"
    status = main(["sweep", str(_write_sweep(tmp_path)), "--out", str(out), "--executor",
                   "dask", "--quiet"])
    err = capsys.readouterr().err
    assert status == 2 and "mascot-mj[dask]" in err and not out.exists(), err


@pytest.mark.slow
def test_outputs_do_not_depend_on_the_worker_count(tmp_path):
    sweep, _ = load_sweep(_write_sweep(tmp_path / "in"))
    plans = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        with LocalExecutor(workers=workers) as executor:
            outcome = sweep_run.run_sweep(sweep, out, executor=executor, progress=False)
        assert sorted(outcome.ok) == sorted(case.id for case in sweep.cases)
        plans.append(_plans(out))
    assert plans[0] == plans[1] and len(plans[0]) == 4
    # Bitwise equality means something only if the cases differ from one another.
    assert len(set(plans[0].values())) == 4
    rows = _rows(tmp_path / "w2")
    assert {row["status"] for row in rows.values()} == {"ok"}
    assert (tmp_path / "w2" / "summary.png").stat().st_size > 0
    assert float(rows[sweep.cases[0].id]["simulation.terminal_shape_emd"]) >= 0


@pytest.mark.slow
@needs_dask
def test_dask_executor_returns_each_item_its_own_result():
    """Items without a case id (any picklable argument) get their own task each: more items than
    worker threads, so submissions continue while earlier futures are retired."""
    with make_executor("dask", workers=2) as executor:
        results = dict(executor.map_unordered(abs, [-index for index in range(12)]))
    assert results == {-index: index for index in range(12)}


@pytest.mark.slow
@needs_dask
def test_dask_local_cluster_gives_the_same_plans_as_local_processes(tmp_path):
    path = _write_sweep(tmp_path / "in", grid={"costs.congestion": [0.0, 1.0]})
    sweep, _ = load_sweep(path)
    plans = []
    for kind in ("local", "dask"):
        out = tmp_path / kind
        with make_executor(kind, workers=2) as executor:
            sweep_run.run_sweep(sweep, out, executor=executor, progress=False)
        plans.append(_plans(out))
    assert plans[0] == plans[1] and len(set(plans[0].values())) == 2


@pytest.mark.slow
def test_resume_computes_exactly_the_missing_case(tmp_path, capsys):
    path = _write_sweep(tmp_path / "in")
    out = tmp_path / "out"
    arguments = ["sweep", str(path), "--out", str(out), "--workers", "2", "--quiet"]
    assert main(arguments) == 0
    first = sorted(p.name for p in (out / "cases").iterdir())
    assert len(first) == 4 and not [n for n in first if n.startswith(".")]
    # A marker in every case directory tells a kept directory from a recomputed one (inode
    # numbers cannot: the file system may hand the deleted directory's number to its successor).
    for name in first:
        (out / "cases" / name / "kept.marker").touch()
    missing = first[1]
    shutil.rmtree(out / "cases" / missing)
    capsys.readouterr()
    assert main(arguments) == 0
    assert "1 computed, 3 already complete, 0 failed" in capsys.readouterr().out
    assert sorted(p.name for p in (out / "cases").iterdir()) == first
    assert [n for n in first if not (out / "cases" / n / "kept.marker").exists()] == [missing]
    # --force recomputes every case; the resolved sweep was written beside them.
    assert main([*arguments, "--force"]) == 0
    assert "4 computed, 0 already complete" in capsys.readouterr().out
    assert load_sweep(out / "sweep.toml")[0].cases == load_sweep(path)[0].cases


@pytest.mark.slow
def test_changed_settings_recompute_the_cases_they_change(tmp_path, capsys):
    out = tmp_path / "out"
    grid = {"costs.congestion": [0.0, 1.0]}
    arguments = ["--out", str(out), "--workers", "1", "--quiet"]
    assert main(["sweep", str(_write_sweep(tmp_path / "a", grid=grid)), *arguments]) == 0
    changed = _write_sweep(tmp_path / "b", grid=grid,
                           overrides={"optimiser.iterations": 3})
    capsys.readouterr()
    assert main(["sweep", str(changed), *arguments]) == 0
    assert "2 computed, 0 already complete" in capsys.readouterr().out


def _sabotaged(sweep, index: int):
    """The sweep with case ``index`` given a config the loader rejects where it runs."""
    cases = list(sweep.cases)
    config = {**cases[index].config, "costs": {**cases[index].config["costs"],
                                               "congestion": -1.0}}
    cases[index] = dataclasses.replace(cases[index], config=config)
    return dataclasses.replace(sweep, cases=tuple(cases))


@pytest.mark.slow
def test_a_failing_case_is_recorded_and_the_others_go_on(tmp_path):
    sweep, _ = load_sweep(_write_sweep(tmp_path / "in"))
    broken = _sabotaged(sweep, 1)
    out = tmp_path / "out"
    with LocalExecutor(workers=2) as executor:
        outcome = sweep_run.run_sweep(broken, out, executor=executor, progress=False)
    failed = sweep.cases[1].id
    assert outcome.failed == [failed] and len(outcome.ok) == 3
    rows = _rows(out)
    assert rows[failed]["status"] == "failed"
    assert "costs.congestion: must be >= 0" in rows[failed]["error"]
    assert "Traceback" in (out / "errors" / f"{failed}.txt").read_text()
    assert not (out / "cases" / failed).exists()
    assert {rows[c.id]["status"] for c in sweep.cases if c.id != failed} == {"ok"}
    assert sweep_run.exit_status(outcome, strict=False) == 0
    assert sweep_run.exit_status(outcome, strict=True) == 1
    # Rerun with the case fixed: only it is computed, and its error file goes.
    with LocalExecutor(workers=1) as executor:
        outcome = sweep_run.run_sweep(sweep, out, executor=executor, progress=False)
    assert outcome.ok == [failed] and not (out / "errors" / f"{failed}.txt").exists()


def test_every_case_failing_is_a_failed_sweep(tmp_path):
    sweep, _ = load_sweep(_write_sweep(tmp_path / "in", grid={"costs.congestion": [0.0]}))
    with LocalExecutor(workers=1) as executor:
        outcome = sweep_run.run_sweep(_sabotaged(sweep, 0), tmp_path / "out",
                                      executor=executor, progress=False)
    assert sweep_run.exit_status(outcome, strict=False) == 1
    assert (tmp_path / "out" / "summary.png").is_file()


def test_shipped_study_validates_and_is_not_a_scenario():
    assert "congestion-contacts" in shipped_sweeps()
    assert "congestion-contacts" not in shipped_scenarios()
    sweep, warnings = load_sweep("congestion-contacts")
    assert warnings == []  # its seeds change the start layout
    assert sweep.metric == "simulation.agent_contacts" and sweep.seeds == (0, 1, 2)
    assert sweep.stages == ("optimise", "simulate") and len(sweep.cases) == 60


def _points_file(path: Path, points: list[list[float]]) -> None:
    path.write_text("\n".join(f"{x}, {y}" for x, y in points) + "\n")


def test_paths_are_relative_to_the_file_that_names_them(tmp_path, monkeypatch):
    """The base scenario's points_file is found beside it, a points_file the sweep sets beside
    the sweep file, whatever the working directory holds: cases carry the points themselves."""
    ring = [[0.0, 0.5], [0.5, 0.0], [0.0, -0.5], [-0.5, 0.0]]
    square = [[0.4, 0.4], [0.4, -0.4], [-0.4, -0.4], [-0.4, 0.4]]
    (tmp_path / "base").mkdir()
    _points_file(tmp_path / "base" / "pts.csv", ring)
    base = {**TINY, "terminal": {"shape": {"kind": "points-file", "points_file": "pts.csv"}}}
    (tmp_path / "base" / "scenario.toml").write_text(tomli_w.dumps(base))
    (tmp_path / "study").mkdir()
    _points_file(tmp_path / "study" / "square.csv", square)
    sweep_file = tmp_path / "study" / "sweep.toml"
    sweep_file.write_text(tomli_w.dumps({
        "scenario": "../base/scenario.toml", "stages": ["optimise"],
        "grid": {"terminal.shape.points_file": ["pts.csv", "square.csv"]},
        "cases": [{"costs.congestion": 1.0}]}))
    (tmp_path / "study" / "pts.csv").write_text("# the study's own pts.csv\n" + "\n".join(
        f"{x}, {y}" for x, y in square) + "\n")
    decoy = tmp_path / "elsewhere"
    decoy.mkdir()
    _points_file(decoy / "pts.csv", [[9.0, 9.0]] * 4)  # a file of the same name where we run
    monkeypatch.chdir(decoy)
    sweep, _ = load_sweep(sweep_file)
    shapes = [case.config["terminal"]["shape"] for case in sweep.cases]
    assert all(shape["kind"] == "points" for shape in shapes)  # no file needed where it runs
    assert [shape["points"] for shape in shapes] == [square, square, ring]
    assert sweep_run.run_case(sweep.cases[2], stages=("optimise",)).status == "ok"


def _sweep_cli(path: Path, out: Path | str, *options: str) -> list[str]:
    return ["sweep", str(path), "--out", str(out), "--workers", "1", "--quiet", *options]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


def test_a_run_directory_is_not_a_sweep_folder(tmp_path, capsys):
    run = tmp_path / "run"
    (tmp_path / "tiny.toml").write_text(tomli_w.dumps(TINY))
    assert main(["optimise", str(tmp_path / "tiny.toml"), "--out", str(run), "--quiet"]) == 0
    before = sorted(p.name for p in run.iterdir())
    capsys.readouterr()
    assert main(_sweep_cli(_write_sweep(tmp_path / "in"), run)) == 2
    assert "is a run directory (it holds plan.npz)" in _one_line(capsys)
    assert sorted(p.name for p in run.iterdir()) == before


def test_a_sweep_folder_another_process_holds_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    holder = os.open(out, os.O_RDONLY | os.O_DIRECTORY)  # as a running sweep holds it
    try:
        fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(_sweep_cli(_write_sweep(tmp_path / "in"), out)) == 2
    finally:
        os.close(holder)
    assert "is in use by another mascot-mj process" in _one_line(capsys)
    assert list(out.iterdir()) == []


BAD_OPTIONS = {
    "port out of range": (["--scheduler", "tcp://127.0.0.1:99999"], "--scheduler"),
    "no port": (["--scheduler", "tcp://127.0.0.1"], "--scheduler"),
    "port not a number": (["--scheduler", "tcp://127.0.0.1:x86"], "--scheduler"),
    "negative timeout": (["--scheduler-timeout", "-1"], "--scheduler-timeout"),
    "zero timeout": (["--scheduler-timeout", "0"], "--scheduler-timeout"),
    "NaN timeout": (["--scheduler-timeout", "nan"], "--scheduler-timeout"),
    "infinite timeout": (["--scheduler-timeout", "inf"], "--scheduler-timeout"),
    "huge timeout": (["--scheduler-timeout", "1e9"], "--scheduler-timeout"),
}


@pytest.mark.parametrize("name", list(BAD_OPTIONS))
def test_bad_scheduler_options_exit_2_with_one_line(tmp_path, capsys, name):
    options, named = BAD_OPTIONS[name]
    if "--scheduler" not in options:  # a reachable-looking scheduler: only the timeout is bad
        options = [*options, "--scheduler", f"tcp://127.0.0.1:{_free_port()}"]
    path, out = _write_sweep(tmp_path / "in"), tmp_path / "out"
    arguments = [a for a in _sweep_cli(path, out, *options) if a not in ("--workers", "1")]
    assert main(arguments) == 2
    assert named in _one_line(capsys)
    assert not out.exists()


def _unreadable(path: Path):
    """Reading ``path`` fails as for a file without read permission (the tests run as root)."""
    read_text = Path.read_text

    def read(self, *args, **kwargs):
        if self == path:
            raise PermissionError(13, "Permission denied")
        return read_text(self, *args, **kwargs)
    return mock.patch.object(Path, "read_text", read)


@pytest.mark.parametrize("problem", ["sweep binary", "sweep unreadable", "sweep a folder",
                                     "base binary", "base unreadable"])
def test_an_unusable_sweep_or_base_file_exits_2_with_one_line(tmp_path, capsys, problem):
    path, out = _write_sweep(tmp_path / "in"), tmp_path / "out"
    target = path if problem.startswith("sweep") else tmp_path / "in" / "tiny.toml"
    if problem.endswith("binary"):
        target.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    if problem.endswith("folder"):
        target.unlink()
        target.mkdir()
    with _unreadable(target if problem.endswith("unreadable") else None):
        assert main(_sweep_cli(path, out)) == 2
    err = _one_line(capsys)
    assert str(target) in err and not out.exists()
    assert {"binary": "not a text file", "unreadable": "cannot be read (Permission denied)",
            "folder": "is a directory"}[problem.split()[-1]] in err


@pytest.mark.parametrize("where", ["a file", "under a file", "empty", "unwritable"])
def test_an_unusable_out_exits_2_with_one_line(tmp_path, capsys, where):
    (tmp_path / "file").write_text("not a folder")
    out = {"a file": tmp_path / "file", "under a file": tmp_path / "file" / "out",
           "empty": "", "unwritable": tmp_path / "locked" / "out"}[where]
    (tmp_path / "locked").mkdir()
    mkstemp = tempfile.mkstemp

    def refuse(*args, dir=None, **kwargs):
        if dir is not None and Path(dir) == tmp_path / "locked":
            raise PermissionError(13, "Permission denied")
        return mkstemp(*args, dir=dir, **kwargs)

    with mock.patch.object(tempfile, "mkstemp", refuse):
        assert main(_sweep_cli(_write_sweep(tmp_path / "in"), out)) == 2
    err = _one_line(capsys)
    assert "--out" in err or "sweep folder" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "in", "locked"]
    assert list((tmp_path / "locked").iterdir()) == []


def test_only_abandoned_case_folders_are_removed(tmp_path, monkeypatch):
    """A case folder whose lock no process holds is a killed worker's: removed, with what it
    holds, before the next case runs. A locked one (a live case), one of another name, a
    file, and a link (and what it points to) are kept."""
    tmp = tmp_path / "tmp"
    (tmp / "mascot-case-dead0001" / "sub").mkdir(parents=True)
    (tmp / "mascot-case-dead0001" / "sub" / "plan.npz").write_bytes(b"partial")
    for name in ("mascot-case-live0001", "mascot-case-mine", "elsewhere"):
        (tmp / name).mkdir()
    (tmp / "elsewhere" / "keep.txt").write_text("mine")
    (tmp / "mascot-case-link0001").symlink_to(tmp / "elsewhere")
    (tmp / "mascot-case-file0001").write_text("a file")
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], "
         "os.O_RDONLY); fcntl.flock(fd, fcntl.LOCK_EX); print('locked', flush=True); "
         "time.sleep(60)", str(tmp / "mascot-case-live0001")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        kept = sorted(p.name for p in tmp.iterdir() if p.name != "mascot-case-dead0001")
        assert case_module.remove_abandoned(tmp) == [tmp / "mascot-case-dead0001"]
        assert sorted(p.name for p in tmp.iterdir()) == kept
        assert (tmp / "elsewhere" / "keep.txt").read_text() == "mine"
        # A case removes what an earlier one left, and its own folder (a case that fails at
        # once, with its folder made: a solve would only take longer).
        (tmp / "mascot-case-dead0002").mkdir()
        monkeypatch.setattr(tempfile, "tempdir", str(tmp))
        sweep, _ = load_sweep(_write_sweep(tmp_path / "in", grid={"costs.congestion": [0.0]}))
        seen = []

        def resolve_seeing(*args, **kwargs):
            seen.extend(p.name for p in tmp.glob("mascot-case-*"))
            return resolve(*args, **kwargs)

        with mock.patch.object(case_module, "resolve", resolve_seeing):
            result = sweep_run.run_case(_sabotaged(sweep, 0).cases[0], stages=("optimise",))
        assert result.status == "failed" and "congestion" in result.error
        assert "mascot-case-dead0002" not in seen  # removed before the case began
        assert len(set(seen) - set(kept)) == 1  # its own folder, while it ran
        assert sorted(p.name for p in tmp.iterdir()) == kept
    finally:
        holder.kill()
        holder.wait()
