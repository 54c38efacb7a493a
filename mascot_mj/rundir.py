"""A run directory describes exactly one run: a lock while a stage writes it, stamps that tie
every derived file and report section to the plan it was made from, and clean-up of what an
older plan or a killed writer left.

Stages register what they write and what they are derived from (:func:`register_stage`); a
stage that rewrites its outputs calls :func:`clear_derived` first, which removes the files and
report sections of every stage derived from it (transitively), including files a stage listed
under ``"files"`` in its report section and, once emptied, folders it listed under
``"folders"``. A listed path is used only if it is relative, normalised and inside the run
directory without passing a symbolic link (:func:`recorded_paths`), and never when it names the
report or a file of a stage that is not being cleared, so a hand-edited report cannot make a
stage delete anything else; a listed folder is removed only when empty, never with what a user
put in it. Derived files and sections carry the SHA-256 of the plan.npz they came from
(:data:`STAMP_KEY`, :func:`plan_stamp`), so a file that escaped clearing (copied in, or written
by an older version) is recognised and refused.

>>> with lock("runs/split"):            # doctest: +SKIP
...     clear_derived("runs/split", "simulation")
...     ...                                # write sim.npz with plan_sha256 = plan_stamp(...)
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
import secrets
import shutil
import tempfile
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from mascot_mj import io
from mascot_mj.errors import MascotError

PLAN_FILE = "plan.npz"
#: Key of the stamp in derived .npz files and report sections: the SHA-256 (hex) of plan.npz.
STAMP_KEY = "plan_sha256"
#: What :func:`~mascot_mj.io.atomic_path` names its temporary files,
#: ``.NAME.XXXXXXXX.part.EXT``, and :func:`make_staging` its folders, ``.NAME.XXXXXXXX.part``.
PART_PATTERN = re.compile(r"^\..+\.[a-z0-9_]{8}\.part(\.[^.]*)?$")


class RunDirectoryBusy(MascotError):
    """Another process holds the run directory's lock."""


@dataclass(frozen=True)
class Stage:
    """A stage that writes a run directory: its report ``section``, the fixed file names it
    writes, and the stages whose outputs it is made from."""

    section: str
    files: tuple[str, ...]
    after: tuple[str, ...]


_STAGES: dict[str, Stage] = {}
#: (resolved directory, thread) -> [descriptor holding its flock, nesting depth].
_HELD: dict[tuple[Path, int], list[int]] = {}


def register_stage(section: str, *, files: Iterable[str] = (), after: Iterable[str] = ()
                   ) -> Stage:
    """Declare a stage: its report ``section``, the ``files`` it writes and the sections it is
    made from (``after``); re-registering replaces the declaration."""
    after = tuple(after)
    unknown = [name for name in after if name not in _STAGES]
    if unknown:
        raise ValueError(f"after names unregistered stages {unknown}; register them first")
    stage = Stage(section, tuple(files), after)
    _STAGES[section] = stage
    return stage


def derived_stages(section: str) -> list[str]:
    """Every registered stage made, directly or through others, from ``section``."""
    found: list[str] = []
    frontier = [section]
    while frontier:
        current = frontier.pop()
        for stage in _STAGES.values():
            if current in stage.after and stage.section not in found:
                found.append(stage.section)
                frontier.append(stage.section)
    return found


def check_writable(directory: str | os.PathLike, *, kind: str = "run directory") -> Path:
    """Check, creating nothing, that ``directory`` can be a ``kind`` (a run directory, a sweep
    folder); one-line errors naming it.

    Refused: an empty path, an existing file, a parent that is a file, a place where nothing
    can be written (tried by creating and removing a temporary file in the directory, or in its
    nearest existing parent).
    """
    if os.fspath(directory).strip() == "":
        raise MascotError(f"the {kind} is an empty path; give one, e.g. --out runs/NAME")
    path = Path(directory)
    if path.exists() and not path.is_dir():
        raise MascotError(f"{path} exists and is not a directory; give a {kind} (new, or one "
                          "mascot-mj wrote)")
    existing = next(parent for parent in (path, *path.absolute().parents) if parent.exists())
    if not existing.is_dir():
        raise MascotError(f"cannot create {kind} {path}: {existing} is a file")
    try:
        _probe(existing)
    except OSError as error:
        place = kind if existing == path else "the parent directory"
        raise MascotError(f"cannot write {kind} {path}: {place} {existing} is not writable "
                          f"({error.strerror or error}); choose a writable place") from None
    return path


