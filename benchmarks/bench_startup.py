"""Benchmark: a whole ``mascot-mj`` process against a baseline revision, in the same run.

Each measurement is a fresh interpreter running one command (by default ``optimise
circle-in-circle``, so start-up, imports, loading, the solve and writing the run directory all
count), with the package of either this checkout or ``--baseline`` (a checkout of another
revision, e.g. ``git worktree add /tmp/base v0.1.0``) first on ``PYTHONPATH``. The two take
turns, so a change in the machine's load falls on both; the figures are medians of wall-clock
seconds and their ratio.

    python benchmarks/bench_startup.py --baseline /tmp/base [--repeats 7]
        [--command optimise circle-in-circle]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from record import Record, describe

HERE = Path(__file__).resolve().parents[1]


def timed(checkout: Path, command: list[str]) -> float:
    """Seconds of one ``python -m mascot_mj COMMAND --out TMP --quiet`` with ``checkout``'s
    package, one torch thread."""
    with tempfile.TemporaryDirectory() as out:
        environment = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1"}
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mascot_mj", *command, "--out", f"{out}/run",
                        "--quiet"], check=True, env=environment, cwd=out,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True,
                        help="checkout of the baseline revision")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--command", nargs="+", default=["optimise", "circle-in-circle"])
    args = parser.parse_args()
    if not (args.baseline / "mascot_mj" / "__init__.py").is_file():
        parser.error(f"--baseline {args.baseline}: not a mascot-mj checkout")
    record = Record(__file__, __doc__)
    checkouts = {"baseline": args.baseline.resolve(), "this": HERE}
    seconds: dict[str, list[float]] = {name: [] for name in checkouts}
    for checkout in checkouts.values():  # warm the file cache for both, untimed
        timed(checkout, args.command)
    for _ in range(args.repeats):
        for name, checkout in checkouts.items():
            seconds[name].append(timed(checkout, args.command))
    table = record.table("Whole process", [
        ("checkout", "", 8), ("commit", "", 18), ("median (s)", ".3f"), ("min (s)", ".3f"),
        ("max (s)", ".3f"), ("this / baseline", ".3f")],
        note=f"`mascot-mj {' '.join(args.command)}`, median of {args.repeats} fresh processes, "
        "one torch thread, the two checkouts taking turns")
    baseline = statistics.median(seconds["baseline"])
    for name, values in seconds.items():
        median = statistics.median(values)
        table.add(name, describe(checkouts[name]), median, min(values), max(values),
                  median / baseline)
    record.write()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
