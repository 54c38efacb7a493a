"""One case of a sweep, run where an executor puts it (a local process or a Dask worker).

A case runs the pipeline's stages into a private temporary run directory and returns its files
as bytes, so workers need no file system shared with the machine that started the sweep, and
only that machine writes the sweep's output folder.

A case holds its temporary run directory's lock (:func:`mascot_mj.rundir.lock`) while it runs:
the kernel releases it when the worker dies, even by SIGKILL, which runs no clean-up, so
:func:`remove_abandoned` (run before each case, and by the executors once their workers are
gone) can tell a dead case's folder from a live one's and remove it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import re
import shutil
import stat
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from mascot_mj import io, pipeline, rundir
from mascot_mj.errors import MascotError
from mascot_mj.scenario import resolve
from mascot_mj.sweep.spec import Case

#: The temporary run directory of the case this process is running (at most one per process
#: where the local executor runs cases; Dask worker threads may run several).
_running: list[Path] = []


CASE_PREFIX = "mascot-case-"
#: Names :func:`case_directory` gives: the prefix and ``tempfile``'s eight random characters.
CASE_FOLDER = re.compile(rf"^{CASE_PREFIX}[a-z0-9_]{{8}}$")


def discard_running() -> None:
    """Remove the temporary run directories of the cases running here: a worker that is about to
    exit in the middle of a case calls this, since its ``with`` block will not finish."""
    for directory in list(_running):
        shutil.rmtree(directory, ignore_errors=True)


@contextmanager
def case_directory() -> Iterator[Path]:
    """A new temporary run directory, ``TMPDIR/mascot-case-XXXXXXXX``, locked while the block
    runs and removed after it (see the module's notes on why it is locked)."""
    for _ in range(io.TEMPORARY_ATTEMPTS):
        directory = Path(tempfile.mkdtemp(prefix=CASE_PREFIX))
        with ExitStack() as held:
            try:
                held.enter_context(rundir.lock(directory, create=False))
            except (MascotError, OSError):  # busy or gone: remove_abandoned in another
                # process took it between mkdtemp and the lock
                shutil.rmtree(directory, ignore_errors=True)
                continue
            if not directory.is_dir():  # ... and removed it before the lock: ours is no folder
                continue
            _running.append(directory)
            try:
                yield directory
            finally:
                _running.remove(directory)
                shutil.rmtree(directory, ignore_errors=True)
            return
    raise MascotError(f"could not lock a temporary run directory in {tempfile.gettempdir()} "
                      f"after {io.TEMPORARY_ATTEMPTS} tries; set TMPDIR to a local folder")


def remove_abandoned(folder: str | os.PathLike | None = None) -> list[Path]:
    """Remove the temporary run directories of cases whose process died in the middle from
    ``folder`` (default: the temporary folder); return them.

    Only folders named as :func:`case_directory` names them (:data:`CASE_FOLDER`), owned by
    this user and locked by no process are removed. Call it outside a case: the lock a case
    holds in this thread would let it in (nested use).
    """
    removed = []
    for path in Path(folder or tempfile.gettempdir()).iterdir():
        if not CASE_FOLDER.match(path.name):
            continue
        with contextlib.suppress(MascotError, OSError):  # in use, or gone meanwhile
            info = path.lstat()
            if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid():
                continue
            with rundir.lock(path, create=False):
                shutil.rmtree(path)
            removed.append(path)
    return removed


def _quiet_bars() -> None:
    """In a worker process, give tqdm a plain thread lock (a case's bars are off anyway).

    Its default lock holds a named semaphore, which a worker stopped in the middle of a case
    (an interrupted sweep) never releases: the resource tracker would then warn of it on the
    terminal. The process that runs a sweep keeps tqdm's default.
    """
    if multiprocessing.parent_process() is not None:
        tqdm.set_lock(threading.RLock())


@dataclass
class CaseResult:
    """What a case produced: ``status`` ``"ok"`` or ``"failed"``; ``files`` maps each file's
    path relative to the run directory to its bytes; ``note`` says why videos are missing when
    they were asked for and could not be made."""

    case_id: str
    status: str
    wall_seconds: float
    files: dict[str, bytes] = field(default_factory=dict)
    error: str | None = None
    traceback: str | None = None
    note: str | None = None


def one_line(error: BaseException) -> str:
    """``"TypeName: message"`` on a single line."""
    message = " ".join(str(error).split())
    return f"{type(error).__name__}: {message}" if message else type(error).__name__


def run_case(case: Case, *, stages: tuple[str, ...], videos: bool = False) -> CaseResult:
    """Run ``stages`` of one case; an exception is caught and returned as a failed result.

    Runs with one torch thread, whatever the worker's default, so a case computes the same
    floating-point result on every executor and worker count.
    """
    _quiet_bars()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    started = time.perf_counter()
    try:
        remove_abandoned()  # what workers of an earlier case that were killed left here
        with case_directory() as directory:
            scenario = resolve(case.config, name=case.config["name"])
            pipeline.optimise(scenario, directory, progress=False)
            if "simulate" in stages:
                pipeline.replay_plan(directory)
            if "track" in stages:
                pipeline.track_plan(directory, progress=False)
            note = None
            if "render" in stages:
                outcome = pipeline.render_run(
                    directory, video=pipeline.VideoOptions() if videos else None, progress=False)
                note = outcome.video_error and f"videos skipped: {outcome.video_error}"
            files = {path.relative_to(directory).as_posix(): path.read_bytes()
                     for path in sorted(directory.rglob("*")) if path.is_file()}
        return CaseResult(case.id, "ok", time.perf_counter() - started, files, note=note)
    except Exception as error:  # noqa: BLE001 - any failure of one case is recorded, not raised
        return CaseResult(case.id, "failed", time.perf_counter() - started,
                          error=one_line(error), traceback=traceback.format_exc())
    finally:
        torch.set_num_threads(threads)