def _probe(folder: Path) -> None:
    """Create and remove a temporary file in ``folder``: OSError where nothing can be written."""
    handle, probe = tempfile.mkstemp(prefix=".write-test.", suffix=".part", dir=folder)
    os.close(handle)
    os.unlink(probe)


def check_place(path: str | os.PathLike, *, what: str) -> None:
    """Check, creating nothing, that ``path`` (a file or folder to write) can be made: its
    nearest existing parent is a folder in which files can be created. ``what`` names it in the
    one-line error, e.g. ``"--out shows/a.csv"``."""
    existing = next(parent for parent in Path(path).absolute().parents if parent.exists())
    if not existing.is_dir():
        raise MascotError(f"cannot write {what}: {existing} is a file; choose another place")
    try:
        _probe(existing)
    except OSError as error:
        raise MascotError(f"cannot write {what}: {existing} is not writable "
                          f"({error.strerror or error}); choose a writable place") from None


def prepare(directory: str | os.PathLike, *, create: bool = True) -> Path:
    """:func:`check_writable`, then create the directory (``create``) or require it to exist."""
    path = check_writable(directory)
    if not path.exists():
        if not create:
            raise MascotError(f"run directory {path} does not exist; create it with "
                              "mascot-mj optimise SCENARIO --out DIR")
        try:
            path.mkdir(parents=True, exist_ok=True)  # another run may make it too
        except OSError as error:
            raise MascotError(f"cannot create run directory {path} ({error.strerror or error}); "
                              "choose a writable place") from None
    return path


def remove_stale_parts(directory: str | os.PathLike) -> list[Path]:
    """Delete temporary files and staging folders (:data:`PART_PATTERN`) that killed writers
    left; return them. A folder goes only if it holds nothing but plain files (what
    :func:`make_staging` folders receive), so no user's folder tree is ever removed.

    Only safe while holding the directory's :func:`lock`, when no other writer can be active.
    """
    removed = []
    for path in Path(directory).iterdir():
        if not PART_PATTERN.match(path.name) or path.is_symlink():
            continue
        if path.is_file():
            path.unlink(missing_ok=True)
            removed.append(path)
        elif path.is_dir() and all(entry.is_file() and not entry.is_symlink()
                                   for entry in path.iterdir()):
            shutil.rmtree(path)
            removed.append(path)
    return removed


def make_staging(parent: str | os.PathLike, name: str) -> Path:
    """Create an empty hidden folder ``.NAME.XXXXXXXX.part`` in ``parent`` and return it.

    Files written there are renamed into place together (a whole folder appears at once). Its
    mode is 0o777 less the umask, as for any folder ``mkdir`` creates (``tempfile.mkdtemp``
    would make it 0o700, and so the folder it becomes); the name matches :data:`PART_PATTERN`,
    so :func:`lock` removes one that a killed writer left in a run directory.
    """
    for _ in range(io.TEMPORARY_ATTEMPTS):
        staging = Path(parent) / f".{name}.{secrets.token_hex(4)}.part"
        try:
            staging.mkdir(mode=0o777)
        except FileExistsError:
            continue
        return staging
    raise FileExistsError(f"no free staging folder name for {name} in {parent} after "
                          f"{io.TEMPORARY_ATTEMPTS} tries")


