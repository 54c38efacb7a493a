"""Benchmark: MuJoCo replay speed on two MuJoCo releases, measured in the same run.

Each release is installed once (``pip install --target``, no dependencies: the rest comes from
the running environment) under ``--cache``, and every measurement runs in a fresh interpreter
with that folder first on ``PYTHONPATH``, the releases taking turns so that a change in the
machine's load falls on both. A replay steps the scenario's full scene (contacts and obstacles
on) under the controls of the straight-line baseline (:mod:`mascot_mj.show.baseline`), so
agents meet where their lines cross; the figure is wall-clock microseconds per physics step,
the median over ``--repeats`` replays.

    python benchmarks/bench_mujoco_releases.py [--releases 4.0.1 4.1.0] [--repeats 3]
        [--json benchmarks/results/mujoco_releases.json]

``--json`` writes the figures with the command, commit, machine and date they were measured on.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mascot_mj.scenario import load_scenario
from mascot_mj.show.baseline import baseline_controls

SCENARIOS = ("pincer-hidden-obstacle", "show-100", "pincer-1000")
RELEASES = ("4.0.1", "4.1.0")
#: The distributions one MuJoCo release consists of (4.x splits the bindings from the studio).
DISTRIBUTIONS = ("mujoco", "mujoco-core", "mujoco-studio")

#: Replays ``scenario`` under ``controls.npy`` on its compiled scene (building it is not timed)
#: and prints the mujoco version and us per step.
CHILD = """
import json, sys, time
import mujoco
import numpy as np
from mascot_mj.physics.scene import compile_scene
from mascot_mj.physics.simulate import replay
from mascot_mj.scenario import load_scenario
scenario = load_scenario(sys.argv[1])
controls = np.load(sys.argv[2])
model = compile_scene(scenario)
started = time.perf_counter()
replay(scenario, controls, model=model)
elapsed = time.perf_counter() - started
steps = controls.shape[0] * scenario.horizon.substeps
print(json.dumps({"version": mujoco.__version__, "us_per_step": elapsed / steps * 1e6}))
"""


def install(release: str, cache: Path) -> Path:
    """The folder holding MuJoCo ``release``, installed there on first use."""
    folder = cache / f"mujoco-{release}"
    if not (folder / "mujoco").is_dir():
        pins = [f"{name}=={release}" for name in DISTRIBUTIONS]
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                        "--target", str(folder), *pins], check=True)
    return folder


def measure(folder: Path, scenario: str, controls: Path) -> dict:
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(folder), os.environ.get("PYTHONPATH", "")]), "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-c", CHILD, scenario, str(controls)],
                            env=environment, capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--releases", nargs=2, default=RELEASES, metavar="VERSION")
    parser.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    parser.add_argument("--cache", type=Path,
                        default=Path(tempfile.gettempdir()) / "mascot-mj-mujoco-releases")
    args = parser.parse_args()
    folders = {release: install(release, args.cache) for release in args.releases}
    old, new = args.releases
    print(f"microseconds per physics step, median of {args.repeats} replays "
          f"(straight-line baseline controls, contacts on)")
    print(f"{'scenario':24s} {old:>10s} {new:>10s} {old + ' / ' + new:>16s}")
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for name in args.scenarios:
            controls = Path(scratch) / f"{name}.npy"
            np.save(controls, baseline_controls(load_scenario(name)))
            times = {release: [] for release in args.releases}
            for _ in range(args.repeats):
                for release, folder in folders.items():
                    figure = measure(folder, name, controls)
                    if figure["version"] != release:
                        raise SystemExit(f"asked for mujoco {release}, loaded "
                                         f"{figure['version']}")
                    times[release].append(figure["us_per_step"])
            medians = {release: statistics.median(values) for release, values in times.items()}
            print(f"{name:24s} {medians[old]:10.1f} {medians[new]:10.1f} "
                  f"{medians[old] / medians[new]:15.2f}x")
            rows.append({"scenario": name, "us_per_step": medians, "samples": times})
    if args.json:
        write_record(args.json, rows, repeats=args.repeats)


def write_record(path: Path, rows: list[dict], *, repeats: int) -> None:
    """The figures with what they were measured on, as JSON."""
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip() or None
    record = {"benchmark": Path(__file__).name, "command": " ".join(sys.argv),
              "commit": commit, "date": datetime.datetime.now(datetime.UTC).isoformat(
                  timespec="seconds"),
              "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                          "python": platform.python_version(),
                          "load_average": list(os.getloadavg())},
              "repeats": repeats, "rows": rows}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
