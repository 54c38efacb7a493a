"""One case of a sweep, run where an executor puts it (a local process or a Dask worker).

A case runs the pipeline's stages into a private temporary run directory and returns its files
as bytes, so workers need no file system shared with the machine that started the sweep, and
only that machine writes the sweep's output folder.
"""

from __future__ import annotations

import multiprocessing
import shutil
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from mascot_mj import pipeline
from mascot_mj.scenario import resolve
from mascot_mj.sweep.spec import Case

#: The temporary run directory of the case this process is running (at most one per process
#: where the local executor runs cases; Dask worker threads may run several).
_running: list[Path] = []


def discard_running() -> None:
    """Remove the temporary run directories of the cases running here: a worker that is about to
    exit in the middle of a case calls this, since its ``with`` block will not finish."""
    for directory in list(_running):
        shutil.rmtree(directory, ignore_errors=True)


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
    directory = None
    try:
        with tempfile.TemporaryDirectory(prefix="mascot-case-") as temporary:
            directory = Path(temporary)
            _running.append(directory)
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
        if directory is not None and directory in _running:
            _running.remove(directory)
        torch.set_num_threads(threads)
