"""Benchmark: a 24-case sweep on 1 and 2 local worker processes and on a Dask LocalCluster.

The cases are ``pincer-congestion`` (25 agents) over 6 congestion weights x 4 kernel widths,
each optimised with the scenario's own cap (600 L-BFGS iterations, as a study's cases are) and
replayed in MuJoCo. Two sets of figures:

- *in process*: the wall time of the ``run_sweep`` call in this process, executor start-up
  included; the local executor's fork server (torch imported) is started by the first
  measurement and reused by the later ones, Dask's workers included;
- *command*: the wall time of the command a user runs, ``mascot-mj sweep FILE --out DIR
  --executor KIND --workers N --quiet``, each in a fresh process: interpreter start-up, imports,
  fork server and summary figure included, the same few seconds for every executor.

Targets: 2 workers at least 1.7x faster than 1; Dask LocalCluster (2 workers) within 10 % of
the local executor with 2 workers.

A control runs first: the same CPU-bound pure-Python loop in 1 process, then in 2 at once. Its
speed-up is what the machine allows at that moment (2.0 on two idle cores; less when other jobs
hold the cores), the ceiling against which the sweep's speed-up is to be read.

    python benchmarks/bench_sweep.py [--iterations 600] [--skip-dask]
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tomli_w
from record import Record

from mascot_mj.sweep.executors import make_executor
from mascot_mj.sweep.run import RESULTS_FILE, run_sweep
from mascot_mj.sweep.spec import sweep_from_document


def _sweep_document(iterations: int) -> dict:
    return {
        "scenario": "pincer-congestion",
        "stages": ["optimise", "simulate"],
        "metric": "simulation.agent_contacts",
        "overrides": {"optimiser.iterations": iterations},
        "grid": {"costs.congestion": [0.0, 0.5, 1.0, 2.0, 4.0, 8.0],
                 "costs.congestion_sigma": [0.05, 0.1, 0.15, 0.3]},
    }


def _spin(count: int) -> float:
    started = time.perf_counter()
    total = 0
    for i in range(count):
        total += i
    return time.perf_counter() - started


def _control(count: int = 20_000_000) -> float:
    """Speed-up of 2 busy-loop processes over 1: the parallelism the machine offers now."""
    one = _spin(count)
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, [count // 1000] * 2)  # start-up, not timed
        started = time.perf_counter()
        pool.map(_spin, [count, count])
        two = time.perf_counter() - started
    return 2 * one / two


def _timed_in_process(sweep, kind: str, workers: int, folder: Path) -> float:
    started = time.perf_counter()
    with make_executor(kind, workers=workers) as executor:
        outcome = run_sweep(sweep, folder / f"{kind}-{workers}", executor=executor,
                            progress=False)
    seconds = time.perf_counter() - started
    assert len(outcome.ok) == len(sweep.cases), outcome.failed
    return seconds


def _timed_command(sweep_file: Path, kind: str, workers: int, folder: Path, cases: int
                   ) -> float:
    out = folder / f"command-{kind}-{workers}"
    started = time.perf_counter()
    finished = subprocess.run([sys.executable, "-m", "mascot_mj", "sweep", str(sweep_file),
                               "--out", str(out), "--executor", kind, "--workers", str(workers),
                               "--quiet"], capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if finished.returncode:
        raise SystemExit(f"the {kind} sweep failed: {finished.stderr.strip()}")
    with (out / RESULTS_FILE).open() as results:
        statuses = [row["status"] for row in csv.DictReader(results)]
    assert statuses == ["ok"] * cases, statuses
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=600)
    parser.add_argument("--skip-dask", action="store_true")
    args = parser.parse_args()
    record = Record(__file__, __doc__)
    document = _sweep_document(args.iterations)
    sweep, _ = sweep_from_document(document, folder=Path.cwd())
    cases = len(sweep.cases)
    control = record.table("Control", [("2 processes / 1", ".2f")],
                           note="the work 2 busy-loop processes do in the time 1 does alone: "
                           "2.00 on two free cores")
    control.add(_control())
    runs = [("local", 1), ("local", 2)] + ([] if args.skip_dask else [("dask", 2)])
    with tempfile.TemporaryDirectory() as temporary:
        folder = Path(temporary)
        sweep_file = folder / "sweep.toml"
        sweep_file.write_text(tomli_w.dumps(document))
        for title, timed in (
                ("In process", lambda kind, n: _timed_in_process(sweep, kind, n, folder)),
                ("Command", lambda kind, n: _timed_command(sweep_file, kind, n, folder,
                                                           cases))):
            table = record.table(title, [
                ("executor", ""), ("workers", "d"), ("seconds", ".1f"),
                ("local 1 worker / this", ".2f"), ("this / local 2 workers", ".2f")],
                note=f"{cases} cases of pincer-congestion, {args.iterations} iterations each; "
                "targets: local 1 / local 2 at least 1.7, Dask / local 2 at most 1.10")
            seconds = {}
            for kind, workers in runs:
                seconds[kind, workers] = timed(kind, workers)
            for (kind, workers), value in seconds.items():
                table.add(kind, workers, value, seconds["local", 1] / value,
                          value / seconds["local", 2])
    record.write()


if __name__ == "__main__":
    main()