@contextmanager
def lock(directory: str | os.PathLike, *, create: bool = True) -> Iterator[Path]:
    """Hold the run directory's exclusive lock while a stage works in it.

    The directory is checked (and created, with ``create``) by :func:`prepare` first, so a bad
    path fails before any work. The lock is an ``flock`` on the directory itself, so nothing is
    left behind; it is released when the block ends or the process dies. Nested use in one
    thread (``run`` holding it across its stages) is allowed; another thread is refused like
    another process. On first acquisition, temporary files of killed writers are removed. A
    directory this call created is removed again if the block fails leaving it empty.

    Raises
    ------
    RunDirectoryBusy
        When another process (or thread) holds the lock.
    """
    existed = Path(directory).is_dir()
    path = prepare(directory, create=create)
    key = (path.resolve(), threading.get_ident())
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield path
        finally:
            _HELD[key][1] -= 1
        return
    descriptor = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(descriptor)
        raise RunDirectoryBusy(f"run directory {path} is locked by another mascot-mj process "
                               "(flock on the directory); wait for it to finish or use another "
                               "directory") from None
    _HELD[key] = [descriptor, 1]
    try:
        remove_stale_parts(path)
        yield path
    except BaseException:
        if not existed and not any(path.iterdir()):
            path.rmdir()
        raise
    finally:
        del _HELD[key]
        os.close(descriptor)


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def plan_stamp(directory: str | os.PathLike) -> str:
    """The identity of a run: SHA-256 of its plan.npz (which records its scenario's hash)."""
    return file_sha256(Path(directory) / PLAN_FILE)


def run_path(directory: str | os.PathLike, path: str | os.PathLike) -> str | None:
    """Where ``path`` lies in the run directory: a normalised relative POSIX path (``"."`` for
    the directory itself), or None when it lies outside. Both are resolved, symbolic links
    followed, so a path through a link out of the directory is outside."""
    try:
        relative = Path(path).resolve().relative_to(Path(directory).resolve())
    except ValueError:
        return None
    return relative.as_posix()


def recorded_paths(directory: str | os.PathLike, content: dict, key: str = "files"
                   ) -> list[str]:
    """The paths a report section lists under ``key`` that may be acted on: strings that are
    relative, normalised (no empty, ``.`` or ``..`` part) and name themselves inside the run
    directory without passing a symbolic link. Anything else (a hand-edited ``".."``, an
    absolute path) is ignored, never followed."""
    listed = content.get(key, []) if isinstance(content, dict) else []
    if not isinstance(listed, list):
        return []
    return [entry for entry in listed
            if isinstance(entry, str) and entry and "\0" not in entry
            and all(part not in ("", ".", "..") for part in entry.split("/"))
            and run_path(directory, Path(directory) / entry) == entry]


def owned_paths(directory: str | os.PathLike, report: dict, *, besides: Iterable[str] = ()
                ) -> set[str]:
    """Paths of the run that stages other than ``besides`` write or list, and report.json:
    what those stages must not write over or delete."""
    besides = set(besides)
    owned = {io.REPORT_FILE}
    for name, stage in _STAGES.items():
        if name not in besides:
            owned.update(stage.files)
            owned.update(recorded_paths(directory, report.get(name, {})))
    return owned


def clear_derived(directory: str | os.PathLike, section: str) -> None:
    """Remove the files and report sections of every stage derived from ``section``, and the
    folders those stages listed once they are empty (see the module's notes on what a listed
    path may be)."""
    directory = Path(directory)
    stale = derived_stages(section)
    report = io.read_report(directory)
    kept = owned_paths(directory, report, besides=stale)  # the report, and stages that stay
    folders: set[str] = set()
    for name in stale:
        content = report.get(name, {})
        for file in (*_STAGES[name].files, *recorded_paths(directory, content)):
            target = directory / file
            if file not in kept and target.is_file():
                target.unlink()
        folders.update(recorded_paths(directory, content, "folders"))
    for folder in sorted(folders, key=lambda entry: entry.count("/"), reverse=True):
        with contextlib.suppress(OSError):  # not empty: it holds files no stage wrote
            (directory / folder).rmdir()
    if any(name in report for name in stale):
        io.write_report(directory, {key: value for key, value in report.items()
                                    if key not in stale})


def current_sections(report: dict, stamp: str) -> dict:
    """The sections of ``report`` stamped with ``stamp`` (the others belong to another plan)."""
    return {key: value for key, value in report.items()
            if isinstance(value, dict) and value.get(STAMP_KEY) == stamp}


def write_section(directory: str | os.PathLike, section: str, content: dict, *, stamp: str
                  ) -> dict:
    """Write one report section stamped with ``stamp``, dropping sections of any other plan;
    returns the whole report."""
    report = current_sections(io.read_report(Path(directory)), stamp)
    report[section] = {**content, STAMP_KEY: stamp}
    io.write_report(Path(directory), report)
    return report
