"""Run directories: atomic writes of npz, JSON and TOML, and reading them back with clear errors.

Every file is written to a temporary name in the same folder and renamed into place, so an
interrupted run never leaves a half-written file behind.
"""

from __future__ import annotations

import json
import os
import secrets
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from mascot_mj.errors import MascotError

SCENARIO_FILE = "scenario.toml"
REPORT_FILE = "report.json"
#: Random names tried for a temporary file before giving up (as ``tempfile`` does).
TEMPORARY_ATTEMPTS = 100


def _create_temporary(path: Path) -> Path:
    """Create an empty ``.NAME.XXXXXXXX.part.EXT`` beside ``path`` and return it.

    Its mode is 0o666 less the process umask, as for any file ``open`` creates (mkstemp's 0o600
    would need a chmod with the umask, which can only be read by setting it); ``O_EXCL`` makes
    the name ours.
    """
    for _ in range(TEMPORARY_ATTEMPTS):
        temporary = path.with_name(f".{path.name}.{secrets.token_hex(4)}.part{path.suffix}")
        try:
            os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return temporary
    raise FileExistsError(f"no free temporary name for {path} after {TEMPORARY_ATTEMPTS} tries")


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = _create_temporary(path)
    try:
        yield temporary
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def write_npz(path: Path, **arrays: Any) -> None:
    """Write arrays to ``path`` (an .npz) atomically."""
    with atomic_path(path) as temporary, open(temporary, "wb") as handle:
        np.savez(handle, **arrays)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` (UTF-8) atomically."""
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding="utf-8")


def write_toml(path: Path, document: dict) -> None:
    """Write ``document`` to ``path`` as TOML, atomically."""
    write_text(path, tomli_w.dumps(document))


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an .npz; a one-line error naming the file if it is missing or broken."""
    path = Path(path)
    if not path.is_file():
        raise MascotError(f"{path} not found; run the stage that writes it first "
                          "(mascot-mj optimise / simulate / track)")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise MascotError(f"{path} is not a readable .npz ({error}); re-run its stage") from None


def read_report(directory: Path) -> dict:
    """The run's report.json, or an empty report when there is none yet."""
    path = Path(directory) / REPORT_FILE
    if not path.is_file():
        return {}
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise MascotError(f"{path} is not valid JSON ({error}); delete it and re-run") from None
    except OSError as error:
        raise MascotError(f"{path} cannot be read ({error.strerror or error})") from None
    if not isinstance(report, dict):
        raise MascotError(f"{path} holds a JSON {type(report).__name__}, not an object of "
                          "report sections; delete it and re-run")
    broken = [key for key, value in report.items() if not isinstance(value, dict)]
    if broken:
        raise MascotError(f"{path}: section {broken[0]!r} is not a JSON object; delete the file "
                          "and re-run")
    return report


def write_report(directory: Path, report: dict) -> None:
    """Write report.json (an object of sections) atomically; NaN is refused."""
    write_text(Path(directory) / REPORT_FILE, json.dumps(report, indent=2, allow_nan=False,
                                                         default=json_default) + "\n")


def pack_states(positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """The ``states`` layout of run files: positions then velocities, (T, N, d) x 2 ->
    (T, N, 2d)."""
    return np.concatenate([positions, velocities], axis=-1)


def unpack_states(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (T, N, d) of ``states`` (T, N, 2d) in the run-file layout."""
    d = states.shape[-1] // 2
    return states[..., :d], states[..., d:]


def json_default(value: Any) -> Any:
    """``json.dumps`` ``default`` for numpy scalars and arrays."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot serialise {type(value).__name__} to JSON")
