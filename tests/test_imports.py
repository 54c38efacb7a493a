"""Each stage imports only what it uses: ``optimise`` never loads MuJoCo, OpenGL or the media
libraries (each costs start-up time, and a broken GL setup must not stop planning), nor POT
when no plan needs the network simplex."""

from __future__ import annotations

import json
import subprocess
import sys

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
