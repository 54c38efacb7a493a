"""Sphinx configuration of the mascot-mj documentation (``make docs``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS))
# Offscreen rendering in the gallery; must be chosen before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import generate  # noqa: E402

import mascot_mj  # noqa: E402

project = "mascot-mj"
author = "the mascot-mj developers"
copyright = "2026, the mascot-mj developers"
release = mascot_mj.__version__
version = release

extensions = [
    "myst_nb",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
# sphinx-gallery writes a notebook beside each example page; myst-nb must not read them.
exclude_patterns = ["_build", "examples", "**/*.ipynb"]
nitpicky = True

html_theme = "furo"
html_title = f"mascot-mj {release}"
html_static_path: list[str] = []

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
# The jupytext notebook is run at every build; an error in a cell fails the build.
nb_execution_mode = "force"
nb_execution_raise_on_error = True
nb_execution_timeout = 600

# Any value, False included, switches an autodoc option on: leave show-inheritance out.
autodoc_default_options = {"members": True}
autodoc_typehints = "none"
autosummary_generate = True
numpydoc_show_class_members = False
numpydoc_xref_param_type = False


sphinx_gallery_conf = {
    "examples_dirs": "examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "remove_config_comments": True,
    "download_all_examples": False,
    "within_subsection_order": "FileNameSortKey",
    "write_computation_times": False,
}


# MASCOT_DOCS_QUICK=1 (make docs-quick) builds the prose only: no gallery, no notebook run.
if os.environ.get("MASCOT_DOCS_QUICK") == "1":
    sphinx_gallery_conf["plot_gallery"] = "False"
    nb_execution_mode = "off"


def setup(app) -> None:
    app.connect("builder-inited", lambda _app: generate.write_all())
