"""The record every benchmark writes: its tables and what they were measured on.

A script makes one :class:`Record`, adds its tables with :meth:`Record.table` and their rows
with :meth:`Table.add` (each row is printed as it is added, so a long run shows its progress),
then calls :meth:`Record.write`, which writes ``benchmarks/results/<name>.json``: the
benchmark, its description (the first paragraph of the script's docstring), the command, the
commit, the date, the machine, the versions of the packages that set the speed, the run's wall
time and the tables. ``docs/benchmark_tables.py`` renders these files for the documentation.

Cells hold numbers, strings, booleans or ``None`` (no figure). A column's ``format`` is a Python
format specification (``".3f"``) applied when a cell is printed or rendered; a column with a
format holds figures (aligned right), one without holds words.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
REPOSITORY = RESULTS.parents[1]
#: Distributions whose versions set the figures; those not installed are left out.
VERSIONS = ("mascot-mj", "torch", "mujoco", "pot", "numpy", "scipy", "lapx", "geomloss",
            "dask", "distributed", "mediapy")
#: Environment variables that change the figures (thread counts, allocator, renderer).
ENVIRONMENT = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "MUJOCO_GL", "MALLOC_MMAP_THRESHOLD_",
               "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")


def cell(value, format_spec: str = "") -> str:
    """The text of one cell: ``value`` formatted by ``format_spec``; ``None`` is blank."""
    if value is None:
        return ""
    if not format_spec or isinstance(value, bool | str):
        return str(value)
    return format(value, format_spec)


@dataclass
class Column:
    """One column: its name, the format specification of its cells and, for printing only,
    its least width in characters."""

    name: str
    format: str = ""
    width: int = 0

    def pad(self, text: str) -> str:
        """``text`` padded to the column's width: figures to the right, words to the left."""
        if self.format:
            return text.rjust(max(self.width, len(self.name), 8))
        return text.ljust(max(self.width, len(self.name)))

    def as_json(self) -> dict:
        return {"name": self.name, "format": self.format}


class Table:
    """A titled table of figures; prints its title and header when made, each row when added.

    Parameters
    ----------
    title : str
        A short title.
    columns : list of tuple
        ``(name, format)`` or ``(name, format, width)`` for each column.
    note : str, optional
        What the figures are and how they were measured, in Markdown.
    """

    def __init__(self, title: str, columns: list[tuple], note: str = ""):
        self.title, self.note = title, note
        self.columns = [Column(*column) for column in columns]
        self.rows: list[list] = []
        print(f"\n{title}" + (f" ({note})" if note else ""))
        print(" ".join(column.pad(column.name) for column in self.columns), flush=True)

    def add(self, *values) -> None:
        """Append one row of ``values``, one per column, and print it."""
        if len(values) != len(self.columns):
            raise ValueError(f"{self.title}: {len(values)} values for "
                             f"{len(self.columns)} columns")
        self.rows.append(list(values))
        print(" ".join(column.pad(cell(value, column.format))
                       for value, column in zip(values, self.columns, strict=True)), flush=True)

    def remark(self, text: str) -> None:
        """Print ``text`` and append it to the note (a row that could not be measured)."""
        print(text, flush=True)
        self.note = f"{self.note}; {text}" if self.note else text

    def as_json(self) -> dict:
        return {"title": self.title, "columns": [column.as_json() for column in self.columns],
                "rows": self.rows, "note": self.note}


def _git(*arguments: str, folder: Path = REPOSITORY) -> str:
    result = subprocess.run(["git", "-C", str(folder), *arguments], capture_output=True,
                            text=True, check=False)
    return result.stdout.strip() if result.returncode == 0 else ""


def revision(folder: Path = REPOSITORY) -> str | None:
    """The commit checked out in ``folder`` (``None`` outside a git checkout)."""
    return _git("rev-parse", "HEAD", folder=folder) or None


def describe(folder: Path) -> str | None:
    """The commit checked out in ``folder``, abbreviated, ``-dirty`` appended when tracked files
    have uncommitted changes (``None`` outside a git checkout)."""
    return _git("describe", "--always", "--dirty", "--abbrev=12", folder=folder) or None


def _cpu_model() -> str | None:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or None
    return next((line.split(":", 1)[1].strip() for line in lines
                 if line.startswith("model name")), None)


