"""Each stage imports only what it uses: ``optimise`` never loads MuJoCo, OpenGL or the media
libraries (each costs start-up time, and a broken GL setup must not stop planning), nor POT
when no plan needs the network simplex. And importing any module of the package changes no
process state: not the environment (``MUJOCO_GL`` above all), the umask, the working directory
nor a signal handler."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mascot_mj
from mascot_mj import io, rundir

#: Top-level packages the optimise stage must not import.
NOT_FOR_OPTIMISE = ("mujoco", "OpenGL", "matplotlib", "mediapy", "imageio_ffmpeg", "PIL")
#: Nor, for plans that are uniform assignments or two references (``split``), POT: its import
#: (scipy.stats, its backends) costs about 0.8 s, and only the network simplex needs it.
NOT_FOR_ASSIGNMENTS = ("ot",)


def test_optimise_imports_no_physics_or_media(tmp_path):
    code = (
        "import json, sys\n"
        "from mascot_mj.cli import main\n"
        f"status = main(['optimise', 'split', '--iterations', '2', '--quiet', '--out', "
        f"{str(tmp_path / 'run')!r}])\n"
        "print(json.dumps([status, sorted({m.partition('.')[0] for m in sys.modules})]))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    status, modules = json.loads(result.stdout.strip().splitlines()[-1])
    assert status == 0
    assert "torch" in modules  # the check sees the modules the run loaded
    assert not set(NOT_FOR_OPTIMISE) & set(modules)
    assert not set(NOT_FOR_ASSIGNMENTS) & set(modules)


#: Every module of the package, by name; __main__ runs the CLI when imported.
MODULES = sorted(
    ".".join(("mascot_mj", *path.relative_to(Path(mascot_mj.__file__).parent).with_suffix("")
              .parts)).removesuffix(".__init__")
    for path in Path(mascot_mj.__file__).parent.rglob("*.py") if path.name != "__main__.py")

#: Prints, as JSON, the process state before and after importing mascot_mj, then after every
#: module in argv; os.umask is wrapped to count calls (setting the umask, even back, is a change
#: another thread can see).
IMPORT_STATE = """
import importlib, json, os, signal, sys
umask_calls = []
_umask = os.umask
os.umask = lambda mask: umask_calls.append(mask) or _umask(mask)

def umask():
    # Read, not set: /proc/self/status has it since Linux 4.7.
    with open("/proc/self/status") as status:
        return next(line.split()[1] for line in status if line.startswith("Umask:"))

def state():
    return {"environ": dict(os.environ), "umask": umask(), "umask_calls": list(umask_calls),
            "cwd": os.getcwd(),
            "signals": {s.name: repr(signal.getsignal(s)) for s in signal.valid_signals()
                        if isinstance(s, signal.Signals)}}

states = [state()]
import mascot_mj
states.append({**state(), "mujoco": "mujoco" in sys.modules})
for name in sys.argv[1:]:
    importlib.import_module(name)
states.append(state())
print(json.dumps(states))
"""


def changes(before: dict, after: dict) -> dict:
    """What differs between two states: variables by name (before, after), other items whole."""
    old, new = before["environ"], after["environ"]
    environ = {name: (old.get(name), new.get(name)) for name in old.keys() | new.keys()
               if old.get(name) != new.get(name)}
    other = {key: (before[key], after[key]) for key in before
             if key != "environ" and before[key] != after[key]}
    return {**({"environ": environ} if environ else {}), **other}


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs Linux's /proc")
@pytest.mark.parametrize("mujoco_gl", [None, pytest.param("bogus", marks=pytest.mark.slow),
                                       pytest.param("disable", marks=pytest.mark.slow)],
                         ids=["unset", "bogus", "off"])
def test_importing_the_package_changes_no_process_state(mujoco_gl):
    """MUJOCO_GL=egl is left out: importing mujoco itself then sets PYOPENGL_PLATFORM."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    if mujoco_gl is not None:
        env["MUJOCO_GL"] = mujoco_gl
    result = subprocess.run([sys.executable, "-c", IMPORT_STATE, *MODULES], env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    before, package, everything = json.loads(result.stdout.strip().splitlines()[-1])
    assert package.pop("mujoco") is False, "import mascot_mj imported mujoco"
    assert changes(before, package) == {}
    assert changes(before, everything) == {}
    assert before["environ"].get("MUJOCO_GL") == mujoco_gl


def _umask() -> int:
    with open("/proc/self/status") as status:
        return int(next(line.split()[1] for line in status if line.startswith("Umask:")), 8)


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs Linux's /proc")
def test_atomic_writes_take_the_umask_without_setting_it(tmp_path, monkeypatch):
    """As a plain open() would: 0o666 less the umask (mkstemp alone gives 0o600)."""
    umask = _umask()

    def umask_set(mask):
        raise AssertionError("os.umask called")

    monkeypatch.setattr(os, "umask", umask_set)
    io.write_text(tmp_path / "a.txt", "text")
    io.write_npz(tmp_path / "b.npz", x=np.zeros(2))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.npz"]
    for name in ("a.txt", "b.npz"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~umask


def test_atomic_temporary_is_hidden_retried_on_collision_and_removed_on_failure(tmp_path,
                                                                                 monkeypatch):
    names = iter(["taken000", "taken000", "free0000"])
    monkeypatch.setattr(io.secrets, "token_hex", lambda size: next(names))
    taken = tmp_path / ".c.mp4.taken000.part.mp4"
    taken.write_bytes(b"another writer's")
    with pytest.raises(RuntimeError, match="writer failed"):
        with io.atomic_path(tmp_path / "c.mp4") as temporary:
            assert temporary == tmp_path / ".c.mp4.free0000.part.mp4" and temporary.is_file()
            assert rundir.PART_PATTERN.match(temporary.name)  # stale ones get cleaned up
            raise RuntimeError("writer failed")
    assert list(tmp_path.iterdir()) == [taken] and taken.read_bytes() == b"another writer's"
