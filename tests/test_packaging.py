"""An installed wheel carries the MJCF models and the shipped scenarios."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_installed_wheel_finds_models_and_scenarios(tmp_path):
    pytest.importorskip("setuptools")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                            "--no-build-isolation", "--wheel-dir", str(tmp_path / "wheel"),
                            str(ROOT)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp_path / "wheel").glob("*.whl")
    target = tmp_path / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                              "--target", str(target), str(wheel)], capture_output=True, text=True)
    assert install.returncode == 0, install.stderr
    probe = ("import mascot_mj, mascot_mj.resources as r; "
             "print(mascot_mj.__file__); print(r.models_dir()); "
             "print(sorted(p.name for p in r.models_dir().glob('*.xml'))); "
             "print(sorted(r.shipped_scenarios()))")
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            cwd=tmp_path, env={"PYTHONPATH": str(target), "PATH": ""})
    assert result.returncode == 0, result.stderr
    package, models, xml, names = result.stdout.splitlines()
    assert package.startswith(str(target)) and models.startswith(str(target))
    assert xml == "['agent.xml', 'arena.xml', 'collider.xml']"
    shipped = sorted(p.stem for p in (ROOT / "pipelines").glob("*.toml"))
    assert names == str(shipped)
