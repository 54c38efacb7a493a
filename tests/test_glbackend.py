"""MUJOCO_GL handling: every backend value leaves physics working and rendering explained.

Each case runs in a fresh interpreter, since mujoco reads MUJOCO_GL once, at its first import;
rendering must not depend on that, nor change the variable.
"""

from __future__ import annotations

import ctypes.util
import os
import platform
import subprocess
import sys

import pytest

from mascot_mj.media import glbackend

#: Variables that would let a GL backend work or change which one loads.
GL_VARIABLES = ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")
CHECK_GL = ("from mascot_mj.media.render import RenderUnavailable, check_gl\n"
            "try:\n    check_gl()\n"
            "except RenderUnavailable as error:\n    print(error)\n    raise SystemExit(3)\n")
NO_OSMESA = ctypes.util.find_library("OSMesa") is None


def _python(code: str, environment: dict, *args: str) -> subprocess.CompletedProcess:
    """Run ``code`` (with ``args``) in a fresh interpreter, GL variables replaced."""
    env = {k: v for k, v in os.environ.items() if k not in GL_VARIABLES}
    return subprocess.run([sys.executable, "-c", code, *args], env={**env, **environment},
                          capture_output=True, text=True, timeout=300)


GL_FAILURES = {
    "disabled": ({"MUJOCO_GL": "disable"}, "import mujoco\n",
                 "MUJOCO_GL='disable' turns rendering off", "set MUJOCO_GL=egl"),
    "glfw without a display": ({"MUJOCO_GL": "glfw"}, "",
                               "uses GLFW, which needs a display", "set MUJOCO_GL=egl"),
    "unknown value": ({"MUJOCO_GL": "bogus"}, "", "not a backend mujoco knows",
                      "set MUJOCO_GL=egl"),
    "conflicting PYOPENGL_PLATFORM": ({"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "glx"}, "",
                                      "PYOPENGL_PLATFORM='glx' conflicts",
                                      "unset PYOPENGL_PLATFORM"),
}


#: Each case costs a fresh interpreter (about 4 s): the fast tier keeps one.
FAST_GL_FAILURE = "unknown value"


@pytest.mark.parametrize("environment, prelude, cause, fix", [
    pytest.param(*case, id=name, marks=() if name == FAST_GL_FAILURE else pytest.mark.slow)
    for name, case in GL_FAILURES.items()])
def test_unusable_gl_gives_one_line_naming_cause_and_fix(environment, prelude, cause, fix):
    if platform.system() != "Linux" and environment.get("MUJOCO_GL") != "disable":
        pytest.skip("these backends fail this way only on Linux")
    result = _python(prelude + CHECK_GL, environment)
    assert result.returncode == 3, result.stderr
    message = result.stdout.strip()
    assert "\n" not in message and "Traceback" not in result.stderr
    assert message.startswith("cannot create an OpenGL context for rendering: ")
    assert cause in message and fix in message, message


@pytest.mark.skipif(platform.system() != "Linux", reason="EGL is the default on Linux")
@pytest.mark.parametrize("prelude", ["import mujoco\n", pytest.param("", marks=pytest.mark.slow)],
                         ids=["mujoco first", "mascot first"])
def test_rendering_uses_egl_by_default_whoever_imported_mujoco_first(prelude):
    """mujoco imported with MUJOCO_GL unset loads GLFW (no display here); rendering takes EGL."""
    code = (prelude + "import os, sys\n" + CHECK_GL.replace("check_gl()", "backend = check_gl()")
            + "import mujoco\n"
            "print(backend, os.environ.get('MUJOCO_GL'), mujoco.GLContext.__module__)\n")
    result = _python(code, {})
    if result.returncode == 3:
        pytest.skip(f"no EGL context here: {result.stdout.strip()}")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["egl", "None", "mujoco.glfw"]


@pytest.mark.slow
@pytest.mark.skipif(platform.system() != "Linux", reason="OSMesa is a Linux backend")
@pytest.mark.skipif(not NO_OSMESA, reason="libOSMesa is installed here, so it cannot fail")
def test_osmesa_without_its_library_keeps_physics_and_explains_rendering(tmp_path):
    """Without the change, ``import mujoco`` died with a 28-line AttributeError traceback."""
    environment = {"MUJOCO_GL": "osmesa"}
    out = tmp_path / "run"
    cli = "import sys; from mascot_mj.cli import main; sys.exit(main(sys.argv[1:]))"
    steps = [
        ["optimise", "circle-in-circle", "--out", str(out), "--iterations", "2", "--quiet"],
        ["simulate", str(out)],
        ["render", str(out), "--quiet", "--fps", "5", "--width", "64", "--height", "48"],
    ]
    results = [_python(cli, environment, *step) for step in steps]
    optimised, simulated, rendered = results
    for result in results:
        assert "Traceback" not in result.stderr, result.stderr
    assert optimised.returncode == 0 and simulated.returncode == 0, simulated.stderr
    assert (out / "sim.npz").is_file() and (out / "trajectories.png").is_file()
    assert rendered.returncode == 3
    warning = rendered.stderr.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith("mascot-mj: warning: videos skipped")
    assert "MUJOCO_GL='osmesa'" in warning[0] and "libOSMesa is not installed" in warning[0]
    assert "apt install libosmesa6" in warning[0] and "MUJOCO_GL=egl" in warning[0]


@pytest.mark.skipif(platform.system() != "Linux", reason="EGL is the default on Linux")
@pytest.mark.parametrize("value", ["", pytest.param("  ", marks=pytest.mark.slow)])
def test_empty_mujoco_gl_defaults_to_egl(value):
    code = ("import os, sys\n" + CHECK_GL.replace("check_gl()", "backend = check_gl()")
            + "print(repr(os.environ['MUJOCO_GL']), backend, 'mujoco.egl' in sys.modules)\n")
    result = _python(code, {"MUJOCO_GL": value})
    if result.returncode == 3:
        pytest.skip(f"no EGL context here: {result.stdout.strip()}")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[0].rsplit(" ", 2) == [repr(value), "egl", "True"]


def test_physics_imports_whatever_mujoco_gl_says():
    """mujoco itself refuses to import for an unknown MUJOCO_GL; the variable is kept."""
    code = ("import os\n"
            "from mascot_mj.physics import simulate\n"
            "import mujoco\n"
            "print(os.environ['MUJOCO_GL'], hasattr(mujoco, 'GLContext'))\n")
    result = _python(code, {"MUJOCO_GL": "bogus"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["bogus", "False"]


def test_backend_problem_names_each_cause(monkeypatch):
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    assert glbackend.backend_problem("glfw", platform="linux") is None
    assert glbackend.backend_problem("disable", platform="linux") is None
    assert "not a backend mujoco knows" in glbackend.backend_problem("osmesa", platform="win32")
    monkeypatch.setattr(glbackend, "library_problem",
                        lambda name: f"lib{name} is not installed (test)")
    problem = glbackend.backend_problem("egl", platform="linux")
    assert problem.startswith("libEGL is not installed") and "apt install libegl1" in problem
    assert "MUJOCO_GL=osmesa" in problem
    monkeypatch.setenv("PYOPENGL_PLATFORM", "osmesa")
    assert "conflicts" in glbackend.backend_problem("egl", platform="linux")


def test_resolve_defaults_only_an_unset_or_blank_value():
    assert glbackend.resolve(None, platform="linux") == "egl"
    assert glbackend.resolve("  ", platform="linux") == "egl"
    assert glbackend.resolve(" OSMesa ", platform="linux") == "osmesa"
    assert glbackend.resolve("disable", platform="linux") == "disable"
    assert glbackend.describe(None, platform="linux") == "MUJOCO_GL unset (so 'egl')"
    assert glbackend.describe(" ", platform="linux") == "MUJOCO_GL=' ' (so 'egl')"
    assert glbackend.describe("glfw") == "MUJOCO_GL='glfw'"


def test_library_problem_reports_missing_and_loadable_libraries():
    assert glbackend.library_problem("c") is None
    assert "is not installed" in glbackend.library_problem("surely-no-such-gl-library")
