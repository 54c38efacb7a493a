"""Where the shipped MJCF models and scenario files live, from a checkout or an installed wheel."""

from __future__ import annotations

import importlib.util
from functools import lru_cache
from pathlib import Path
from xml.etree import ElementTree

from mascot_mj.errors import MascotError


def _data_dir(package: str, folder: str) -> Path:
    # An installed wheel (or an editable install) maps models/ and pipelines/ to the data-only
    # packages mascot_mj.models / mascot_mj.pipelines; a plain checkout on sys.path has them
    # beside the package.
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return Path(__file__).resolve().parent.parent / folder


def models_dir() -> Path:
    """Folder of the shipped MJCF pieces (agent, arena)."""
    return _data_dir("mascot_mj.models", "models")


@lru_cache(maxsize=1)
def offscreen_buffer() -> tuple[int, int]:
    """Largest frame (width, height) the scene can render: the arena's offscreen buffer
    (``<visual><global offwidth offheight>`` of models/arena.xml, MuJoCo's 640 x 480 where
    unset). Read as XML, so that loading a scenario does not load MuJoCo."""
    buffer = ElementTree.parse(models_dir() / "arena.xml").find("visual/global")
    attributes = {} if buffer is None else buffer.attrib
    return int(attributes.get("offwidth", 640)), int(attributes.get("offheight", 480))


def pipelines_dir() -> Path:
    """Folder of the shipped scenario files."""
    return _data_dir("mascot_mj.pipelines", "pipelines")


def shipped_scenarios() -> dict[str, Path]:
    """Shipped scenario names mapped to their files, sorted by name."""
    return {p.stem: p for p in sorted(pipelines_dir().glob("*.toml"))}


def shipped_sweeps() -> dict[str, Path]:
    """Shipped sweep files (``pipelines/sweeps/*.toml``) by name, sorted by name."""
    return {p.stem: p for p in sorted((pipelines_dir() / "sweeps").glob("*.toml"))}


def scenario_path(source: str | Path) -> Path:
    """Resolve a shipped scenario name or a file path; raise a one-line error if neither."""
    path = Path(source)
    if path.is_file():
        return path
    shipped = shipped_scenarios()
    if str(source) in shipped:
        return shipped[str(source)]
    if path.is_dir():
        raise MascotError(f"scenario file {path} is a directory; give a path to a .toml file or "
                          "a shipped name (mascot-mj list)")
    if path.suffix or path.parent != Path("."):
        raise MascotError(f"scenario file {path} does not exist; give a path to a .toml file or "
                          "a shipped name (mascot-mj list)")
    raise MascotError(f"unknown scenario {source!r}; shipped: {', '.join(shipped)} "
                      "(or give a path to a .toml file)")
