"""Benchmark: MuJoCo replay speed on two MuJoCo releases, measured in the same run.

Each release is installed once (``pip install --target``, no dependencies: the rest comes from
the running environment) under ``--cache``, and every measurement runs in a fresh interpreter
with that folder first on ``PYTHONPATH``, the releases taking turns so that a change in the
machine's load falls on both. A replay steps the scenario's full scene (contacts and obstacles
on) under the controls of the straight-line baseline (:mod:`mascot_mj.show.baseline`), so
agents meet where their lines cross; the figure is wall-clock microseconds per physics step,
the median over ``--repeats`` replays.

    python benchmarks/bench_mujoco_releases.py [--releases 4.0.1 4.1.0] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from record import Record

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
    parser.add_argument("--cache", type=Path,
                        default=Path(tempfile.gettempdir()) / "mascot-mj-mujoco-releases")
    args = parser.parse_args()
    folders = {release: install(release, args.cache) for release in args.releases}
    old, new = args.releases
    record = Record(__file__, __doc__)
    table = record.table("Microseconds per physics step", [
        ("scenario", "", 24), (f"mujoco {old}", ".1f"), (f"mujoco {new}", ".1f"),
        (f"{old} / {new}", ".2f")], note=f"median of {args.repeats} replays, each in a fresh "
        "interpreter, the releases taking turns; straight-line baseline controls, contacts on")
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
            table.add(name, medians[old], medians[new], medians[old] / medians[new])
    record.write()


if __name__ == "__main__":
    main()