def _memory_gb() -> float | None:
    try:
        lines = Path("/proc/meminfo").read_text().splitlines()
    except OSError:
        return None
    kilobytes = next((int(line.split()[1]) for line in lines if line.startswith("MemTotal:")),
                     None)
    return None if kilobytes is None else round(kilobytes / 2 ** 20, 1)


def machine() -> dict:
    """The platform, CPU model, logical cores, memory (GiB) and load average (1, 5 and 15
    minutes) of this machine."""
    return {"platform": platform.platform(), "cpu": _cpu_model(), "logical_cores": os.cpu_count(),
            "memory_gb": _memory_gb(),
            "load_average": [round(load, 2) for load in os.getloadavg()]}


def versions() -> dict[str, str]:
    """The installed version of each distribution in :data:`VERSIONS`."""
    found = {}
    for name in VERSIONS:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return found


def _description(docstring: str) -> str:
    """The first paragraph of a benchmark's docstring, on one line, without "Benchmark: "."""
    first = " ".join(docstring.strip().split("\n\n", 1)[0].split())
    return first.removeprefix("Benchmark: ")


def _plain(value):
    """A numpy scalar as the Python number it holds (for ``json.dumps``)."""
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not a figure")


def dumps(value, indent: str = "") -> str:
    """``value`` as JSON, a list or object of scalars on one line (a table row, a column), so
    that a changed figure changes one line of the file."""
    items = value.values() if isinstance(value, dict) else value
    if not isinstance(value, dict | list) or not any(isinstance(item, dict | list)
                                                     for item in items):
        return json.dumps(value, default=_plain)
    inner = indent + " "
    if isinstance(value, dict):
        lines = [f"{json.dumps(key)}: {dumps(item, inner)}" for key, item in value.items()]
        opening, closing = "{", "}"
    else:
        lines = [dumps(item, inner) for item in value]
        opening, closing = "[", "]"
    return f"{opening}\n" + ",\n".join(inner + line for line in lines) + f"\n{indent}{closing}"


def results_path(benchmark: str, variant: str = "") -> Path:
    """Where ``bench_NAME.py`` writes its record: ``results/NAME.json``, or
    ``results/NAME-VARIANT.json`` for a variant."""
    name = Path(benchmark).stem.removeprefix("bench_")
    return RESULTS / (f"{name}-{variant}.json" if variant else f"{name}.json")


def variant_of(path: Path, benchmark: str) -> str:
    """The variant of the record of ``benchmark`` at ``path`` (see :func:`results_path`)."""
    name = Path(benchmark).stem.removeprefix("bench_")
    return path.stem.removeprefix(name).removeprefix("-")


class Record:
    """The figures of one benchmark run and what they were measured on.

    Parameters
    ----------
    script : str
        The benchmark's ``__file__``; ``bench_NAME.py`` writes ``results/NAME.json``.
    docstring : str
        The benchmark's ``__doc__``; its first paragraph describes the benchmark.
    variant : str, optional
        Appended to the file name (``NAME-VARIANT.json``) for a mode of the script whose
        figures are kept beside those of its default mode.
    """

    def __init__(self, script: str, docstring: str, *, variant: str = ""):
        self.benchmark = Path(script).name
        self.path = results_path(self.benchmark, variant)
        self.description = _description(docstring)
        # Measured when the run starts: the load other jobs put on the machine.
        self.machine = machine()
        self.started = time.perf_counter()
        self.date = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        self.tables: list[Table] = []

    def table(self, title: str, columns: list[tuple], note: str = "") -> Table:
        """A new table of this record (see :class:`Table`)."""
        table = Table(title, columns, note)
        self.tables.append(table)
        return table

    def as_json(self) -> dict:
        return {
            "benchmark": self.benchmark, "description": self.description,
            "command": sys.argv,
            "environment": {name: os.environ[name] for name in ENVIRONMENT if name in os.environ},
            "commit": revision(),
            "dirty": bool(_git("status", "--porcelain", "--untracked-files=no")),
            "date": self.date, "wall_seconds": round(time.perf_counter() - self.started, 1),
            "machine": self.machine, "python": platform.python_version(),
            "versions": versions(), "tables": [table.as_json() for table in self.tables]}

    def write(self) -> Path:
        """Write the record to :attr:`path`; return the path."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(dumps(self.as_json()) + "\n", encoding="utf-8")
        print(f"\nwrote {self.path.relative_to(REPOSITORY)}")
        return self.path
