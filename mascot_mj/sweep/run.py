"""Run a sweep into a folder: resumable, fault-isolated, with results.csv and summary.png.

Layout of ``DIR``::

    sweep.toml            the resolved sweep (rerun it to reproduce every case)
    cases/<case-id>/      one normal run directory per finished case, plus case.json
    errors/<case-id>.txt  the traceback of each case that failed in the latest run
    results.csv           one row per case: parameters, report figures, wall time, status
    summary.png           the sweep's metric against the swept fields

A case is written into a hidden temporary folder beside its final place and renamed into place
whole, so an interrupted sweep leaves only complete case directories; a rerun skips them. The
sweep holds ``DIR``'s lock (:func:`mascot_mj.rundir.lock`) throughout, so two sweeps never write
one folder, and refuses a run directory as ``DIR``.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import io as textio
import json
import os
import shutil
import sys
import uuid
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from mascot_mj import io, rundir
from mascot_mj.errors import MascotError
from mascot_mj.sweep import executors
from mascot_mj.sweep.case import CaseResult, one_line, run_case
from mascot_mj.sweep.spec import Case, Sweep, get_field

CASES = "cases"
ERRORS = "errors"
SWEEP_FILE = "sweep.toml"
RESULTS_FILE = "results.csv"
SUMMARY_FILE = "summary.png"
CASE_FILE = "case.json"
REPORT_SECTIONS = ("plan", "simulation", "tracking")
#: Files of a run directory (``mascot-mj optimise`` writes them): a folder holding one is not a
#: sweep folder, and a sweep's files would mix with the run's.
RUN_FILES = (rundir.PLAN_FILE, io.SCENARIO_FILE, io.REPORT_FILE)
_PARTIAL = ".partial-"


@dataclass
class SweepOutcome:
    """How a sweep went: the ids of the cases in each state after this run."""

    ok: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    pending: list[str] = field(default_factory=list)

    @property
    def ran(self) -> list[str]:
        """Cases computed in this run (successfully or not)."""
        return self.ok + self.failed


def check_folder(out: str | os.PathLike) -> Path:
    """Check, creating nothing, that ``out`` can be a sweep folder; one-line errors.

    Refused: what :func:`~mascot_mj.rundir.check_writable` refuses, and a run directory.
    """
    path = rundir.check_writable(out, kind="sweep folder")
    held = [name for name in RUN_FILES if (path / name).exists()]
    if held:
        raise MascotError(f"--out {path} is a run directory (it holds {held[0]}), not a sweep "
                          "folder; give a new folder or one mascot-mj sweep wrote")
    return path


@contextmanager
def locked(out: str | os.PathLike) -> Iterator[Path]:
    """Hold the sweep folder's lock (:func:`mascot_mj.rundir.lock`; the folder is checked by
    :func:`check_folder` and created) for the block; nested use in one thread is allowed.

    Raises
    ------
    MascotError
        When another process (or thread) holds it.
    """
    path = check_folder(out)
    with ExitStack() as stack:
        try:
            path = stack.enter_context(rundir.lock(path))
        except rundir.RunDirectoryBusy:
            raise MascotError(f"sweep folder {path} is in use by another mascot-mj process "
                              "(flock on the folder); wait for it to finish or give another "
                              "--out") from None
        yield path


def exit_status(outcome: SweepOutcome, *, strict: bool) -> int:
    """1 when a case failed and ``strict``, or when every case that ran failed; else 0."""
    if outcome.failed and (strict or not (outcome.ok or outcome.skipped)):
        return 1
    return 0


def config_digest(case: Case, sweep: Sweep) -> str:
    """Hash of what a case's outputs depend on: its resolved scenario, stages and videos."""
    text = json.dumps([case.config, list(sweep.stages), sweep.videos], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _is_complete(directory: Path, digest: str) -> bool:
    try:
        record = json.loads((directory / CASE_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return record.get("digest") == digest and record.get("status") == "ok"


def _remove_leftovers(cases: Path) -> None:
    """Temporary case folders of an earlier sweep that was killed before renaming them."""
    for path in cases.glob(f".*{_PARTIAL}*"):
        shutil.rmtree(path, ignore_errors=True)


def _hidden_folder(cases: Path, case: Case, kind: str) -> Path:
    folder = cases / f".{case.id}{_PARTIAL}{kind}{uuid.uuid4().hex[:8]}"
    folder.mkdir()
    return folder


def _commit_case(cases: Path, case: Case, result: CaseResult, digest: str) -> None:
    """Write a finished case into a temporary folder and rename it into place."""
    temporary = _hidden_folder(cases, case, "new-")
    try:
        for name, content in result.files.items():
            target = temporary / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(content)
        record = {"id": case.id, "index": case.index, "parameters": case.parameters,
                  "status": result.status, "wall_seconds": result.wall_seconds,
                  "note": result.note, "digest": digest}
        (temporary / CASE_FILE).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
        final = cases / case.id
        if final.exists():
            # The old directory is moved aside first: at every instant the case either has a
            # whole directory or none.
            old = _hidden_folder(cases, case, "old-")
            os.replace(final, old / case.id)
            os.replace(temporary, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(temporary, final)
    finally:
        if temporary.exists():
            shutil.rmtree(temporary, ignore_errors=True)


def _flat(section: dict, prefix: str) -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in section.items():
        name = f"{prefix}.{key}"
        if isinstance(value, dict):
            flat.update(_flat(value, name))
        else:
            flat[name] = json.dumps(value) if isinstance(value, list) else value
    return flat


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    return json.dumps(value) if isinstance(value, (list, dict)) else value


def case_rows(sweep: Sweep, out: Path, failures: dict[str, CaseResult]) -> list[dict[str, Any]]:
    """One row per case of the sweep, from its directory, its failure, or neither (pending)."""
    rows = []
    for case in sweep.cases:
        row: dict[str, Any] = {"case": case.id, "index": case.index}
        row.update({name: _cell(get_field(case.config, name)) for name in sweep.swept})
        directory = out / CASES / case.id
        failure = failures.get(case.id)
        if failure is not None:
            row.update(status="failed", error=failure.error,
                       wall_seconds=round(failure.wall_seconds, 3))
        elif _is_complete(directory, config_digest(case, sweep)):
            record = json.loads((directory / CASE_FILE).read_text(encoding="utf-8"))
            report = io.read_report(directory)
            row.update(status="ok", error=record.get("note") or "",
                       wall_seconds=round(record["wall_seconds"], 3))
            for section in REPORT_SECTIONS:
                row.update(_flat(report.get(section, {}), section))
        else:
            row.update(status="pending", error="", wall_seconds="")
        rows.append(row)
    return rows


def write_results(path: Path, rows: list[dict[str, Any]]) -> None:
    """results.csv: a column for every key any row has, in first-seen order."""
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    buffer = textio.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    io.write_text(path, buffer.getvalue())


def _log_line(done: int, total: int, case: Case, result: CaseResult) -> str:
    status = (f"ok in {result.wall_seconds:.1f} s" if result.status == "ok" else
              f"FAILED after {result.wall_seconds:.1f} s: {result.error}")
    return f"[{done}/{total}] {case.id}: {status}"


def run_sweep(sweep: Sweep, out: str | Path, *, executor, force: bool = False,
              progress: bool = True, echo: Callable[[str], None] | None = None
              ) -> SweepOutcome:
    """Run every case of ``sweep`` not already complete in ``out`` on ``executor``.

    Parameters
    ----------
    sweep : Sweep
        From :func:`mascot_mj.sweep.spec.load_sweep`.
    out : path
        Sweep folder; created if needed, locked while the sweep runs (see
        :func:`check_folder` for what is refused).
    executor
        From :func:`mascot_mj.sweep.executors.make_executor`, any registered executor, or any
        ``concurrent.futures.Executor``-like object (``submit``; Dask's
        ``Client.get_executor()``), which runs the cases as submitted.
    force : bool
        Recompute complete cases too.
    progress : bool
        A tqdm bar over cases on a terminal; elsewhere one line per finished case (``echo``,
        default standard error).
    """
    echo = echo or (lambda line: print(line, file=sys.stderr))
    executor = executors.as_sweep_executor(executor)
    with locked(out) as out:
        return _run_locked(sweep, out, executor=executor, force=force, progress=progress,
                           echo=echo)


def _run_locked(sweep: Sweep, out: Path, *, executor, force: bool, progress: bool,
                echo: Callable[[str], None]) -> SweepOutcome:
    """:func:`run_sweep` in ``out``, whose lock is held."""
    cases_dir = out / CASES
    cases_dir.mkdir(exist_ok=True)
    _remove_leftovers(cases_dir)
    io.write_toml(out / SWEEP_FILE, sweep.document())
    outcome = SweepOutcome()
    digests = {case.id: config_digest(case, sweep) for case in sweep.cases}
    todo = []
    for case in sweep.cases:
        if not force and _is_complete(cases_dir / case.id, digests[case.id]):
            outcome.skipped.append(case.id)
        else:
            todo.append(case)
    outcome.pending = [case.id for case in todo]
    failures: dict[str, CaseResult] = {}
    function = functools.partial(run_case, stages=sweep.stages, videos=sweep.videos)
    bar = tqdm(total=len(todo), desc="sweep", unit="case", disable=None if progress else True)
    try:
        for done, (case, result) in enumerate(executor.map_unordered(function, todo), 1):
            if isinstance(result, BaseException):
                result = CaseResult(case.id, "failed", 0.0, error=one_line(result),
                                    traceback=one_line(result) + "\n")
            outcome.pending.remove(case.id)
            error_file = out / ERRORS / f"{case.id}.txt"
            if result.status == "ok":
                _commit_case(cases_dir, case, result, digests[case.id])
                error_file.unlink(missing_ok=True)
                outcome.ok.append(case.id)
            else:
                io.write_text(error_file, result.traceback or result.error or "")
                failures[case.id] = result
                outcome.failed.append(case.id)
            bar.update()
            if bar.disable and progress:
                echo(_log_line(done, len(todo), case, result))
    finally:
        bar.close()
        rows = case_rows(sweep, out, failures)
        write_results(out / RESULTS_FILE, rows)
    from mascot_mj.sweep.summary import summary_png  # matplotlib only once results exist

    summary_png(sweep, rows, out / SUMMARY_FILE)
    return outcome
