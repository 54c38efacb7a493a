"""One case of a sweep, run where an executor puts it (a local process or a Dask worker).

A case runs the pipeline's stages into a private temporary run directory and returns its files
as bytes, so workers need no file system shared with the machine that started the sweep, and
only that machine writes the sweep's output folder.
"""

from __future__ import annotations

import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import torch

from mascot_mj import pipeline
from mascot_mj.scenario import resolve
from mascot_mj.sweep.spec import Case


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
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    started = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="mascot-case-") as temporary:
            directory = Path(temporary)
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
