"""The documentation: generated pages match the code, the README's commands run, the site builds."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import mascot_mj
from mascot_mj.resources import shipped_scenarios

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = (ROOT / "README.md").read_text(encoding="utf-8")
BIN = Path(sys.executable).parent
sys.path.insert(0, str(DOCS))
import generate  # noqa: E402

README_LIMIT_BYTES = 12 * 1024
#: What the README's quick start says its run directory holds.
QUICK_START = ("runs/flying-v", ("scenario.toml", "plan.npz", "sim.npz", "track.npz",
                                 "report.json", "plan.mp4", "open_loop.mp4", "video.mp4",
                                 "trajectories.png"))


def _blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", README, flags=re.S | re.M)


@pytest.mark.parametrize("page", sorted(generate.PAGES))
def test_generated_page_is_what_the_code_writes(page):
    # Regenerate with: python docs/generate.py
    committed = (DOCS / page).read_text(encoding="utf-8")
    assert committed == generate.PAGES[page]()


def test_scenario_reference_is_what_mascot_mj_schema_prints():
    printed = subprocess.run([BIN / "mascot-mj", "schema", "--markdown"], check=True,
                             capture_output=True, text=True).stdout
    assert printed.strip() in (DOCS / "reference" / "scenario.md").read_text(encoding="utf-8")


@pytest.mark.parametrize("command", [[], ["track"], ["sweep"]])
def test_cli_reference_is_what_mascot_mj_help_prints(command):
    environment = dict(os.environ, COLUMNS=generate.HELP_COLUMNS)
    printed = subprocess.run([BIN / "mascot-mj", *command, "--help"], check=True,
                             capture_output=True, text=True, env=environment).stdout
    page = (DOCS / "reference" / "cli.md").read_text(encoding="utf-8")
    assert f"## `{' '.join(['mascot-mj', *command])}`\n\n```text\n{printed.rstrip()}\n```" in page


def test_readme_is_short_and_names_every_shipped_scenario():
    assert len(README.encode("utf-8")) <= README_LIMIT_BYTES
    missing = [name for name in shipped_scenarios() if f"`{name}`" not in README]
    assert not missing


def test_readme_scenario_file_loads(tmp_path):
    from mascot_mj import pipeline

    (block,) = _blocks("toml")
    path = tmp_path / "readme.toml"
    path.write_text(block, encoding="utf-8")
    tomllib.loads(block)
    scenario = pipeline.load(path)
    assert scenario.agents.count == 25
    assert scenario.costs.congestion > 0


def test_changelog_names_the_version_pyproject_reads():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert pyproject["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "mascot_mj.__version__"}
    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    released = re.findall(r"^## \[(\d+\.\d+\.\d+)\]", changelog, flags=re.M)
    assert released and released[0] == mascot_mj.__version__


def _workspace(tmp_path: Path) -> Path:
    """A folder that reads as the checkout (links to it), so commands write only into it."""
    for name in ("Makefile", "pyproject.toml", "requirements", "mascot_mj", "models",
                 "pipelines", "tests", "docs", ".venv", "README.md", "CHANGELOG.md"):
        (tmp_path / name).symlink_to(ROOT / name)
    return tmp_path


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(_blocks("bash"))))
def test_readme_command_block_runs(tmp_path, index):
    if not (ROOT / ".venv" / "bin" / "mascot-mj").exists():
        pytest.skip("the README's commands run in the checkout's .venv (make setup)")
    block = _blocks("bash")[index]
    workspace = _workspace(tmp_path)
    environment = dict(os.environ, OMP_NUM_THREADS="1")
    environment.pop("PYTEST_XDIST_WORKER", None)
    result = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=workspace,
                            env=environment, capture_output=True, text=True, timeout=1800)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    directory, files = QUICK_START
    if f"--out {directory}" in block:
        missing = [name for name in files
                   if f"`{name}`" not in README or not (workspace / directory / name).is_file()]
        assert not missing


@pytest.mark.slow
def test_readme_python_block_runs(tmp_path):
    (block,) = _blocks("python")
    result = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True,
                            text=True, env=dict(os.environ, OMP_NUM_THREADS="1"), timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    converged, deviation = result.stdout.split()[-3], result.stdout.split()[-1]
    assert converged == "True"
    assert float(deviation) >= 0
    assert (tmp_path / "runs" / "split-api" / "sim.npz").is_file()


def _sphinx(source: Path, out: Path, *, quick: bool) -> subprocess.CompletedProcess:
    environment = dict(os.environ, OMP_NUM_THREADS="1")
    if quick:
        environment["MASCOT_DOCS_QUICK"] = "1"
    return subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-n", "-q",
                           "-b", "html", "-d", str(out / "doctrees"), str(source),
                           str(out / "html")], env=environment, capture_output=True, text=True,
                          timeout=1800)


def _copy_of_docs(tmp_path: Path) -> Path:
    copy = tmp_path / "checkout"
    shutil.copytree(DOCS, copy / "docs", ignore=shutil.ignore_patterns(
        "_build", "auto_examples", "jupyter_execute", "api/generated"))
    for name in ("README.md", "CHANGELOG.md"):
        shutil.copy(ROOT / name, copy / name)
    # The benchmarks page is generated from benchmarks/results/ by benchmarks/record.py's reader.
    shutil.copytree(ROOT / "benchmarks", copy / "benchmarks",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return copy / "docs"


@pytest.mark.slow
def test_docs_build_without_a_warning_with_gallery_and_notebook_executed(tmp_path):
    # What `make docs` runs, into a temporary folder. Sphinx-gallery writes its pages into the
    # source tree, so the build runs on a copy of docs/.
    source = _copy_of_docs(tmp_path)
    result = _sphinx(source, tmp_path, quick=False)
    assert result.returncode == 0, result.stderr[-5000:]
    html = tmp_path / "html"
    for page in ("index.html", "reference/scenario.html", "reference/cli.html", "api.html",
                 "notebooks/first-plan.html", "auto_examples/index.html"):
        assert (html / page).is_file(), page
    examples = sorted((DOCS / "examples").glob("plot_*.py"))
    assert len(examples) >= 5
    for example in examples:
        assert (html / "auto_examples" / f"{example.stem}.html").is_file(), example.name


@pytest.mark.slow
@pytest.mark.parametrize("mistake, warning", [
    ("[a page that does not exist](nowhere.md)", "nowhere"),
    ("{py:func}`mascot_mj.pipeline.no_such_function`", "no_such_function"),
])
def test_a_broken_link_or_reference_fails_the_docs_build(tmp_path, mistake, warning):
    source = _copy_of_docs(tmp_path)
    page = source / "guide" / "limitations.md"
    page.write_text(page.read_text(encoding="utf-8") + f"\n{mistake}\n", encoding="utf-8")
    result = _sphinx(source, tmp_path, quick=True)
    assert result.returncode != 0
    assert warning in result.stderr
